"""The sinks of the extract pass: one per message role, each in its own module.

A sink takes the messages of one topic as the pass (``vbcli.bag.feed``) reads them,
``add(stamp_ns, raw)`` with the bag's receive time and the raw serialised message, and writes
what they hold into the take as it goes; ``finish()`` closes its files and returns what it made
(``Finished``: the take's streams, notes for ``source.notes``, the stamp of its first row).  A
message it cannot decode raises ``vbcli.errors.MessageError``: the pass leaves it out and lists it.

Which sink reads which messages is the role table, ``vbcli.bag.roles.ROLES``.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vbcli.bag.base import BagSource
from vbcli.bag.options import ExtractOptions
from vbcli.bag.types import Raw
from vbcli.take import TABLES, TableStream, file_ref

LOG = logging.getLogger("vbcli.bag")


@dataclass(frozen=True)
class Context:
    """What every sink may use: the bag, the take being written, the options, and the pass's
    cleanup stack (files a sink opens are closed there when extraction fails)."""

    src: BagSource
    take: Path
    opts: ExtractOptions
    frame_header: bool  # frames, joints, poses: header stamps (else receive times)
    jobs: int  # frame writer processes
    stack: ExitStack

    def msgtype(self, topic: str) -> str:
        return next(c.msgtype for c in self.src.connections if c.topic == topic)


@dataclass
class Finished:
    """What a sink made: ``streams`` (name -> record of ``vbcli.take.Streams``), ``notes`` for
    ``source.notes``, the stamp (ns) of its first row or frame (None: none, or not a timeline)."""

    streams: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    first_ns: int | None = None


class Sink:
    """One message role's writer (see the module docstring)."""

    def add(self, stamp_ns: int, raw: Raw) -> None:
        raise NotImplementedError

    def finish(self) -> Finished:
        raise NotImplementedError


def header_ns(msg: Any) -> int:
    """A message's header stamp in ns."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


class Table:
    """A CSV table streamed row by row (the take is in a temporary directory until complete)."""

    def __init__(self, path: Path, table: str, extra: Sequence[str], where: str) -> None:
        self.path = path
        self.table = table
        self.columns = TABLES[table].header_for(extra)
        self.where = where
        self._handle = open(path, "w", encoding="utf-8", newline="")  # noqa: SIM115 (closed by close())
        self._csv = csv.writer(self._handle, lineterminator="\n")
        self._csv.writerow(self.columns)
        self.rows = 0
        self.dropped = 0
        self._last: int | None = None
        self.first: int | None = None  # the first row's stamp

    def add(self, stamp_ns: int, values: Sequence[float]) -> None:
        if self._last is not None and stamp_ns < self._last:
            self.dropped += 1
            if self.dropped == 1:
                LOG.warning("%s: stamp %d ns goes backwards (previous %d ns); dropping such rows",
                            self.where, stamp_ns, self._last)
            return
        self._last = stamp_ns
        self.first = stamp_ns if self.first is None else self.first
        self._csv.writerow([str(int(stamp_ns))] + ["nan" if v != v else repr(float(v)) for v in values])
        self.rows += 1

    def close(self) -> None:
        self._handle.close()

    def stream(self, root: Path) -> TableStream:
        return TableStream(file_ref(root, self.path.name), self.table, self.rows, tuple(self.columns), "extract")
