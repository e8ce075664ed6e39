"""Error classes shared by the vbeam libraries.

Every error carries a message that names the file, topic or value at fault,
says what was expected and, where there is one, a hint for the fix.  The CLI
boundary (``vbcli.commands.options``) turns them into exit codes:
``UsageError`` and its subclasses exit 2, every other ``VbeamError`` exits 1.
"""

from __future__ import annotations


def quoted(value: object) -> str:
    """``repr`` of a value for a message, a numpy scalar as the Python value it holds
    (``'x'``, not ``np.str_('x')``)."""
    item = getattr(value, "item", None)
    if callable(item) and type(value).__module__ == "numpy":
        value = item()
    return repr(value)


def described(exc: BaseException) -> str:
    """What went wrong reading a user's data, in words: a ``KeyError`` as the field that is
    missing ("no field 'x'"), any other error by its message (never ``KeyError('x')``)."""
    if isinstance(exc, KeyError) and exc.args:
        return f"no field {quoted(exc.args[0])}"
    return str(exc)


class VbeamError(Exception):
    """A runtime failure the user can act on (exit code 1)."""

    exit_code = 1

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        if self.hint:
            return f"{self.message}\nHint: {self.hint}"
        return self.message


class UsageError(VbeamError):
    """The user asked for something that cannot work as asked (exit code 2)."""

    exit_code = 2


class TakeError(VbeamError):
    """A take directory or one of its files is missing, corrupt or inconsistent."""


class SchemaVersionError(TakeError):
    """A manifest written by a newer vbeam than this one."""


class OutputExistsError(VbeamError):
    """An output exists and --overwrite was not given."""

    def __init__(self, path: object) -> None:
        super().__init__(
            f"output exists: {path}",
            hint="pass --overwrite to replace it, or choose another output",
        )
        self.path = path


class OutputIsInputError(UsageError):
    """An output path that is, holds or would replace one of the command's own inputs."""


class OutputWriteError(VbeamError):
    """An output that could not be written (the disk is full, a quota or file size limit)."""


class NotTextError(VbeamError):
    """A user's file that should be text (UTF-8) and is not: binary, or another encoding."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: unwind like Ctrl-C (partial outputs are removed), then exit 143."""


class GeometryError(UsageError):
    """An array geometry preset or file that cannot be used."""


class BagError(VbeamError):
    """A ROS bag that cannot be read as asked (missing topic, corrupt data...)."""


class AudioFormatError(VbeamError):
    """Audio whose sample format, rate or channel count is wrong or unknown."""


class MessageError(BagError):
    """One message of a bag that cannot be decoded: extraction leaves it out and lists it
    (``source.skipped``), unless no message of its topic can be read."""


class AudioPayloadError(MessageError, AudioFormatError):
    """An audio message whose payload does not fit the audio format (a corrupt message, or a wrong
    format when it is every message)."""


class DetectorError(VbeamError):
    """A detector or its model cannot be loaded or used."""


class BeamformError(VbeamError):
    """Beamforming inputs that do not fit together."""


class DecoderError(VbeamError):
    """A speech decoder or its model cannot be loaded or used."""


class ScoreError(VbeamError):
    """References and hypotheses that cannot be scored together."""


class LanguageModelError(VbeamError):
    """A language model that cannot be built, read or written."""


class SimulationError(VbeamError):
    """The simulator cannot build the requested scene."""


class LiveError(VbeamError):
    """``vbeam live``: no ROS master, a topic that never appears, a node that cannot run."""


class MissingToolError(VbeamError):
    """An external program (flite, sclite...) is not installed."""


class ToolError(VbeamError):
    """An external program (sphinx_fe, SphinxTrain's bw...) failed; the message quotes its log."""
