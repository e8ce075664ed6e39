"""Options shared by every command, and the one error boundary of the CLI.

* ``-v/--verbose`` and ``-q/--quiet`` set the log level of the ``vbcli``
  logger (stderr); quiet also hides progress and :func:`status` lines.
* ``--overwrite`` lets a command replace existing outputs.
* ``--jobs N`` sets parallelism (0 = all cores; more than the cores is
  capped at the cores, with a note).
* :func:`finite` is the type of every float option: NaN and infinities are
  refused (exit 2, naming the option).
* :func:`guard_outputs`: a command declares its inputs; no output may write
  over one of them (exit 2), with or without ``--overwrite``.
* ``VbeamCommandGroup`` turns library errors into messages and exit codes:
  ``UsageError`` -> 2, other ``VbeamError``, ``OSError`` and unexpected
  soundfile/OpenCV errors -> 1; SIGTERM (:func:`handle_sigterm`) unwinds
  like Ctrl-C, removing partial outputs, and exits 143.
"""

from __future__ import annotations

import functools
import logging
import math
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import FrameType
from typing import Any, TypeVar

import click

from vbcli import fsio
from vbcli.errors import TakeError, Terminated, UsageError, VbeamError
from vbcli.progress import StderrProgress

F = TypeVar("F", bound=Callable[..., Any])

LOG = logging.getLogger("vbcli")
_STATE = {"level": logging.WARNING + 0, "quiet": False}
SIGTERM_EXIT = 128 + signal.SIGTERM


def _configure_logging(ctx: click.Context, param: click.Parameter, value: int) -> int:
    if not value or ctx.resilient_parsing:
        return value
    if param.name == "verbose":
        _STATE["level"] = max(logging.DEBUG, logging.WARNING - 10 * value)
    else:
        _STATE["level"] = min(logging.CRITICAL, logging.WARNING + 10 * value)
        _STATE["quiet"] = True
    _apply_logging()
    return value


class _StderrHandler(logging.StreamHandler):
    """Writes to ``sys.stderr`` as it is when a record is logged (a redirection or click's CliRunner
    replaces it), not to the stream of the first command run in the process."""

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


def _apply_logging() -> None:
    LOG.setLevel(_STATE["level"])
    if not any(getattr(h, "_vbeam", False) for h in LOG.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("vbeam: %(levelname)s: %(message)s"))
        handler._vbeam = True  # type: ignore[attr-defined]
        LOG.addHandler(handler)
    LOG.propagate = False


def verbosity_options(func: F) -> F:
    """``-v/--verbose`` (repeatable) and ``-q/--quiet`` (repeatable)."""
    func = click.option(
        "-q", "--quiet", count=True, expose_value=False, callback=_configure_logging,
        help="Less output on stderr (also hides progress).",
    )(func)
    func = click.option(
        "-v", "--verbose", count=True, expose_value=False, callback=_configure_logging,
        help="More log output on stderr (-vv for debug).",
    )(func)
    return func


overwrite_option = click.option(
    "--overwrite", is_flag=True, default=False,
    help="Replace existing outputs (never done otherwise; an input of the command is never replaced).",
)


def cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def _cap_jobs(ctx: click.Context, param: click.Parameter, value: int) -> int:
    limit = cores()
    if value > limit:
        LOG.warning("--jobs %d capped at %d, the number of cores", value, limit)
        return limit
    return value


def jobs_option(default: int = 1) -> Callable[[F], F]:
    return click.option(
        "-j", "--jobs", type=click.IntRange(min=0), default=default, show_default=True, callback=_cap_jobs,
        help="Parallel workers (0 = all cores; capped at the number of cores).",
    )


def resolve_jobs(jobs: int) -> int:
    return min(jobs, cores()) if jobs > 0 else cores()


class FiniteFloat(click.FloatRange):
    """A float that is a number: NaN and +-inf are refused; optionally within a range (as ``FloatRange``)."""

    name = "float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        number = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number (NaN and infinities are refused)", param, ctx)
        return super().convert(number, param, ctx)

    def _describe_range(self) -> str:
        if self.min is None and self.max is None:
            return "finite"
        return super()._describe_range()


def finite(min: float | None = None, max: float | None = None, min_open: bool = False,  # noqa: A002
           max_open: bool = False) -> FiniteFloat:
    """The click type of every float option: a finite number, within ``[min, max]`` when given."""
    return FiniteFloat(min=min, max=max, min_open=min_open, max_open=max_open)


def guard_outputs(inputs: Iterable[str | os.PathLike[str] | None],
                  outputs: Iterable[str | os.PathLike[str] | None] = ()) -> None:
    """Declare the command's inputs; refuse (exit 2) an output that would write over one.

    Refused, with or without ``--overwrite`` (symlinks and ``..`` resolved): an
    output that is an input, a directory holding one, or an existing file of an
    input directory.  A take among the inputs brings its own files (``take.json``
    and every file it lists): an output the user names may not be one of them,
    while the command still adds its own results to the take.  Every later write
    through ``vbcli.fsio`` is checked against the inputs too.
    """
    from vbcli.take import Take, is_take
    from vbcli.takecheck import own_files

    entries = []
    for item in inputs:
        if item is None or os.fspath(item) == fsio.STDIO or not os.path.lexists(item):
            continue
        try:
            take = Take.open(item) if is_take(item) else None
        except TakeError:
            take = None
        if take is None:
            entries.append(fsio.input_entry(item))
            continue
        entries.append(fsio.input_entry(item, f"the input take {os.fspath(item)}", tree=False))
        files, dirs = own_files(take)
        for rel in files:
            entries.append(fsio.input_entry(Path(item) / rel, f"{rel}, a file of the input take {os.fspath(item)}",
                                            tree=False, written=True))
        for rel in dirs:
            entries.append(fsio.input_entry(Path(item) / rel, f"{rel}/, a directory of the input take "
                                            f"{os.fspath(item)}", tree=True, written=True))
    fsio.declare_inputs(entries)
    fsio.check_outputs(outputs)


def status(text: str) -> None:
    """A line saying what a command did ("wrote ...") on stderr; ``-q`` silences it."""
    if not _STATE["quiet"]:
        click.echo(text, err=True)


def progress(label: str, unit: str = "") -> StderrProgress:
    """A progress line on stderr, shown only on a terminal and never with -q."""
    return StderrProgress(label, unit, enabled=None if not _STATE["quiet"] else False)


def choice_of(registry: Mapping[str, Any]) -> click.Choice:
    """A ``click.Choice`` over a registry's names, so an unknown name cannot slip by."""
    return click.Choice(sorted(registry), case_sensitive=True)


class VbeamClickException(click.ClickException):
    """A runtime failure reported to the user: exit code 1."""

    exit_code = 1


LIBRARIES = {"soundfile": "soundfile (audio)", "cv2": "OpenCV (images, video)"}
INPUTS_SHOWN = 3


def _library(exc: BaseException) -> str | None:
    """The library an unexpected error comes from, when it is one whose errors are about a file."""
    return LIBRARIES.get(type(exc).__module__.partition(".")[0])


def _inputs_named() -> str:
    shown = [e.shown for e in fsio.declared_inputs() if not e.written]
    more = f" and {len(shown) - INPUTS_SHOWN} more" if len(shown) > INPUTS_SHOWN else ""
    return ", ".join(shown[:INPUTS_SHOWN]) + more


def translate(exc: BaseException) -> click.ClickException:
    """The one place where library errors become CLI errors (temporary paths named as the outputs)."""
    if isinstance(exc, UsageError):
        return click.UsageError(fsio.shown_path(str(exc)))
    if isinstance(exc, VbeamError):
        return VbeamClickException(fsio.shown_path(str(exc)))
    if isinstance(exc, OSError):
        where = f"{fsio.shown_path(str(exc.filename))}: " if exc.filename else ""
        return VbeamClickException(f"{where}{exc.strerror or exc}")
    library = _library(exc)
    if library is not None:
        inputs = _inputs_named()
        where = f"{inputs}: " if inputs else ""
        return VbeamClickException(
            f"{where}unexpected {library} error: {fsio.shown_path(str(exc).strip())}\n"
            "Hint: the input may be damaged or in a form vbeam does not know; if it is sound, please report this"
        )
    raise exc  # pragma: no cover


def _translatable(exc: BaseException) -> bool:
    return isinstance(exc, VbeamError | OSError) or _library(exc) is not None


def common_options(func: F) -> F:
    """Every command takes ``-v/-q``; errors raised inside become exit codes; its inputs are
    forgotten when it ends."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        fsio.clear_inputs()
        try:
            return func(*args, **kwargs)
        except Exception as exc:
            if not _translatable(exc):
                raise
            raise translate(exc) from exc
        finally:
            fsio.clear_inputs()

    return verbosity_options(wrapper)  # type: ignore[return-value]


_MAIN_PID = [0]


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    if os.getpid() != _MAIN_PID[0]:
        # a forked worker: remove what it was writing, then end as SIGTERM ends a process
        fsio.remove_partials()
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    signal.signal(signum, signal.SIG_IGN)  # the cleanup that follows is not interrupted again
    for child in multiprocessing.active_children():
        child.terminate()
    raise Terminated()


def handle_sigterm() -> None:
    """SIGTERM as Ctrl-C: unwind (partial outputs removed, worker processes ended), exit 143."""
    _MAIN_PID[0] = os.getpid()
    signal.signal(signal.SIGTERM, _on_sigterm)


class VbeamCommandGroup(click.Group):
    """A group whose subcommands' library errors become messages and exit codes; an unknown
    command gets the nearest names ("Did you mean 'simulate'?")."""

    def make_context(self, info_name: str | None, args: list[str], parent: click.Context | None = None,
                     **extra: Any) -> click.Context:
        if parent is None:
            _STATE.update(level=logging.WARNING, quiet=False)
        return super().make_context(info_name, args, parent, **extra)

    def resolve_command(self, ctx: click.Context, args: list[str]) -> tuple[str | None, click.Command | None, list[str]]:
        name = click.utils.make_str(args[0])
        if not name.startswith("-") and not ctx.resilient_parsing and self.get_command(ctx, name) is None:
            raise click.exceptions.NoSuchCommand(name, possibilities=self.list_commands(ctx), ctx=ctx)
        return super().resolve_command(ctx, args)

    def invoke(self, ctx: click.Context) -> Any:
        _apply_logging()
        try:
            return super().invoke(ctx)
        except Terminated:
            click.echo("vbeam: terminated (SIGTERM); partial outputs removed", err=True)
            raise click.exceptions.Exit(SIGTERM_EXIT) from None
        except Exception as exc:
            if not _translatable(exc):
                raise
            raise translate(exc) from exc
