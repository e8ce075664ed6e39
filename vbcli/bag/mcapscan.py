"""Recovery reader for MCAP files without their summary or footer (a recording cut short):
``McapScan`` reads the records from the start; a damaged chunk loses its own messages only."""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Generator, Iterator, Sequence
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)

from vbcli.bag.base import LOG, MCAP_MAGIC, BagSource, Stop, note_lost
from vbcli.bag.types import Raw
from vbcli.errors import BagError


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
            size = os.fstat(handle.fileno()).st_size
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
                rec = handle.read(min(length, size - handle.tell()))  # (a damaged length: no huge read)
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
                note_lost(self.lost, wanted, start, stop, *item)
            self._found_lost.clear()
            conn = wanted.get(conn_id)
            if conn is None or (start is not None and stamp < start) or (stop is not None and stamp >= stop):
                continue
            yield conn, stamp, raw
        for item in self._found_lost:
            note_lost(self.lost, wanted, start, stop, *item)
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


