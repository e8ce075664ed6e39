"""Progress reporting that libraries can call without knowing about the terminal.

A library function takes ``progress: Progress | None`` and calls
``progress(done, total)``; the CLI passes an object that draws on stderr
only when stderr is a terminal (see ``vbcli.commands.options``).
"""

from __future__ import annotations

import sys
import time
from typing import Protocol, TextIO


class Progress(Protocol):
    def __call__(self, done: float, total: float | None) -> None: ...


class StderrProgress:
    """``label: 42% (12.0/28.5 s)`` on one refreshed stderr line, at most 10 times a second."""

    def __init__(self, label: str, unit: str = "", stream: TextIO | None = None, enabled: bool | None = None) -> None:
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._last = 0.0
        self._shown = False

    def __call__(self, done: float, total: float | None) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and (total is None or done < total):
            return
        self._last = now
        unit = f" {self.unit}" if self.unit else ""
        if total:
            text = f"\r{self.label}: {100 * done / total:5.1f}% ({done:g}/{total:g}{unit})"
        else:
            text = f"\r{self.label}: {done:g}{unit}"
        self.stream.write(text)
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False

    def __enter__(self) -> StderrProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
