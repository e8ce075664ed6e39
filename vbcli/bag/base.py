"""What every bag reader shares: ``BagSource`` (the connections, the typestore, ``messages()``),
``Stop`` (where reading a damaged bag ended), the file magics and the typestore helpers.

The readers are one module each: ``vbcli.bag.anysource`` (rosbags' AnyReader, memory-mapped where
it can), and the recovery scans ``vbcli.bag.ros1scan``, ``vbcli.bag.mcapscan`` and
``vbcli.bag.sqlite3scan``; ``vbcli.bag.source.open_bag`` picks one through its table.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Generator, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.typesys import get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from vbcli.bag.types import Raw, typestore_for
from vbcli.errors import MessageError, described

if TYPE_CHECKING:
    from pathlib import Path

    from vbcli.bag.mapped import Mapped

LOG = logging.getLogger("vbcli.bag")

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

# messages a damaged chunk took with it: (topic or None, stamp ns of the first or None, count or None, reason)
Lost = tuple[str | None, int | None, int | None, str]


def conn_key(conn: Connection) -> tuple[int, int]:
    """A connection's identity across the files of one recording (ids repeat from one ROS 1 file to the next)."""
    return id(getattr(conn, "owner", None)), conn.id


@dataclass(frozen=True)
class Stop:
    """Where reading a damaged bag ended."""

    path: str
    reason: str
    offset_bytes: int | None  # byte offset in the file (ROS 1 scan), None when unknown
    last_ns: int | None  # receive time of the last message read
    messages: int  # messages read before the stop
    skipped: str = ""  # damage read past (sqlite3 scan); with reason "" reading went on to the end

    def describe(self, start_ns: int | None = None) -> str:
        where = f" at byte {self.offset_bytes}" if self.offset_bytes is not None else ""
        when = ""
        if self.last_ns is not None:
            rel = f" ({(self.last_ns - start_ns) / 1e9:.3f} s into the bag)" if start_ns is not None else ""
            when = f"; last message read at {self.last_ns} ns{rel}"
        head = f"reading stopped{where}: {self.reason}" if self.reason else "read to the end"
        skipped = f"; {self.skipped}" if self.skipped else ""
        return f"{self.path}: {head}{skipped}; {self.messages} messages read{when}"


@dataclass(frozen=True)
class TopicSummary:
    topic: str
    msgtype: str
    count: int

    def to_dict(self, duration_s: float) -> dict[str, Any]:
        return {"topic": self.topic, "type": self.msgtype, "count": self.count,
                "rate_hz": round(self.count / duration_s, 3) if duration_s > 0 else None}



class BagSource:
    """One opened recording (several ROS 1 files are read as one, like rosbags' AnyReader)."""

    def __init__(self, paths: Sequence[Path], fmt: str) -> None:
        self.paths = list(paths)
        self.fmt = fmt
        self.connections: list[Connection] = []
        self.typestore: Typestore = get_typestore_empty()
        self.start_ns = 0
        self.end_ns = 0
        self.stopped: Stop | None = None
        self.recovered = False  # True: read by a recovery scan (ROS 1, MCAP, sqlite3)
        self.recovered_why = ""  # why the scan read it (what rosbags could not open)
        self.indexed: Mapped | None = None  # the current memory-mapped pass (ROS 1 indexed, MCAP), if any
        # messages a damaged chunk took with it, as they are met while iterating (the caller empties the list)
        self.lost: list[Lost] = []

    def locate(self, arr: Any) -> tuple[str, int] | None:
        """``(bag file, byte offset)`` where a view of the message just read lies in the file, or None."""
        return None if self.indexed is None else self.indexed.locate(arr)

    @property
    def name(self) -> str:
        return ", ".join(str(p) for p in self.paths)

    def topics(self) -> list[TopicSummary]:
        counts: dict[str, int] = defaultdict(int)
        types: dict[str, str] = {}
        for conn in self.connections:
            counts[conn.topic] += conn.msgcount
            types[conn.topic] = conn.msgtype
        return [TopicSummary(t, types[t], counts[t]) for t in sorted(counts)]

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    def deserialize(self, raw: Raw, msgtype: str) -> Any:
        if type(raw) is memoryview:
            raw = bytes(raw)
        try:
            if self.fmt == "ros1":
                return self.typestore.deserialize_ros1(raw, msgtype)
            return self.typestore.deserialize_cdr(raw, msgtype)
        except Exception as exc:  # rosbags raises several types for corrupt payloads
            raise MessageError(f"{self.name}: a {msgtype} message cannot be decoded: {described(exc)}") from exc

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, Raw], None, None]:
        raise NotImplementedError

    def _tally(self, records: Iterable[tuple[int, int]], conns: dict[int, Connection], ros: str) -> int:
        """Count a scan's ``(connection id, stamp)`` records; set connections, span and typestore.

        ``conns`` is read after ``records`` is exhausted (a scan discovers its
        connections while it yields).  Returns the number of messages.
        """
        counts: dict[int, int] = defaultdict(int)
        first: int | None = None
        last: int | None = None
        total = 0
        for conn_id, stamp in records:
            counts[conn_id] += 1
            total += 1
            first = stamp if first is None else min(first, stamp)
            last = stamp if last is None else max(last, stamp)
        self.connections = [c._replace(msgcount=counts[c.id]) for c in conns.values()]
        self.start_ns = first or 0
        self.end_ns = (last + 1) if last is not None else 0
        self.typestore = store_from(self.connections, ros)
        return total

    def close(self) -> None:
        pass

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def get_typestore_empty() -> Typestore:
    from rosbags.typesys import Stores

    return get_typestore(Stores.EMPTY)



def store_from(connections: Sequence[Connection], ros: str) -> Typestore:
    """A typestore from the definitions stored with the connections (as AnyReader builds it)."""
    types: dict[str, Any] = {}
    for conn in connections:
        if not conn.msgdef.data:
            continue
        found: dict[str, Any] = {}
        try:
            if conn.msgdef.format == MessageDefinitionFormat.MSG:
                found.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            elif conn.msgdef.format == MessageDefinitionFormat.IDL:
                sep = "=" * 80 + "\n"
                parts = conn.msgdef.data.split(sep)[1:] if conn.msgdef.data.startswith(f"{sep}IDL: ") else [
                    "IDL: \n" + conn.msgdef.data]
                for part in parts:
                    found.update(get_types_from_idl(part.split("\n", 1)[1]))
        except Exception as exc:  # noqa: BLE001 (rosbags' parsers raise several types for damaged text)
            LOG.warning("%s: the definition of %s stored in the bag cannot be parsed (%s); using vbeam's own "
                        "definition of it", conn.topic, conn.msgtype, str(exc).splitlines()[0] if str(exc) else
                        type(exc).__name__)
            continue
        types.update(found)
    fallback = typestore_for("ros1" if ros == "ros1" else "ros2")
    types.update({k: v for k, v in fallback.fielddefs.items() if k not in types})
    store = get_typestore_empty()
    store.register(types)
    return store



def note_lost(into: list[Lost], wanted: dict[int, Connection],
          start: int | None, stop: int | None, conn_id: int | None, stamp: int | None, count: int | None,
          reason: str) -> None:
    """Note a scan's lost messages when they are of a wanted connection (unknown: noted) in the window."""
    if conn_id is None:
        into.append((None, stamp, count, reason))
        return
    conn = wanted.get(conn_id)
    if conn is None or stamp is None or (stop is not None and stamp >= stop):
        return
    if start is not None and stamp < start:
        return  # (the messages from start on are not told apart: the chunk's first decides)
    into.append((conn.topic, stamp, count, reason))


