"""Options shared by every command, and the one error boundary of the CLI.

* ``-v/--verbose`` and ``-q/--quiet`` set the log level of the ``vbcli``
  logger (stderr); quiet also hides progress.
* ``--overwrite`` lets a command replace existing outputs.
* ``--jobs N`` sets parallelism (0 = all cores).
* ``VbeamCommandGroup`` turns library errors into messages and exit codes:
  ``UsageError`` -> 2, other ``VbeamError`` and ``OSError`` -> 1.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import click

from vbcli.errors import UsageError, VbeamError
from vbcli.progress import StderrProgress

F = TypeVar("F", bound=Callable[..., Any])

LOG = logging.getLogger("vbcli")
_STATE = {"level": logging.WARNING + 0, "quiet": False}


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
    "--overwrite", is_flag=True, default=False, help="Replace existing outputs (never done otherwise)."
)


def jobs_option(default: int = 1) -> Callable[[F], F]:
    return click.option(
        "-j", "--jobs", type=click.IntRange(min=0), default=default, show_default=True,
        help="Parallel workers (0 = all cores).",
    )


def resolve_jobs(jobs: int) -> int:
    return jobs if jobs > 0 else (os.cpu_count() or 1)


def progress(label: str, unit: str = "") -> StderrProgress:
    """A progress line on stderr, shown only on a terminal and never with -q."""
    return StderrProgress(label, unit, enabled=None if not _STATE["quiet"] else False)


def choice_of(registry: Mapping[str, Any]) -> click.Choice:
    """A ``click.Choice`` over a registry's names, so an unknown name cannot slip by."""
    return click.Choice(sorted(registry), case_sensitive=True)


class VbeamClickException(click.ClickException):
    """A runtime failure reported to the user: exit code 1."""

    exit_code = 1


def translate(exc: BaseException) -> click.ClickException:
    """The one place where library errors become CLI errors."""
    if isinstance(exc, UsageError):
        return click.UsageError(str(exc))
    if isinstance(exc, VbeamError):
        return VbeamClickException(str(exc))
    if isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename else ""
        return VbeamClickException(f"{where}{exc.strerror or exc}")
    raise exc  # pragma: no cover


def common_options(func: F) -> F:
    """Every command takes ``-v/-q``; errors raised inside become exit codes."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (VbeamError, OSError) as exc:
            raise translate(exc) from exc

    return verbosity_options(wrapper)  # type: ignore[return-value]


class VbeamCommandGroup(click.Group):
    """A group whose subcommands' library errors become messages and exit codes."""

    def invoke(self, ctx: click.Context) -> Any:
        _apply_logging()
        try:
            return super().invoke(ctx)
        except (VbeamError, OSError) as exc:
            raise translate(exc) from exc
