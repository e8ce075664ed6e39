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

import logging
import os
import struct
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
        except AnyReaderError as exc:
            hint = {
                "ros2-mcap": "the file may be truncated or corrupt; 'mcap recover IN -o OUT' (mcap CLI) rebuilds "
                "a readable file from what is left",
                "ros2-sqlite3": "the database may be truncated or corrupt; sqlite3's '.recover' can salvage the "
                "rows, then 'ros2 bag reindex' rebuilds metadata.yaml",
            }.get(fmt)
            raise BagError(f"{self.name}: cannot open the bag: {exc}", hint=hint) from exc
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


def _read_header(data: bytes, pos: int) -> tuple[dict[str, bytes], int]:
    """A ROS 1 record header at ``pos`` -> (fields, position after it)."""
    (size,) = struct.unpack_from("<I", data, pos)
    pos += 4
    end = pos + size
    if end > len(data):
        raise EOFError("record header runs past the end")
    fields: dict[str, bytes] = {}
    while pos < end:
        (flen,) = struct.unpack_from("<I", data, pos)
        pos += 4
        name, _, value = data[pos:pos + flen].partition(b"=")
        fields[name.decode()] = value
        pos += flen
    return fields, end


def _time(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value)
    return sec * 1_000_000_000 + nsec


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
        """Records in file order: ("msg", (conn, time, raw)); stops at the first incomplete one."""
        self._stop_info: Stop | None = None
        size = os.path.getsize(self.path)
        count = 0
        last: int | None = None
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
                op = fields.get("op", b"\0")[0]
                if op == 5:  # chunk
                    compression = fields.get("compression", b"none").decode()
                    try:
                        raw = data if cut and compression == "none" else decompressors[compression](data)
                    except Exception as exc:
                        self._stop_info = Stop(str(self.path), f"chunk cannot be decompressed ({exc})", pos, last, count)
                        return
                    for item in self._chunk_records(raw, collect):
                        count += 1
                        last = item[1]
                        yield "msg", item
                if cut:
                    self._stop_info = Stop(
                        str(self.path), f"file ends inside a record (op {op}, {cut})", handle.tell(), last, count
                    )
                    return
                elif op == 7 and collect:
                    self._add_connection(fields, data)
                elif op == 2:
                    item = (struct.unpack("<I", fields["conn"])[0], _time(fields["time"]), data)
                    count += 1
                    last = item[1]
                    yield "msg", item
                pos = handle.tell()
        self._stop_info = None

    def _chunk_records(self, raw: bytes, collect: bool) -> Iterator[tuple[int, int, bytes]]:
        """Complete records of a chunk's data (a cut chunk ends at its last complete record)."""
        pos = 0
        while pos + 4 <= len(raw):
            try:
                fields, pos = _read_header(raw, pos)
                (dlen,) = struct.unpack_from("<I", raw, pos)
            except (EOFError, struct.error):
                return
            pos += 4
            if pos + dlen > len(raw):
                return
            data = raw[pos:pos + dlen]
            pos += dlen
            op = fields.get("op", b"\0")[0]
            if op == 7:
                if collect:
                    self._add_connection(fields, data)
            elif op == 2:
                yield struct.unpack("<I", fields["conn"])[0], _time(fields["time"]), data

    def _add_connection(self, fields: dict[str, bytes], data: bytes) -> None:
        conn_id = struct.unpack("<I", fields["conn"])[0]
        if conn_id in self._conns:
            return
        info, _ = _read_header(struct.pack("<I", len(data)) + data, 0)
        topic = fields["topic"].decode()
        msgtype = info["type"].decode()
        if "/msg/" not in msgtype:
            pkg, _, name = msgtype.partition("/")
            msgtype = f"{pkg}/msg/{name}"
        msgdef = MessageDefinition(MessageDefinitionFormat.MSG, info.get("message_definition", b"").decode())
        self._conns[conn_id] = Connection(
            conn_id, topic if topic.startswith("/") else "/" + topic, msgtype, msgdef,
            info.get("md5sum", b"").decode(), 0, ConnectionExtRosbag1(None, None), self,
        )

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, Raw], None, None]:
        wanted = {c.id: c for c in (connections or self.connections)}
        for _kind, (conn_id, stamp, raw) in self._records(collect=False):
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
        if conn.msgdef.format == MessageDefinitionFormat.MSG:
            types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        elif conn.msgdef.format == MessageDefinitionFormat.IDL:
            sep = "=" * 80 + "\n"
            parts = conn.msgdef.data.split(sep)[1:] if conn.msgdef.data.startswith(f"{sep}IDL: ") else [
                "IDL: \n" + conn.msgdef.data]
            for part in parts:
                types.update(get_types_from_idl(part.split("\n", 1)[1]))
    fallback = typestore_for("ros1" if ros == "ros1" else "ros2")
    types.update({k: v for k, v in fallback.fielddefs.items() if k not in types})
    store = get_typestore_empty()
    store.register(types)
    return store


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
        """Messages (channel, log time, data) in file order, record by record (memory: one chunk)."""
        self._stop_info: Stop | None = None
        count = 0
        last: int | None = None
        with open(self.path, "rb") as handle:
            if handle.read(8) != MCAP_MAGIC:
                raise BagError(f"{self.path}: not an MCAP file (bad magic)")
            while True:
                pos = handle.tell()
                head = handle.read(9)
                if len(head) < 9:
                    self._stop_info = Stop(str(self.path), "file ends between records", pos, last, count)
                    return
                op = head[0]
                (length,) = struct.unpack_from("<Q", head, 1)
                rec = handle.read(length)
                cut = len(rec) < length
                if op == 0x0F:  # data end: the summary follows, all messages were read
                    return
                if op == 0x06:
                    inner = self._chunk(rec, cut)
                    if inner is None:
                        self._stop_info = Stop(str(self.path), "a chunk is cut off or cannot be decompressed",
                                               pos, last, count)
                        return
                    items = self._parse(inner, collect)
                elif not cut:
                    items = self._parse(head + rec, collect)
                else:
                    items = iter(())
                for item in items:
                    count += 1
                    last = item[1]
                    yield item
                if cut:
                    self._stop_info = Stop(str(self.path), f"file ends inside a record (op 0x{op:02x})",
                                           handle.tell(), last, count)
                    return

    @staticmethod
    def _chunk(rec: bytes, cut: bool) -> bytes | None:
        """The records of a chunk (a cut chunk: only when uncompressed), or None."""
        if len(rec) < 32:
            return None
        size = struct.unpack_from("<Q", rec, 16)[0]
        (clen,) = struct.unpack_from("<I", rec, 28)
        compression = rec[32:32 + clen].decode()
        off = 32 + clen + 8
        payload = rec[off:]
        if cut:
            return payload if compression == "" else None
        from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

        try:
            return bytes(DECOMPRESSORS[compression](payload, size))
        except Exception:
            return None

    def _parse(self, data: bytes, collect: bool) -> Iterator[tuple[int, int, bytes]]:
        pos = 0
        while pos + 9 <= len(data):
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            start = pos + 9
            if start + length > len(data):
                return
            if op == 0x05:
                channel, _seq, log_time = struct.unpack_from("<HIQ", data, start)
                yield channel, log_time, data[start + 22:start + length]
            elif collect and op == 0x03:
                sid = struct.unpack_from("<H", data, start)[0]
                name, p = _mcap_str(data, start + 2)
                enc, p = _mcap_str(data, p)
                (dlen,) = struct.unpack_from("<I", data, p)
                self._schemas[sid] = (name, enc, data[p + 4:p + 4 + dlen].decode())
            elif collect and op == 0x04:
                cid, sid = struct.unpack_from("<HH", data, start)
                topic, p = _mcap_str(data, start + 4)
                menc, p = _mcap_str(data, p)
                name, enc, text = self._schemas.get(sid, ("", "", ""))
                fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL,
                       "omgidl": MessageDefinitionFormat.IDL}.get(enc, MessageDefinitionFormat.NONE)
                if cid not in self._conns:
                    self._conns[cid] = Connection(cid, topic, name, MessageDefinition(fmt, text), "", 0,
                                                  ConnectionExtRosbag2(menc, []), self)
            pos = start + length

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, Raw], None, None]:
        wanted = {c.id: c for c in (connections or self.connections)}
        for conn_id, stamp, raw in self._records(collect=False):
            conn = wanted.get(conn_id)
            if conn is None or (start is not None and stamp < start) or (stop is not None and stamp >= stop):
                continue
            yield conn, stamp, raw
        self.stopped = self._stop_info


def _mcap_str(data: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, pos)
    return data[pos + 4:pos + 4 + n].decode(), pos + 4 + n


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
            return scan
        mcap = _mcap_file(items[0]) if fmt == "ros2-mcap" and len(items) == 1 else None
        if mcap is not None and _has_magic(mcap, MCAP_MAGIC):
            LOG.warning("%s; scanning the file sequentially", exc.message)
            return McapScan(mcap, items[0])
        raise


def _ros2_target(path: Path) -> Path:
    """rosbags reads a ROS 2 bag from its directory, or a lone .mcap/.db3 file without metadata."""
    if path.is_file() and (path.parent / "metadata.yaml").is_file():
        return path.parent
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
    if scan.stopped is None:
        LOG.warning("%s: all %d messages were read, nothing lost", name, sum(c.msgcount for c in scan.connections))
    return scan


def _has_magic(path: Path, magic: bytes) -> bool:
    with open(path, "rb") as handle:
        return handle.read(len(magic)) == magic


def _mcap_file(path: Path) -> Path | None:
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    return files[0] if len(files) == 1 else None
