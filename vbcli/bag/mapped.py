"""Messages of indexed ROS 1 bags and MCAP files, read through their memory map.

rosbags' readers copy every chunk (``read`` into bytes, then a ``BytesIO``),
copy every message out of it again and parse each record in Python objects
(ROS 1: a generic ``Header`` per record and a ``heapq.merge`` over the
per-connection indexes).  For a bag of camera frames that work, not the
disk, is the cost.  The readers here use what rosbags has already read at
open (ROS 1: ``Reader.indexes`` and ``Reader.chunks``; MCAP: the chunk
index) and yield the same messages in the same order, but

* map the file (``mmap``) and yield each message's data as a read-only
  ``memoryview`` of it when its chunk is uncompressed: only the pages a
  consumer touches are read, and a frame's bytes are copied only when they
  are written out (:meth:`Mapped.locate` gives their offset in the file);
* decompress compressed chunks with rosbags' own decompressors (and check an
  MCAP chunk's CRC where it has one, as rosbags does);
* ROS 1: order the index with one stable numpy sort (ties keep connection
  order, as ``heapq.merge`` does); 32 bytes per selected message.

:func:`mapped_messages` picks the reader for a set of connections, or None
when they are not from such a file (ROS 2 sqlite3, a recovery scan).
"""

from __future__ import annotations

import heapq
import mmap
import os
import struct
import zlib
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag1.reader import Compression, decompressors
from rosbags.rosbag2.storage_mcap import decompress as mcap_decompress

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MCAP_MSG = struct.Struct("<HIQ")  # channel id, sequence, log time
_MCAP_MESSAGE = 0x05
_OP_MSGDATA = 2
_OP_CONNECTION = 7
_BLOCK = 4096  # index entries turned into Python ints at a time
_AROUND = 1 << 18  # released around a finished chunk: more than the kernel's fault-around window


_IDENTITY = decompressors[Compression.NONE.value]


class IndexMismatch(ValueError):
    """A chunk's record disagrees with the bag's index (a damaged bag)."""


def _ros1(connections: Sequence[Connection]) -> bool:
    """All connections belong to open rosbags ROS 1 readers whose index this module can use."""
    for conn in connections:
        owner = getattr(conn, "owner", None)
        if owner is None or not hasattr(owner, "indexes") or not hasattr(owner, "chunks"):
            return False
        if getattr(owner, "bio", None) is None or conn.id not in owner.indexes:
            return False
    return True


def _order(connections: Sequence[Connection], start: int | None,
           stop: int | None) -> tuple[np.ndarray, list[Any], list[Connection]]:
    """Index entries of ``connections`` in rosbags' order.

    Returns ``(n, 5)`` rows (time, reader, chunk position, offset in the chunk, connection rank),
    the readers (rosbags ROS 1 ``Reader`` objects) and the connections by rank.
    """
    readers: list[Any] = []
    rows = []
    which = []
    for rank, conn in enumerate(connections):
        owner: Any = conn.owner
        if owner not in readers:
            readers.append(owner)
        entries = owner.indexes[conn.id]
        if not entries:
            continue
        arr = np.array(entries, dtype=np.int64).reshape(-1, 3)  # IndexData(time, chunk_pos, offset)
        keep = np.ones(len(arr), bool)
        if start is not None:
            keep &= arr[:, 0] >= start
        if stop is not None:
            keep &= arr[:, 0] < stop
        arr = arr[keep]
        block = np.empty((len(arr), 4), np.int64)
        block[:, 0] = arr[:, 0]
        block[:, 1] = readers.index(owner)
        block[:, 2:] = arr[:, 1:]
        rows.append(block)
        which.append(np.full(len(arr), rank, np.int64))
    if not rows:
        return np.empty((0, 5), np.int64), readers, list(connections)
    table = np.concatenate(rows)
    ranks = np.concatenate(which)
    # heapq.merge in rosbags: by time; equal times by connection (the order given), then index order.
    # AnyReader merges several bags by time too, the bags in an arbitrary order: here, the order opened.
    order = np.lexsort((ranks, table[:, 1], table[:, 0]))
    return np.column_stack([table[order], ranks[order]]), readers, list(connections)


def _record(view: memoryview, pos: int) -> tuple[int, int, int, int]:
    """The record at ``pos`` of a chunk -> (op, conn id or -1, data start, data end)."""
    (hlen,) = _U32.unpack_from(view, pos)
    pos += 4
    end = pos + hlen
    op = -1
    conn = -1
    while pos < end:
        (flen,) = _U32.unpack_from(view, pos)
        pos += 4
        field = view[pos:pos + flen]
        if field[:3] == b"op=" and flen == 4:
            op = field[3]
        elif field[:5] == b"conn=":
            (conn,) = _U32.unpack_from(field, 5)
        pos += flen
    if pos != end:
        raise IndexMismatch(f"record header at chunk offset {end - hlen - 4} is malformed")
    (dlen,) = _U32.unpack_from(view, end)
    start = end + 4
    if start + dlen > len(view):
        raise IndexMismatch(f"record at chunk offset {end - hlen - 4} runs past the end of its chunk")
    return op, conn, start, start + dlen


class Mapped:
    """Memory maps of the files messages are read from, and where a message's bytes lie in them."""

    def __init__(self, files: Sequence[Any]) -> None:
        self._files = list(files)  # objects with an open ``bio`` and a ``path``
        self.paths = [str(f.path) for f in self._files]
        self._maps: dict[int, tuple[mmap.mmap, memoryview, int]] = {}  # file -> (map, view, address)
        # messages of damaged chunks, as met (``BagSource.lost``): (topic, first stamp, count, reason)
        self.lost: list[tuple[str | None, int | None, int | None, str]] = []
        self._lost_at: dict[tuple[Any, ...], int] = {}  # key -> its entry in ``lost`` (until it is emptied)

    def _lose(self, key: tuple[Any, ...], topic: str, stamp: int, count: int, reason: str) -> None:
        """Note ``count`` messages of ``topic`` lost with a damaged chunk (``key``: the chunk and topic;
        the ones of one chunk and topic met before the next message read are one entry)."""
        if not self.lost:  # the reader's caller took the entries: start afresh
            self._lost_at = {}
        at = self._lost_at.get(key)
        if at is not None:
            t, first, n, why = self.lost[at]
            self.lost[at] = (t, first, (n or 0) + count, why)
            return
        self._lost_at[key] = len(self.lost)
        self.lost.append((topic, stamp, count, reason))

    def _map(self, rdr: int) -> tuple[mmap.mmap, memoryview, int]:
        if rdr not in self._maps:
            mm = mmap.mmap(self._files[rdr].bio.fileno(), 0, access=mmap.ACCESS_READ)
            self._maps[rdr] = (mm, memoryview(mm), np.frombuffer(mm, np.uint8, 1).ctypes.data)
        return self._maps[rdr]

    def __iter__(self) -> Iterator[tuple[Connection, int, memoryview]]:
        raise NotImplementedError

    def _check(self, rdr: int, end: int, what: str) -> None:
        """The file still reaches ``end``: touching a page of a map beyond the end of its file would
        kill the process (SIGBUS), so a bag cut short while it is read stops here instead."""
        size = os.fstat(self._files[rdr].bio.fileno()).st_size
        if end > min(size, len(self._maps[rdr][0])):
            raise EOFError(f"{what} ends at byte {end}, the file at {size} (cut short while it was read?)")

    def _release(self, rdr: int, start: int, end: int) -> None:
        """Unmap the pages of ``[start, end)`` from this process (the page cache keeps them).

        Touching a mapped page maps its neighbours too (Linux maps up to 64 KiB
        around a fault), so without this the resident size would grow to the
        bag's size; the range is widened by ``_AROUND`` on both sides for the
        pages faults at its edges mapped.  A view still held simply faults its
        pages back in.
        """
        mm = self._maps[rdr][0]
        start, end = max(0, start - _AROUND), end + _AROUND  # what faults near the edges mapped too
        lo = start - start % mmap.PAGESIZE
        hi = min(len(mm), end + (-end) % mmap.PAGESIZE)
        if hi > lo:
            mm.madvise(mmap.MADV_DONTNEED, lo, hi - lo)

    def locate(self, arr: np.ndarray) -> tuple[str, int] | None:
        """``(bag file, byte offset)`` of ``arr``'s bytes in the bag, or None.

        ``arr`` must view a message yielded from an uncompressed chunk
        (``np.frombuffer`` of it); None for anything else.
        """
        if not arr.flags.c_contiguous or arr.dtype.itemsize != 1:
            return None
        base = arr.base
        while isinstance(base, np.ndarray):
            base = base.base
        if not isinstance(base, memoryview):
            return None
        for rdr, (mm, _, address) in self._maps.items():
            if base.obj is mm:
                at = arr.ctypes.data - address
                return (self.paths[rdr], at) if at >= 0 and at + arr.size <= len(mm) else None
        return None


class Ros1Messages(Mapped):
    """``(connection, receive time ns, data)`` of indexed ROS 1 bags, as rosbags' ``AnyReader.messages``."""

    def __init__(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> None:
        table, readers, conns = _order(connections, start, stop)
        super().__init__(readers)
        self._table, self._conns = table, conns

    def _done(self, rdr: int, chunk_pos: int) -> None:
        chunk = self._files[rdr].chunks[chunk_pos]
        self._release(rdr, chunk.datapos, chunk.datapos + chunk.datasize)

    def __iter__(self) -> Iterator[tuple[Connection, int, memoryview]]:
        current: tuple[int, int] = (-1, -1)
        view = memoryview(b"")
        conns = self._conns
        bad: dict[tuple[int, int], str] = {}  # damaged chunks: their messages not yet read are lost
        for first in range(0, len(self._table), _BLOCK):
            for time, rdr, chunk_pos, offset, rank in self._table[first:first + _BLOCK].tolist():
                conn = conns[rank]
                if (rdr, chunk_pos) in bad:
                    self._lose((rdr, chunk_pos, rank), conn.topic, time, 1, bad[rdr, chunk_pos])
                    continue
                try:
                    if (rdr, chunk_pos) != current:
                        if current[0] >= 0:
                            self._done(*current)
                        current = (rdr, chunk_pos)
                        view = self._view(rdr, chunk_pos)
                    op, cid, lo, hi = _record(view, offset)
                    while op == _OP_CONNECTION:  # rosbags skips connection records the index points at
                        op, cid, lo, hi = _record(view, hi)
                    if op != _OP_MSGDATA or cid != conn.id:
                        raise IndexMismatch(f"offset {offset}: expected message data of connection {conn.id}, "
                                            f"found op {op} connection {cid}")
                except (IndexMismatch, struct.error) as exc:
                    bad[rdr, chunk_pos] = f"{self.paths[rdr]}: chunk at byte {chunk_pos} is damaged ({exc})"
                    self._lose((rdr, chunk_pos, rank), conn.topic, time, 1, bad[rdr, chunk_pos])
                    continue
                yield conn, time, view[lo:hi]
        if current[0] >= 0:
            self._done(*current)

    def _view(self, rdr: int, chunk_pos: int) -> memoryview:
        """The records of a chunk (a view of the map when uncompressed); ``IndexMismatch`` when its
        data cannot be decompressed, ``EOFError`` when the file no longer holds it."""
        chunk = self._files[rdr].chunks[chunk_pos]
        _mm, whole, _ = self._map(rdr)
        end = chunk.datapos + chunk.datasize
        self._check(rdr, end, f"chunk at byte {chunk_pos}")
        if chunk.decompressor is _IDENTITY:
            return whole[chunk.datapos:end]
        try:
            return memoryview(chunk.decompressor(bytes(whole[chunk.datapos:end]))).toreadonly()
        except Exception as exc:  # noqa: BLE001 (each decompressor raises its own errors)
            raise IndexMismatch(f"its data cannot be decompressed: {exc}") from exc


class McapMessages(Mapped):
    """``(connection, log time ns, data)`` of a ROS 2 MCAP bag, as rosbags' ``Reader.messages``.

    The bag's files are read one after the other (as rosbags does); in each,
    the chunks that hold wanted messages in the window are merged by time,
    ties in file order.
    """

    def __init__(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> None:
        owner: Any = connections[0].owner
        super().__init__(owner.storages)
        self._wanted = list(connections)
        self._start, self._stop = start, stop

    def __iter__(self) -> Iterator[tuple[Connection, int, memoryview]]:
        for rank, storage in enumerate(self._files):
            channels = {c.id: conn for c in storage.connections
                        for conn in self._wanted if (conn.topic, conn.msgtype) == (c.topic, c.msgtype)}
            gens = []
            for chunk in storage.chunks:
                if ((self._start is not None and chunk.message_end_time < self._start)
                        or (self._stop is not None and chunk.message_start_time >= self._stop)
                        or not any(chunk.channel_count.get(cid, 0) for cid in channels)):
                    continue
                lo = chunk.message_start_time if self._start is None else self._start
                hi = chunk.message_end_time + 1 if self._stop is None else self._stop
                gens.append(self._chunk(rank, chunk, channels, lo, hi))
            for time, _at, _pos, conn, data in heapq.merge(*gens):
                if conn is not None:
                    yield conn, time, data

    def _chunk(self, rank: int, chunk: Any, channels: dict[int, Connection], lo: int,
               hi: int) -> Iterator[tuple[int, int, int, Connection | None, memoryview]]:
        """A chunk's messages in ``[lo, hi)`` sorted by time; first a marker at its start time (read lazily).

        A damaged chunk (CRC, compression, a record running past its end) yields the messages before
        the damage and notes the rest of its wanted messages as lost (its index counts them per channel).
        """
        at = chunk.chunk_start_offset
        yield chunk.message_start_time, at, -1, None, memoryview(b"")
        _mm, whole, _ = self._map(rank)
        begin = at + 9 + 40 + len(chunk.compression)  # op, length, 3 times + CRC, compression, size
        end = begin + chunk.compressed_size
        self._check(rank, end, f"MCAP chunk at byte {at}")
        out: list[tuple[int, int, int, Connection | None, memoryview]] = []
        try:
            (crc,) = _U32.unpack_from(whole, at + 9 + 24)
            if chunk.compression:
                view = memoryview(mcap_decompress(bytes(whole[begin:end]), chunk.compression,
                                                  chunk.uncompressed_size, crc)).toreadonly()
            else:
                view = whole[begin:end]
                if crc and zlib.crc32(view) != crc:
                    raise IndexMismatch("CRC mismatch")
            pos, size = 0, len(view)
            while pos < size:
                op = view[pos]
                (length,) = _U64.unpack_from(view, pos + 1)
                body = pos + 9
                if body + length > size:
                    raise IndexMismatch("a record runs past the chunk's end")
                if op == _MCAP_MESSAGE:
                    cid, _seq, log_time = _MCAP_MSG.unpack_from(view, body)
                    conn = channels.get(cid)
                    if conn is not None and lo <= log_time < hi:
                        out.append((log_time, at, pos, conn, view[body + 22:body + length]))
                pos = body + length
        except Exception as exc:  # noqa: BLE001 (IndexMismatch, struct.error, the decompressors' own errors)
            reason = f"{self.paths[rank]}: MCAP chunk at byte {at} is damaged ({exc})"
            for cid, conn in channels.items():
                lost = chunk.channel_count.get(cid, 0) - sum(1 for item in out if item[3] is conn)
                if lost > 0:
                    self._lose((rank, at, cid), conn.topic, max(lo, chunk.message_start_time), lost, reason)
        out.sort(key=_time_of)  # stable: ties keep their order in the chunk
        yield from out
        self._release(rank, at, end)


def _time_of(item: tuple[int, int, int, Any, memoryview]) -> int:
    return item[0]


def _mcap(connections: Sequence[Connection]) -> bool:
    owners = {id(getattr(c, "owner", None)) for c in connections}
    if len(owners) != 1:
        return False
    storages: Any = getattr(connections[0].owner, "storages", None)
    return bool(storages) and all(type(s).__name__ == "McapReader" and getattr(s, "bio", None) is not None
                                  and hasattr(s, "chunks") for s in storages)


def mapped_messages(connections: Sequence[Connection], fmt: str, start: int | None = None,
                    stop: int | None = None) -> Mapped | None:
    """The mapped reader for ``connections`` of an open rosbags reader, or None where there is none."""
    if not connections:
        return None
    if fmt == "ros1" and _ros1(connections):
        return Ros1Messages(connections, start, stop)
    if fmt == "ros2-mcap" and _mcap(connections):
        return McapMessages(connections, start, stop)
    return None
