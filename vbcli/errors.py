"""Error classes shared by the vbeam libraries.

Every error carries a message that names the file, topic or value at fault,
says what was expected and, where there is one, a hint for the fix.  The CLI
boundary (``vbcli.commands.options``) turns them into exit codes:
``UsageError`` and its subclasses exit 2, every other ``VbeamError`` exits 1.
"""

from __future__ import annotations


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


class GeometryError(UsageError):
    """An array geometry preset or file that cannot be used."""


class BagError(VbeamError):
    """A ROS bag that cannot be read as asked (missing topic, corrupt data...)."""


class AudioFormatError(VbeamError):
    """Audio whose sample format, rate or channel count is wrong or unknown."""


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


class MissingToolError(VbeamError):
    """An external program (flite, sclite...) is not installed."""
