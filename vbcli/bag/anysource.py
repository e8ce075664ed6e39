"""Bags rosbags reads whole: ``AnySource``, through rosbags' AnyReader (memory-mapped where
``vbcli.bag.mapped`` can; a damaged sqlite3 page is read past by ``vbcli.bag.sqlite3scan``)."""

from __future__ import annotations

import contextlib
from collections.abc import Generator, Iterable, Sequence
from pathlib import Path

import apsw
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection

from vbcli.bag.base import LOG, BagSource, Stop
from vbcli.bag.mapped import mapped_messages
from vbcli.bag.sqlite3scan import read_on, sqlite_file
from vbcli.bag.types import Raw, typestore_for
from vbcli.errors import BagError, described


class AnySource(BagSource):
    """A bag read through rosbags' AnyReader."""

    def __init__(self, paths: Sequence[Path], fmt: str) -> None:
        super().__init__(paths, fmt)
        store = typestore_for("ros1" if fmt == "ros1" else "ros2")
        try:
            self.reader = AnyReader(list(paths), default_typestore=store)
            self.reader.open()
        except Exception as exc:  # noqa: BLE001 (rosbags raises many types for damaged files: all are named here)
            hint = {
                "ros2-mcap": "the file may be truncated or corrupt; 'mcap recover IN -o OUT' (mcap CLI) rebuilds "
                "a readable file from what is left",
                "ros2-sqlite3": "the database may be truncated or corrupt; sqlite3's '.recover' can salvage the "
                "rows, then 'ros2 bag reindex' rebuilds metadata.yaml",
            }.get(fmt)
            with contextlib.suppress(Exception):
                self.reader.close()
            raise BagError(f"{self.name}: cannot open the bag: {described(exc) or type(exc).__name__}",
                           hint=hint) from exc
        self.connections = list(self.reader.connections)
        self.typestore = self.reader.typestore
        if self.connections and self.reader.message_count:
            self.start_ns = self.reader.start_time
            self.end_ns = self.reader.end_time

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, Raw], None, None]:
        count = 0
        last: int | None = None
        same = 0  # messages yielded at stamp ``last``
        try:
            conns = list(connections)
            gen: Iterable[tuple[Connection, int, Raw]]
            mapped = mapped_messages(conns, self.fmt, start, stop)
            if mapped is not None:
                mapped.lost = self.lost
                gen = self.indexed = mapped
            else:
                gen = self.reader.messages(connections=conns, start=start, stop=stop)
            for conn, stamp, raw in gen:
                count += 1
                same = same + 1 if stamp == last else 1
                last = stamp
                yield conn, stamp, raw
        except apsw.Error as exc:  # a damaged page in a sqlite3 bag: the recovery scan reads on past it
            db = sqlite_file(self.paths[0])
            if db is None:
                raise BagError(f"{self.name}: {exc} after {count} messages") from exc
            self.stopped = yield from read_on(db, self.paths[0], connections, exc, count, last, same, start, stop)
        except Exception as exc:  # noqa: BLE001 (rosbags' readers raise any type on damaged bytes: all end the read)
            self.stopped = Stop(self.name, f"{type(exc).__name__}: {described(exc)}", None, last, count)
            LOG.warning("%s", self.stopped.describe(self.start_ns))

    def close(self) -> None:
        self.reader.close()


