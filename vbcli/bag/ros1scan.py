"""Recovery reader for ROS 1 bags without a usable index (a recorder that died, a copy cut short):
``Ros1Scan`` reads the chunks from the start; a damaged chunk loses its own messages only."""

from __future__ import annotations

import os
import struct
from collections.abc import Generator, Iterator, Sequence
from pathlib import Path
from typing import Any, BinaryIO

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    MessageDefinition,
    MessageDefinitionFormat,
)
from rosbags.rosbag1.reader import decompressors

from vbcli.bag.base import LOG, ROS1_MAGIC, BagSource, Stop, note_lost
from vbcli.bag.types import Raw
from vbcli.errors import BagError, described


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
        self._tally(records, self._conns, "ros1")
        self.stopped = self._stop_info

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
                note_lost(self.lost, wanted, start, stop, *item)
                continue
            conn_id, stamp, raw = item
            conn = wanted.get(conn_id)
            if conn is None or (start is not None and stamp < start) or (stop is not None and stamp >= stop):
                continue
            yield conn, stamp, raw
        self.stopped = self._stop_info



MAX_RECORD = 1 << 31  # no record header is this long: a damaged length


def _read_record(handle: BinaryIO) -> tuple[dict[str, bytes], bytes, str]:
    """The next record: (header fields, data, "" or what was cut off when the file ends inside its data)."""
    head = handle.read(4)
    if len(head) < 4:
        raise EOFError("header length cut off")
    (hlen,) = struct.unpack("<I", head)
    left = os.fstat(handle.fileno()).st_size - handle.tell()  # a damaged length: no read past the end
    hdr = handle.read(min(hlen, left))
    if len(hdr) < hlen:
        raise EOFError("header cut off")
    fields, _ = _read_header(head + hdr, 0)
    dhead = handle.read(4)
    if hlen > MAX_RECORD or not fields:
        raise RecordError(f"a record header of {hlen} bytes with fields {sorted(fields)}")
    if len(dhead) < 4:
        raise EOFError("data length cut off")
    (dlen,) = struct.unpack("<I", dhead)
    data = handle.read(min(dlen, os.fstat(handle.fileno()).st_size - handle.tell()))
    cut = f"data cut off after {len(data)} of {dlen} bytes" if len(data) < dlen else ""
    return fields, data, cut


