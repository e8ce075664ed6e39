"""Reading ROS bags (ROS 1 ``.bag``, ROS 2 sqlite3 and mcap) with rosbags, no ROS install.

``open_bag`` returns a ``BagSource``: the connections, a typestore built from
the definitions stored in the bag (``vbcli.bag.types`` fills in for ROS 2
bags without definitions), and ``messages()`` yielding ``(connection,
receive time ns, raw bytes)`` in time order.

A ROS 1 bag whose index is missing or damaged (a recorder that died, a copy
cut short) cannot be opened by rosbags; ``open_bag`` then falls back to a
sequential scan of its chunks (``Ros1Scan``) that yields every complete
message and records where the file stopped (``BagSource.stopped``).  Errors
while iterating any bag are caught the same way: the messages read so far
stand and ``stopped`` says where reading ended.  An MCAP without its summary
is scanned by ``McapScan``; a ROS 2 sqlite3 bag without metadata.yaml, with a
left-over ``-wal``, or damaged, by ``vbcli.bag.sqlite3scan.Sqlite3Scan``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
import zlib
from collections import defaultdict
from collections.abc import Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import apsw
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)
from rosbags.rosbag1.reader import ReaderError, decompressors
from rosbags.typesys import get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from vbcli.bag.mapped import Mapped, mapped_messages
from vbcli.bag.types import Raw, typestore_for
from vbcli.errors import BagError, MessageError, described

LOG = logging.getLogger("vbcli.bag")

ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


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


def bag_format(path: Path) -> str:
    """``ros1``, ``ros2-sqlite3`` or ``ros2-mcap`` from the path (a ROS 2 bag may be its directory)."""
    if path.is_dir():
        if any(path.glob("*.mcap")):
            return "ros2-mcap"
        if any(path.glob("*.db3")):
            return "ros2-sqlite3"
        raise BagError(f"{path}: a directory without .mcap or .db3 files is not a ROS 2 bag")
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "ros2-mcap"
    if path.suffix == ".db3":
        return "ros2-sqlite3"
    raise BagError(
        f"{path}: not a ROS bag (expected a .bag file or a ROS 2 bag directory)",
        hint="for a plain recording pass a .wav/.flac file",
    )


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
        # messages a damaged chunk took with it, as they are met while iterating (the caller empties the list):
        # (topic or None, stamp ns of the first or None, count or None, reason)
        self.lost: list[tuple[str | None, int | None, int | None, str]] = []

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
        self.typestore = _store_from(self.connections, ros)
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
            from vbcli.bag.sqlite3scan import read_on

            db = _sqlite_file(self.paths[0])
            if db is None:
                raise BagError(f"{self.name}: {exc} after {count} messages") from exc
            self.stopped = yield from read_on(db, self.paths[0], connections, exc, count, last, same, start, stop)
        except (AnyReaderError, ReaderError, OSError, ValueError, KeyError, IndexError, struct.error, EOFError,
                RuntimeError) as exc:
            self.stopped = Stop(self.name, f"{type(exc).__name__}: {exc}", None, last, count)
            LOG.warning("%s", self.stopped.describe(self.start_ns))

    def close(self) -> None:
        self.reader.close()


# --------------------------------------------------------------------------- ROS 1 recovery


class RecordError(ValueError):
    """A ROS 1 record whose header does not parse (damaged bytes, not the end of the file)."""


def _read_header(data: bytes, pos: int) -> tuple[dict[str, bytes], int]:
    """A ROS 1 record header at ``pos`` -> (fields, position after it); ``EOFError`` when the data
    ends inside it, ``RecordError`` when its fields do not parse."""
    if pos + 4 > len(data):
        raise EOFError("record header length cut off")
    (size,) = struct.unpack_from("<I", data, pos)
    pos += 4
    end = pos + size
    if end > len(data):
        raise EOFError("record header runs past the end")
    fields: dict[str, bytes] = {}
    while pos < end:
        if pos + 4 > end:
            raise RecordError(f"a header field length runs past the header's end (byte {pos})")
        (flen,) = struct.unpack_from("<I", data, pos)
        pos += 4
        if pos + flen > end:
            raise RecordError(f"a header field of {flen} bytes runs past the header's end (byte {pos})")
        name, eq, value = data[pos:pos + flen].partition(b"=")
        if not eq:
            raise RecordError(f"a header field without '=' (byte {pos})")
        fields[name.decode("latin-1")] = value
        pos += flen
    return fields, end


def _u32(value: bytes) -> int:
    if len(value) != 4:
        raise RecordError(f"a 4-byte field has {len(value)} bytes")
    return int(struct.unpack("<I", value)[0])


def _time(value: bytes) -> int:
    if len(value) != 8:
        raise RecordError(f"a time field has {len(value)} bytes, not 8")
    sec, nsec = struct.unpack("<II", value)
    return sec * 1_000_000_000 + nsec


class _ChunkRecords:
    """The message records of a chunk's data, in order; after iterating, ``bad`` is the offset of the
    damaged record that ended it (None: every record read, or the data was cut short) and ``why``."""

    def __init__(self, scan: Ros1Scan, raw: bytes, collect: bool, complete: bool) -> None:
        self.scan, self.raw, self.collect, self.complete = scan, raw, collect, complete
        self.bad: int | None = None
        self.why = ""

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        raw, pos = self.raw, 0
        while pos + 4 <= len(raw):
            start = pos
            try:
                fields, pos = _read_header(raw, pos)
                if pos + 4 > len(raw):
                    raise EOFError("data length cut off")
                (dlen,) = struct.unpack_from("<I", raw, pos)
                pos += 4
                if pos + dlen > len(raw):
                    raise EOFError(f"data of {dlen} bytes runs past the end")
                data = raw[pos:pos + dlen]
                pos += dlen
                op = fields.get("op", b"\0")[:1] or b"\0"
                if op[0] == 7:
                    if self.collect:
                        self.scan._add_connection(fields, data)
                elif op[0] == 2:
                    item = (_u32(fields["conn"]), _time(fields["time"]), data)
                    yield item
            except EOFError as exc:
                if self.complete:  # not the end of a cut chunk: a damaged length
                    self.bad, self.why = start, f"a record runs past the chunk's end: {exc}"
                return
            except (RecordError, KeyError) as exc:
                self.bad, self.why = start, described(exc)
                return
        if self.complete and pos < len(raw):
            self.bad, self.why = pos, "a record runs past the chunk's end"


def _lost(into: list[tuple[str | None, int | None, int | None, str]], wanted: dict[int, Connection],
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


class Ros1Scan(BagSource):
    """Sequential reader for a ROS 1 bag without a usable index (truncated or never closed).

    Reads chunk after chunk from the start; the connection records inside
    the chunks give the topics and definitions.  The first pass (at open)
    collects connections and counts and finds where the file stops; the
    second (``messages``) yields the complete messages up to there.
    """

    def __init__(self, path: Path) -> None:
        super().__init__([path], "ros1")
        self.recovered = True
        self.path = path
        self._conns: dict[int, Connection] = {}
        records = ((item[0], item[1]) for kind, item in self._records(collect=True) if kind == "msg")
        self._total = self._tally(records, self._conns, "ros1")
        self._scan_stop = self._stop_info

    def _records(self, collect: bool) -> Iterator[tuple[str, Any]]:
        """Records in file order: ("msg", (conn, time, raw)) and ("lost", (conn or None, first time or None,
        count or None, reason)) for the messages of a damaged chunk; stops at the first incomplete record."""
        self._stop_info: Stop | None = None
        size = os.path.getsize(self.path)
        count = 0
        last: int | None = None
        damaged: list[Any] | None = None  # [reason, first bad offset in the chunk, any index record seen]
        with open(self.path, "rb") as handle:
            if handle.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                raise BagError(f"{self.path}: not a ROS 1 bag (file magic is not {ROS1_MAGIC!r})")
            pos = handle.tell()
            while pos < size:
                try:
                    fields, data, cut = _read_record(handle)
                except EOFError as exc:
                    self._stop_info = Stop(str(self.path), f"file ends inside a record ({exc})", pos, last, count)
                    return
                except RecordError as exc:
                    self._stop_info = Stop(str(self.path), f"a damaged record ({exc})", pos, last, count)
                    return
                op = (fields.get("op", b"\0")[:1] or b"\0")[0]
                if op == 5 and damaged is not None and not damaged[2]:
                    yield "lost", (None, None, None, damaged[0])
                if op == 5:
                    damaged = None
                    compression = fields.get("compression", b"none").decode("latin-1")
                    try:
                        raw = data if cut and compression == "none" else decompressors[compression](data)
                    except Exception as exc:  # noqa: BLE001 (each decompressor raises its own errors)
                        if cut:
                            self._stop_info = Stop(str(self.path), f"chunk cannot be decompressed ({exc})", pos,
                                                   last, count)
                            return
                        damaged = [f"{self.path}: chunk at byte {pos} cannot be decompressed ({exc})", 0, False]
                        LOG.warning("%s; its messages are left out", damaged[0])
                        raw = b""
                    parsed = self._chunk_records(raw, collect, complete=not cut)
                    for item in parsed:
                        count += 1
                        last = item[1]
                        yield "msg", item
                    if parsed.bad is not None and not cut and damaged is None:
                        damaged = [f"{self.path}: chunk at byte {pos} is damaged at offset {parsed.bad} of its "
                                   f"data ({parsed.why})", parsed.bad, False]
                        LOG.warning("%s; the rest of the chunk is left out", damaged[0])
                if cut:
                    self._stop_info = Stop(
                        str(self.path), f"file ends inside a record (op {op}, {cut})", handle.tell(), last, count
                    )
                    return
                elif op == 7 and collect:
                    self._add_connection(fields, data)
                elif op == 4 and damaged is not None:
                    damaged[2] = True
                    yield from self._lost_of_index(fields, data, damaged[1], damaged[0])
                elif op == 2:
                    try:
                        item = (_u32(fields["conn"]), _time(fields["time"]), data)
                    except (KeyError, RecordError):
                        pass  # a damaged message record outside any chunk
                    else:
                        count += 1
                        last = item[1]
                        yield "msg", item
                pos = handle.tell()
        if damaged is not None and not damaged[2]:
            yield "lost", (None, None, None, damaged[0])
        self._stop_info = None

    @staticmethod
    def _lost_of_index(fields: dict[str, bytes], data: bytes, bad: int,
                       reason: str) -> Iterator[tuple[str, Any]]:
        """The messages an index data record (op 4) lists at or after offset ``bad`` of its damaged chunk."""
        try:
            conn = _u32(fields["conn"])
            entries = [struct.unpack_from("<III", data, i) for i in range(0, len(data) - len(data) % 12, 12)]
        except (KeyError, RecordError, struct.error):
            yield "lost", (None, None, None, reason)
            return
        times = [sec * 1_000_000_000 + nsec for sec, nsec, offset in entries if offset >= bad]
        if times:
            yield "lost", (conn, min(times), len(times), reason)

    def _chunk_records(self, raw: bytes, collect: bool, complete: bool) -> _ChunkRecords:
        """Complete records of a chunk's data (a cut chunk ends at its last complete record); ``bad`` on
        the result says where a damaged record ended it (None: read to the end)."""
        return _ChunkRecords(self, raw, collect, complete)

    def _add_connection(self, fields: dict[str, bytes], data: bytes) -> None:
        try:
            conn_id = _u32(fields["conn"])
            info, _ = _read_header(struct.pack("<I", len(data)) + data, 0)
            topic = fields["topic"].decode()
            msgtype = info["type"].decode()
            definition = info.get("message_definition", b"").decode()
            md5 = info.get("md5sum", b"").decode()
        except (KeyError, RecordError, UnicodeDecodeError) as exc:
            LOG.warning("%s: a damaged connection record is left out (%s): its messages cannot be read",
                        self.path, described(exc))
            return
        if conn_id in self._conns:
            return
        if "/msg/" not in msgtype:
            pkg, _, name = msgtype.partition("/")
            msgtype = f"{pkg}/msg/{name}"
        msgdef = MessageDefinition(MessageDefinitionFormat.MSG, definition)
        self._conns[conn_id] = Connection(
            conn_id, topic if topic.startswith("/") else "/" + topic, msgtype, msgdef,
            md5, 0, ConnectionExtRosbag1(None, None), self,
        )

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, Raw], None, None]:
        wanted = {c.id: c for c in (connections or self.connections)}
        for kind, item in self._records(collect=False):
            if kind == "lost":
                _lost(self.lost, wanted, start, stop, *item)
                continue
            conn_id, stamp, raw = item
            conn = wanted.get(conn_id)
            if conn is None or (start is not None and stamp < start) or (stop is not None and stamp >= stop):
                continue
            yield conn, stamp, raw
        self.stopped = self._stop_info


def _store_from(connections: Sequence[Connection], ros: str) -> Typestore:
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


MAX_RECORD = 1 << 31  # no record header is this long: a damaged length


def _read_record(handle: BinaryIO) -> tuple[dict[str, bytes], bytes, str]:
    """The next record: (header fields, data, "" or what was cut off when the file ends inside its data)."""
    head = handle.read(4)
    if len(head) < 4:
        raise EOFError("header length cut off")
    (hlen,) = struct.unpack("<I", head)
    hdr = handle.read(hlen)
    if len(hdr) < hlen:
        raise EOFError("header cut off")
    fields, _ = _read_header(head + hdr, 0)
    dhead = handle.read(4)
    if hlen > MAX_RECORD or not fields:
        raise RecordError(f"a record header of {hlen} bytes with fields {sorted(fields)}")
    if len(dhead) < 4:
        raise EOFError("data length cut off")
    (dlen,) = struct.unpack("<I", dhead)
    data = handle.read(dlen)
    cut = f"data cut off after {len(data)} of {dlen} bytes" if len(data) < dlen else ""
    return fields, data, cut


# --------------------------------------------------------------------------- MCAP recovery

MCAP_MAGIC = b"\x89MCAP0\r\n"


class McapScan(BagSource):
    """Sequential reader for an MCAP file without its summary and footer (a truncated recording).

    Reads records from the start (schemas, channels, messages, chunks) and
    stops at the first record the file does not hold completely; a cut
    uncompressed chunk yields its complete messages.
    """

    def __init__(self, path: Path, name: Path) -> None:
        super().__init__([name], "ros2-mcap")
        self.recovered = True
        self.path = path
        self._schemas: dict[int, tuple[str, str, str]] = {}
        self._conns: dict[int, Connection] = {}
        self._tally(((conn_id, stamp) for conn_id, stamp, _ in self._records(collect=True)), self._conns, "ros2")
        self.stopped = self._stop_info

    def _records(self, collect: bool) -> Iterator[tuple[int, int, bytes]]:
        """Messages (channel, log time, data) in file order, record by record (memory: one chunk).

        A complete chunk that cannot be read is left out (``self._found_lost``: what its message
        index records list) and reading goes on; the first record the file does not hold ends it."""
        self._stop_info: Stop | None = None
        self._found_lost: list[tuple[int | None, int | None, int | None, str]] = []
        count = 0
        last: int | None = None
        damaged: list[Any] | None = None  # [reason, first bad offset in the chunk's records, index seen]
        with open(self.path, "rb") as handle:
            if handle.read(8) != MCAP_MAGIC:
                raise BagError(f"{self.path}: not an MCAP file (bad magic)")
            while True:
                pos = handle.tell()
                head = handle.read(9)
                if len(head) < 9:
                    self._stop_info = Stop(str(self.path), "file ends between records", pos, last, count)
                    break
                op = head[0]
                (length,) = struct.unpack_from("<Q", head, 1)
                rec = handle.read(length)
                cut = len(rec) < length
                if op == 0x0F:  # data end: the summary follows, all messages were read
                    break
                if op == 0x07 and damaged is not None and not cut:
                    damaged[2] = True
                    self._lost_of_index(rec, damaged[1], damaged[0])
                    continue
                if op == 0x06:
                    if damaged is not None and not damaged[2]:
                        self._found_lost.append((None, None, None, damaged[0]))
                    damaged = None
                    inner = self._chunk(rec, cut)
                    if inner is None:
                        if cut:
                            self._stop_info = Stop(str(self.path), "a chunk is cut off or cannot be decompressed",
                                                   pos, last, count)
                            break
                        damaged = [f"{self.path}: MCAP chunk at byte {pos} cannot be read", 0, False]
                        LOG.warning("%s; its messages are left out", damaged[0])
                        inner = b""
                    parsed = _McapRecords(self, inner, collect, complete=not cut)
                elif not cut:
                    parsed = _McapRecords(self, head + rec, collect)
                else:
                    parsed = _McapRecords(self, b"", collect)
                for item in parsed:
                    count += 1
                    last = item[1]
                    yield item
                if op == 0x06 and parsed.bad is not None and not cut and damaged is None:
                    damaged = [f"{self.path}: MCAP chunk at byte {pos} is damaged at offset {parsed.bad} of its "
                               "records", parsed.bad, False]
                    LOG.warning("%s; the rest of the chunk is left out", damaged[0])
                if cut:
                    self._stop_info = Stop(str(self.path), f"file ends inside a record (op 0x{op:02x})",
                                           handle.tell(), last, count)
                    break
        if damaged is not None and not damaged[2]:
            self._found_lost.append((None, None, None, damaged[0]))

    def _lost_of_index(self, rec: bytes, bad: int, reason: str) -> None:
        """The messages a message index record (op 0x07) lists at or after offset ``bad`` of its chunk."""
        try:
            channel, size = struct.unpack_from("<HI", rec, 0)
            pairs = [struct.unpack_from("<QQ", rec, 6 + i) for i in range(0, min(size, len(rec) - 6) // 16 * 16, 16)]
        except struct.error:
            self._found_lost.append((None, None, None, reason))
            return
        times = [t for t, offset in pairs if offset >= bad]
        if times:
            self._found_lost.append((channel, min(times), len(times), reason))

    @staticmethod
    def _chunk(rec: bytes, cut: bool) -> bytes | None:
        """The records of a chunk (a cut chunk: only when uncompressed), or None."""
        if len(rec) < 32:
            return None
        size = struct.unpack_from("<Q", rec, 16)[0]
        (clen,) = struct.unpack_from("<I", rec, 28)
        compression = rec[32:32 + clen].decode("latin-1")
        off = 32 + clen + 8
        payload = rec[off:]
        if cut:
            return payload if compression == "" else None
        from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

        (crc,) = struct.unpack_from("<I", rec, 24)
        try:
            out = payload if compression == "" else bytes(DECOMPRESSORS[compression](payload, size))
            return None if crc and zlib.crc32(out) != crc else out
        except Exception:  # noqa: BLE001 (each decompressor raises its own errors; KeyError: unknown)
            return None

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, Raw], None, None]:
        wanted = {c.id: c for c in (connections or self.connections)}
        for conn_id, stamp, raw in self._records(collect=False):
            for item in self._found_lost:
                _lost(self.lost, wanted, start, stop, *item)
            self._found_lost.clear()
            conn = wanted.get(conn_id)
            if conn is None or (start is not None and stamp < start) or (stop is not None and stamp >= stop):
                continue
            yield conn, stamp, raw
        for item in self._found_lost:
            _lost(self.lost, wanted, start, stop, *item)
        self.stopped = self._stop_info


def _mcap_str(data: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, pos)
    if pos + 4 + n > len(data):
        raise struct.error(f"a string of {n} bytes runs past its record")
    return data[pos + 4:pos + 4 + n].decode(), pos + 4 + n


class _McapRecords:
    """The messages of a run of MCAP records (a chunk's, or one record), schemas and channels noted
    on the scan when ``collect``; after iterating, ``bad`` is the offset of a damaged message record
    that ended the run (None: read to the end, or cut short)."""

    def __init__(self, scan: McapScan, data: bytes, collect: bool, complete: bool = True) -> None:
        self.scan, self.data, self.collect, self.complete = scan, data, collect, complete
        self.bad: int | None = None

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        data, pos, scan = self.data, 0, self.scan
        while pos + 9 <= len(data):
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            start = pos + 9
            if start + length > len(data):
                if self.complete:
                    self.bad = pos
                return
            try:
                if op == 0x05:
                    channel, _seq, log_time = struct.unpack_from("<HIQ", data, start)
                    if length < 22:
                        raise struct.error(f"a message record of {length} bytes")
                    yield channel, log_time, data[start + 22:start + length]
                elif self.collect and op == 0x03:
                    sid = struct.unpack_from("<H", data, start)[0]
                    name, p = _mcap_str(data, start + 2)
                    enc, p = _mcap_str(data, p)
                    (dlen,) = struct.unpack_from("<I", data, p)
                    scan._schemas[sid] = (name, enc, data[p + 4:p + 4 + dlen].decode())
                elif self.collect and op == 0x04:
                    cid, sid = struct.unpack_from("<HH", data, start)
                    topic, p = _mcap_str(data, start + 4)
                    menc, p = _mcap_str(data, p)
                    name, enc, text = scan._schemas.get(sid, ("", "", ""))
                    fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL,
                           "omgidl": MessageDefinitionFormat.IDL}.get(enc, MessageDefinitionFormat.NONE)
                    if cid not in scan._conns:
                        scan._conns[cid] = Connection(cid, topic, name, MessageDefinition(fmt, text), "", 0,
                                                      ConnectionExtRosbag2(menc, []), scan)
            except (struct.error, UnicodeDecodeError) as exc:
                LOG.warning("%s: a damaged MCAP record (op 0x%02x) at offset %d is left out (%s)", scan.path, op,
                            pos, exc)
                if op == 0x05:
                    self.bad = pos
                    return
            pos = start + length


# --------------------------------------------------------------------------- open


def open_bag(paths: Sequence[str | os.PathLike[str]]) -> BagSource:
    """Open one ROS 2 bag or one or more ROS 1 bags; a ROS 1 bag without an index is scanned."""
    items = [Path(p) for p in paths]
    missing = [str(p) for p in items if not p.exists()]
    if missing:
        raise BagError(f"bag not found: {', '.join(missing)}")
    fmts = {bag_format(p) for p in items}
    if len(fmts) > 1 or (len(items) > 1 and fmts != {"ros1"}):
        raise BagError(
            f"cannot read {', '.join(map(str, items))} as one recording",
            hint="give several ROS 1 .bag files, or one ROS 2 bag",
        )
    fmt = fmts.pop()
    for p in items:
        if p.is_file() and p.stat().st_size == 0:
            raise BagError(f"{p}: the bag is empty (0 bytes)")
    for f in _storage_files(items, fmt) if fmt != "ros2-sqlite3" else ():  # (sqlite3: the scan tells more)
        _check_magic(f, fmt)
    target: list[Path] = items
    if fmt != "ros1":
        target = [_ros2_target(items[0])]
    db = _sqlite_file(items[0]) if fmt == "ros2-sqlite3" else None
    if db is not None and (not (db.parent / "metadata.yaml").is_file() or db.with_name(db.name + "-wal").exists()):
        return _sqlite_scan(db, items[0], "no metadata.yaml (the recorder did not close the bag)"
                            if not (db.parent / "metadata.yaml").is_file() else "a write-ahead log is left over")
    try:
        return AnySource(target, fmt)
    except BagError as exc:
        if db is not None and _has_magic(db, SQLITE_MAGIC):
            return _sqlite_scan(db, items[0], f"rosbags cannot open it ({exc.__cause__ or exc.message})")
        if fmt == "ros1" and len(items) == 1 and _has_magic(items[0], ROS1_MAGIC):
            LOG.warning("%s; scanning the file sequentially", exc.message)
            scan = Ros1Scan(items[0])
            scan.stopped = scan._scan_stop
            scan.recovered_why = exc.message
            return _scanned(scan)
        mcap = _mcap_file(items[0]) if fmt == "ros2-mcap" and len(items) == 1 else None
        if mcap is not None and _has_magic(mcap, MCAP_MAGIC):
            LOG.warning("%s; scanning the file sequentially", exc.message)
            mscan = McapScan(mcap, items[0])
            mscan.recovered_why = exc.message
            return _scanned(mscan)
        raise


MAGICS = {"ros1": (ROS1_MAGIC, "a ROS 1 bag"), "ros2-mcap": (MCAP_MAGIC, "an MCAP file")}


def _storage_files(items: Sequence[Path], fmt: str) -> list[Path]:
    """The files that hold the messages: the .bag files, or the .mcap/.db3 files of a ROS 2 bag."""
    ext = {"ros1": ".bag", "ros2-mcap": ".mcap"}[fmt]
    out: list[Path] = []
    for p in items:
        out.extend(sorted(p.glob(f"*{ext}")) if p.is_dir() else [p])
    return out


def _check_magic(path: Path, fmt: str) -> None:
    """Refuse a file that does not start as its format's files do (random bytes, another format)."""
    magic, what = MAGICS[fmt]
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(magic))
    except OSError as exc:
        raise BagError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    if head != magic:
        raise BagError(f"{path}: not {what}: its first bytes are {head.hex()}, not the format's {magic.hex()} "
                       f"({magic.decode('latin-1').strip()!r})",
                       hint="the file is damaged from its first byte, or is not a bag; check which file was "
                       "copied here")


def _scanned(scan: BagSource) -> BagSource:
    """A scanned bag, with a warning when the scan found every message (only the index or summary was lost)."""
    if scan.stopped is None:
        LOG.warning("%s: all %d messages were read, nothing lost", scan.name,
                    sum(c.msgcount for c in scan.connections))
    return scan


def _ros2_target(path: Path) -> Path:
    """rosbags reads a ROS 2 bag from its directory, or a lone .mcap/.db3 file without metadata
    (a directory without metadata.yaml: its one storage file)."""
    if path.is_file() and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        files = sorted([*path.glob("*.mcap"), *path.glob("*.db3")])
        if len(files) == 1:
            return files[0]
    return path


def _sqlite_file(path: Path) -> Path | None:
    """The bag's one .db3 file (None: a split bag, left to rosbags and metadata.yaml)."""
    if path.is_file():
        return path
    files = sorted(path.glob("*.db3"))
    if len(files) > 1 and not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: {len(files)} .db3 files and no metadata.yaml to say how they fit together",
                       hint="extract them one at a time, or rebuild metadata.yaml with 'ros2 bag reindex'")
    return files[0] if len(files) == 1 else None


def _sqlite_scan(db: Path, name: Path, why: str) -> BagSource:
    """A sqlite3 bag read by the recovery scan (vbcli.bag.sqlite3scan), with a warning saying why and what was lost."""
    from vbcli.bag.sqlite3scan import Sqlite3Scan

    wal = db.with_name(db.name + "-wal")
    LOG.warning("%s: %s; reading %s%s directly", name, why, db.name,
                f" and its write-ahead log {wal.name}" if wal.exists() else "")
    scan = Sqlite3Scan(db, name)
    scan.recovered_why = why
    return _scanned(scan)


def _has_magic(path: Path, magic: bytes) -> bool:
    with open(path, "rb") as handle:
        return handle.read(len(magic)) == magic


def _mcap_file(path: Path) -> Path | None:
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    return files[0] if len(files) == 1 else None
