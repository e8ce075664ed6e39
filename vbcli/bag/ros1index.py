"""Messages of indexed ROS 1 bags, read through rosbags' index without copying their bytes.

rosbags' ``Reader.messages`` merges the per-connection indexes with
``heapq.merge`` (a Python comparison per message), copies each chunk into a
``BytesIO`` and parses every record header with its generic ``Header``
class.  For a bag of camera frames that Python work, not the disk, is the
cost.  :func:`indexed_messages` uses the index rosbags has already read
(``Reader.indexes``, ``Reader.chunks``) and yields the same messages in the
same order, but

* orders them with one stable numpy sort of the index times (ties keep
  connection order, as ``heapq.merge`` does),
* reads each chunk once with ``os.pread`` (rosbags' file position is left
  alone) and decompresses it with rosbags' own decompressors,
* yields each message's data as a ``memoryview`` slice of the chunk, so a
  frame's bytes are copied only when they are written out.

The index arrays cost 32 bytes per selected message (rosbags' own index
holds the same entries as Python tuples).
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag1.reader import Compression, decompressors

_U32 = struct.Struct("<I")
_OP_MSGDATA = 2
_OP_CONNECTION = 7
_BLOCK = 4096  # index entries turned into Python ints at a time


_IDENTITY = decompressors[Compression.NONE.value]


class IndexMismatch(ValueError):
    """A chunk's record disagrees with the bag's index (a damaged bag)."""


def supports(connections: Sequence[Connection]) -> bool:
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
    """Index entries of ``connections`` in rosbags' order: ``(n, 4)`` rows (time, reader, chunk_pos, offset)."""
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
        if field[:3] == b"op=":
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


class IndexedMessages:
    """``(connection, receive time ns, data)`` in time order, as rosbags' ``AnyReader.messages``.

    ``connections`` come from an open ``AnyReader`` over ROS 1 bags
    (:func:`supports`).  ``data`` is a read-only view: into the file's
    memory map for an uncompressed chunk (only the pages a consumer touches
    are read), into the decompressed chunk otherwise; it keeps them alive for
    as long as it is referenced.  :meth:`locate` tells where a slice of a
    message lies in its bag file.
    """

    def __init__(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> None:
        self._table, self._readers, self._conns = _order(connections, start, stop)
        self.paths = [str(r.path) for r in self._readers]
        self._maps: dict[int, tuple[mmap.mmap, memoryview, int]] = {}  # reader -> (map, view, address)

    def _map(self, rdr: int) -> tuple[mmap.mmap, memoryview, int]:
        if rdr not in self._maps:
            mm = mmap.mmap(self._readers[rdr].bio.fileno(), 0, access=mmap.ACCESS_READ)
            self._maps[rdr] = (mm, memoryview(mm), np.frombuffer(mm, np.uint8, 1).ctypes.data)
        return self._maps[rdr]

    def __iter__(self) -> Iterator[tuple[Connection, int, memoryview]]:
        current: tuple[int, int] = (-1, -1)
        view = memoryview(b"")
        conns, readers = self._conns, self._readers
        for first in range(0, len(self._table), _BLOCK):
            for time, rdr, chunk_pos, offset, rank in self._table[first:first + _BLOCK].tolist():
                if (rdr, chunk_pos) != current:
                    chunk = readers[rdr].chunks[chunk_pos]
                    mm, whole, _ = self._map(rdr)
                    end = chunk.datapos + chunk.datasize
                    if end > len(mm):
                        raise EOFError(f"chunk at byte {chunk_pos} ends at byte {end}, the file at {len(mm)}")
                    if chunk.decompressor is _IDENTITY:
                        view = whole[chunk.datapos:end]
                    else:
                        view = memoryview(chunk.decompressor(bytes(whole[chunk.datapos:end]))).toreadonly()
                    current = (rdr, chunk_pos)
                conn = conns[rank]
                op, cid, lo, hi = _record(view, offset)
                while op == _OP_CONNECTION:  # rosbags skips connection records the index points at
                    op, cid, lo, hi = _record(view, hi)
                if op != _OP_MSGDATA or cid != conn.id:
                    raise IndexMismatch(f"chunk at byte {chunk_pos}, offset {offset}: expected message data "
                                        f"of connection {conn.id}, found op {op} connection {cid}")
                yield conn, time, view[lo:hi]

    def locate(self, arr: np.ndarray) -> tuple[int, int] | None:
        """``(file index into paths, byte offset)`` of ``arr``'s bytes in the bag, or None.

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
                return (rdr, at) if at >= 0 and at + arr.size <= len(mm) else None
        return None
