"""Recovery reader for ROS 2 sqlite3 bags that rosbags cannot read whole.

The cases users meet: a recorder that was killed (the ``.db3`` is there but
``metadata.yaml``, written at the end, is not; a ``-wal`` file may hold the
last transactions), a ``.db3`` copied short, and a ``.db3`` with a damaged
page.  ``Sqlite3Scan`` reads the rosbag2 schema with Python's ``sqlite3``
directly, read-only:

* With a ``-wal`` file, ``mode=ro`` so that the write-ahead log is read
  (rosbags opens with ``immutable=1``, which ignores it).  SQLite then needs
  the ``-shm`` index beside the database, and (re)builds it when it is
  missing or stale, so the folder must be writable unless ``-shm`` is there;
  the ``.db3`` and ``-wal`` are never written.  Where that fails the
  database is read without its log and the stop says what was left out.
  Without one, ``immutable=1`` (``mode=ro`` would leave an empty ``-wal``
  and ``-shm`` beside a database in WAL mode).
* ``PRAGMA writable_schema`` makes SQLite trust the file's real size over the
  page count in its header, so a file cut short opens.
* Rows are read in id (insertion) order straight from the table b-tree, never
  through the timestamp index; where SQLite reports a damaged page, the scan
  seeks past it (``id >= ?`` probes, doubling then bisecting) and reads on.
  Lost id ranges are reported in ``stopped``.
* ``messages()`` yields in timestamp order: the first pass measures how far
  any row arrives behind the latest timestamp before it (the lateness), the
  second holds back only rows within that lateness in a small heap.  Memory
  is one message plus the rows inside that window (recorder jitter: a few
  messages), not the bag.
"""

from __future__ import annotations

import collections
import heapq
import logging
import sqlite3
import urllib.parse
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)

from vbcli.bag.base import SQLITE_MAGIC, BagSource, Stop
from vbcli.bag.types import Raw
from vbcli.errors import BagError

LOG = logging.getLogger("vbcli.bag")

MIN_ID = -(2**63)
MAX_ID = 2**63 - 1
BATCH = 256  # rows a query
LATE_WARN_NS = 10_000_000_000  # a reorder window this long is worth a warning (memory)
TAIL = 16  # last rows checked against a page the end of the file cuts in two
ANCHOR = 4  # bytes of a row's payload before the cut that locate it in the cut page (a CDR header)
MSGDEF_FORMATS = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}


def sqlite_file(path: Path) -> Path | None:
    """The bag's one .db3 file (None: a split bag, left to rosbags and metadata.yaml)."""
    if path.is_file():
        return path
    files = sorted(path.glob("*.db3"))
    if len(files) > 1 and not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: {len(files)} .db3 files and no metadata.yaml to say how they fit together",
                       hint="extract them one at a time, or rebuild metadata.yaml with 'ros2 bag reindex'")
    return files[0] if len(files) == 1 else None


def recover_hint(db: Path) -> str:
    return (f"salvage the rows with sqlite3's .recover: 'sqlite3 {db} .recover | sqlite3 recovered.db3', "
            "then extract recovered.db3")


@dataclass(frozen=True)
class Damage:
    """Message ids the scan could not read: ``after`` was the last good id, ``resume`` the next (None: none)."""

    after: int | None
    resume: int | None
    error: str


class Sqlite3Scan(BagSource):
    """A ROS 2 sqlite3 bag read row by row, past damage; ``name`` is what the user gave (file or folder)."""

    def __init__(self, db: Path, name: Path) -> None:
        super().__init__([name], "ros2-sqlite3")
        self.recovered = True
        self.db = db
        self.wal = db.with_name(db.name + "-wal")
        self.wal_skipped = ""  # why the write-ahead log was not read, "" when it was (or there is none)
        self._con = self._connect()
        self._lateness = 0
        self._damage: list[Damage] = []
        try:
            conns = self._topics()
            self._topic_ids = set(conns)
            self._torn: set[int] = set()
            self._tail: collections.deque[int] = collections.deque(maxlen=TAIL)
            self._total = self._tally(self._first_pass(), conns, "ros2")
            torn = self._torn_rows()
            if torn:  # count again without them
                self._torn, self._damage, self._lateness = torn, [], 0
                self._total = self._tally(self._first_pass(), conns, "ros2")
        except BaseException:
            self._con.close()
            raise
        self.stopped = self._stop(self._damage)

    # ------------------------------------------------------------------ opening

    def _connect(self) -> sqlite3.Connection:
        quoted = urllib.parse.quote(str(self.db.resolve()))
        try:
            con = self._open(f"file:{quoted}?{'mode=ro' if self.wal.exists() else 'immutable=1'}")
        except sqlite3.OperationalError as exc:
            if not self.wal.exists():
                raise self._unreadable(exc) from exc
            # read-only folder without -shm: SQLite cannot index the log; read the database alone
            self.wal_skipped = (f"its write-ahead log {self.wal.name} cannot be read here ({exc}: the folder is "
                                f"read-only and has no {self.db.name}-shm); the messages in the log are left out")
            try:
                con = self._open(f"file:{quoted}?immutable=1")
            except sqlite3.OperationalError as again:
                raise self._unreadable(again) from again
        return con

    def _open(self, uri: str) -> sqlite3.Connection:
        con = sqlite3.connect(uri, uri=True, check_same_thread=False)
        try:
            con.execute("PRAGMA writable_schema=ON")  # a file cut short: trust its size, not the header
            con.execute("PRAGMA cell_size_check=ON")  # a page cut short: its cells refused, not read as garbage
            con.execute("PRAGMA query_only=ON")
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.OperationalError:
            con.close()
            raise
        except sqlite3.DatabaseError as exc:
            con.close()
            raise self._unreadable(exc) from exc
        if not {"topics", "messages"} <= tables:
            con.close()
            raise BagError(f"{self.db}: not a rosbag2 database (tables {sorted(tables)}, expected topics and messages)",
                           hint=recover_hint(self.db))
        self._tables = tables
        return con

    def _unreadable(self, exc: Exception) -> BagError:
        return BagError(f"{self.db}: the database cannot be read at all ({exc})", hint=recover_hint(self.db))

    def _topics(self) -> dict[int, Connection]:
        defs: dict[str, MessageDefinition] = {}
        if "message_definitions" in self._tables:
            try:
                for msgtype, enc, text in self._con.execute(
                        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"):
                    if enc in MSGDEF_FORMATS and text:
                        defs[msgtype] = MessageDefinition(MSGDEF_FORMATS[enc], text)
            except sqlite3.DatabaseError as exc:
                LOG.warning("%s: the stored message definitions cannot be read (%s); using the built-in types",
                            self.db, exc)
        try:
            cur = self._con.execute("SELECT * FROM topics ORDER BY id")
            cols = [d[0] for d in cur.description]
            rows = [dict(zip(cols, r, strict=True)) for r in cur]
        except sqlite3.DatabaseError as exc:
            raise BagError(f"{self.db}: the topics table cannot be read ({exc}), so no message can be assigned "
                           "to its topic", hint=recover_hint(self.db)) from exc
        good = [r for r in rows if isinstance(r.get("id"), int) and isinstance(r.get("name"), str)
                and isinstance(r.get("type"), str) and r["name"] and r["type"]]
        if len(good) < len(rows):
            LOG.warning("%s: %d rows of the topics table are damaged (no id, name or type); their messages "
                        "cannot be assigned to a topic and are left out", self.db, len(rows) - len(good))
        rows = good
        none = MessageDefinition(MessageDefinitionFormat.NONE, "")
        return {r["id"]: Connection(r["id"], r["name"], r["type"], defs.get(r["type"], none),
                                    r.get("type_description_hash") or "", 0,
                                    ConnectionExtRosbag2(r.get("serialization_format") or "cdr", []), self)
                for r in rows}

    # ------------------------------------------------------------------ rows

    def _rows(self, cols: str, damage: list[Damage], args: Sequence[Any] = ()) -> Iterator[tuple[Any, ...]]:
        """``SELECT id, topic_id, timestamp<cols>`` in id order, only rows that make sense.

        What cannot be read is skipped and appended to ``damage``: stretches
        SQLite reports as malformed, and rows it returns with empty or
        impossible fields (the cells of a page cut off by the end of the file
        read as zeros: id 0, NULL columns).  Rows are read in batches of
        ``BATCH``; Python's sqlite3 steps one row ahead and drops the row
        before an error, so after an error the scan re-reads one row a query.
        """
        sql = f"SELECT id, topic_id, timestamp{cols} FROM messages NOT INDEXED WHERE id >= ? ORDER BY id LIMIT ?"
        seek: int | None = MIN_ID  # the next id to read; only ever grows
        last: int | None = None  # the last good id
        bad = 0  # nonsense rows since the last good one
        careful = False
        while seek is not None:
            limit = 1 if careful else BATCH
            start, count = seek, 0
            try:
                for row in self._con.execute(sql, (*args, seek, limit)):
                    count += 1
                    if not self._valid(row, start):
                        bad += 1
                        continue
                    if bad:
                        damage.append(Damage(last, row[0], f"{bad} rows with damaged contents"))
                        bad = 0
                    last, seek = row[0], row[0] + 1
                    yield row
            except sqlite3.DatabaseError as exc:
                if not careful:
                    careful = True
                    continue
                error = str(exc)
            else:
                if count < limit:  # the end of the table
                    if bad:
                        damage.append(Damage(last, None, f"{bad} rows with damaged contents"))
                    return
                if seek > start:
                    careful = False
                    continue
                error = "rows with damaged contents"
            seek, resume = self._next_readable(sql, args, start)
            damage.append(Damage(last, resume, error + (f", {bad} rows with damaged contents" if bad else "")))
            bad, careful = 0, False

    def _valid(self, row: tuple[Any, ...], start: int) -> bool:
        """Fields that make sense (the data: bytes, or 0 for a row ``messages()`` does not want)."""
        return (None not in row and isinstance(row[0], int) and row[0] >= start and row[1] in self._topic_ids
                and isinstance(row[2], int) and (len(row) < 4 or isinstance(row[3], bytes) or row[3] == 0)
                and row[0] not in self._torn)

    def _torn_rows(self) -> set[int]:
        """Rows whose payload runs into the missing part of a last page the end of the file cuts in two.

        SQLite reads that page with zeros for the missing bytes and does not
        notice when they belong to an overflow page (the tail of one message's
        data).  Such a row's data ends with the bytes the file does hold of
        that page, then zeros only: the last rows read are checked for that.
        """
        cut = self._cut_page()
        if cut is None or cut[1] <= 4:
            return set()
        held = cut[0][4 : cut[1]]  # after the overflow page's next-page number
        torn = set()
        for row_id in self._tail:
            try:
                row = self._con.execute("SELECT data FROM messages WHERE id = ?", (row_id,)).fetchone()
            except sqlite3.DatabaseError:
                continue
            data = row[0] if row and isinstance(row[0], bytes) else b""
            at = data.rfind(held)
            if at >= 0 and at + len(held) < len(data) and not any(data[at + len(held):]):
                torn.add(row_id)
        return torn

    def _cut_page(self) -> tuple[bytes, int] | None:
        """The last page, when the end of the file cuts it: (the page as SQLite reads it, the held
        bytes then zeros; how many bytes of it the file holds); None when the file ends on a page."""
        page = _page_size(self.db)
        size = self.db.stat().st_size
        if page is None or size % page == 0:
            return None
        with open(self.db, "rb") as handle:
            handle.seek(size - size % page)
            held = handle.read()
        return held + bytes(page - len(held)), len(held)

    def _next_readable(self, sql: str, args: Sequence[Any], start: int) -> tuple[int | None, int | None]:
        """Past damage at ``start``: (the first seek point > ``start`` that reads, the id found there).

        Seeks ``start + 1, + 2, + 4 ...`` until a read succeeds, then bisects
        back to the first such point (about 2 log2(ids lost) probes).  (None,
        None) when nothing after ``start`` can be read.
        """

        def probe(at: int) -> tuple[bool, int | None]:  # (readable, first id >= at or None: no more rows)
            try:
                row = self._con.execute(sql, (*args, at, 1)).fetchone()
            except sqlite3.DatabaseError:
                return False, None
            if row is None:
                return True, None
            return (True, row[0]) if self._valid(row, at) else (False, None)

        bad, step = start, 1
        while True:
            at = min(start + step, MAX_ID)
            ok, found = probe(at)
            if ok:
                break
            if at == MAX_ID:
                return None, None
            bad, step = at, step * 2
        good = at
        while good - bad > 1:
            mid = (bad + good) // 2
            ok, first = probe(mid)
            if ok:
                good, found = mid, first
            else:
                bad = mid
        return (None, None) if found is None else (good, found)

    def _first_pass(self) -> Iterator[tuple[int, int]]:
        """(topic id, timestamp) of every readable row; measures the lateness for ``messages()``."""
        latest: int | None = None
        for row_id, topic_id, stamp in self._rows("", self._damage):
            self._tail.append(row_id)
            if latest is None or stamp > latest:
                latest = stamp
            elif latest - stamp > self._lateness:
                self._lateness = latest - stamp
            yield topic_id, stamp
        if self._lateness:
            LOG.log(logging.WARNING if self._lateness > LATE_WARN_NS else logging.INFO,
                    "%s: rows arrive up to %.3f s behind the newest stamp; reordered by time (the messages of "
                    "that span are held in memory)", self.db, self._lateness / 1e9)

    def _stop(self, damage: list[Damage], lost: int = 0) -> Stop | None:
        """The damage found (or a log left out) as a Stop, None when everything was read."""
        if not damage and not self.wal_skipped:
            return None
        skipped = [d for d in damage if d.resume is not None]
        tail = damage[-1] if damage and damage[-1].resume is None else None
        notes = ["skipped unreadable messages: " + ", ".join(f"ids {_span(d)} ({d.error})" for d in skipped)
                 ] if skipped else []
        if self.wal_skipped:
            notes.append(self.wal_skipped)
        reason, offset = "", None
        if tail is not None:
            after = f"after id {tail.after}" if tail.after is not None else "at all"
            reason = f"no message {after} can be read ({tail.error})"
            size, expected = self.db.stat().st_size, _header_size(self.db)
            if expected is not None and size < expected:
                reason = f"the file is cut short (its header says {expected} bytes); " + reason
                offset = size
        return Stop(str(self.db), reason, offset, self.end_ns - 1 if self.end_ns else None, self._total - lost,
                    skipped="; ".join(notes))

    # ------------------------------------------------------------------ messages

    def messages(self, connections: Sequence[Connection], start: int | None = None,
                 stop: int | None = None) -> Generator[tuple[Connection, int, bytes], None, None]:
        wanted = {c.id: c for c in (connections or self.connections)}
        # every row is read (so that damage is found and reported as in the first pass), the data only where wanted
        cond = f"topic_id IN ({','.join('?' * len(wanted))})"
        args: list[Any] = list(wanted)
        if start is not None:
            cond += " AND timestamp >= ?"
            args.append(start)
        if stop is not None:
            cond += " AND timestamp < ?"
            args.append(stop)
        held: list[tuple[int, int, int, bytes]] = []  # (timestamp, id, topic id, data)
        latest: int | None = None
        damage: list[Damage] = []
        tail = self._cut_page()
        for row_id, topic_id, stamp, data in self._rows(f", CASE WHEN {cond} THEN data ELSE 0 END", damage, args):
            if not isinstance(data, bytes):
                continue
            if tail is not None and _runs_into_cut(data, *tail):
                self.lost.append((wanted[topic_id].topic, stamp, 1, f"{self.db}: message id {row_id}: its data runs "
                                  "into the part of the last page that the end of the file cut off"))
                continue
            if not self._lateness:
                yield wanted[topic_id], stamp, data
                continue
            heapq.heappush(held, (stamp, row_id, topic_id, data))
            latest = stamp if latest is None else max(latest, stamp)
            while held and held[0][0] <= latest - self._lateness:
                stamp_, _, tid, raw = heapq.heappop(held)
                yield wanted[tid], stamp_, raw
        while held:
            stamp_, _, tid, raw = heapq.heappop(held)
            yield wanted[tid], stamp_, raw
        if len(damage) > len(self._damage):  # damage only the payloads show (overflow pages)
            self.stopped = self._stop(damage, lost=sum(_lost(d) for d in damage if d not in self._damage))

    def close(self) -> None:
        self._con.close()


def _runs_into_cut(data: bytes, page: bytes, held: int) -> bool:
    """``data`` (a row's payload as SQLite returned it) lies in the cut last page ``page`` across the
    end of the file (its tail the zeros SQLite reads for the missing bytes): its cell was cut in two.

    Located by its bytes: at least ``ANCHOR`` of them, not all zero, before the cut (an all-zero
    payload elsewhere would match the zeros)."""
    at = page.find(data)
    if at < 0 or at + len(data) <= held:
        return False
    before = data[:held - at]
    return len(before) >= ANCHOR and any(before)


def _lost(d: Damage) -> int:
    """Rows lost between the good ids around a damaged stretch (rosbag2's ids have no holes of their own)."""
    return 0 if d.after is None or d.resume is None else d.resume - d.after - 1


def _span(d: Damage) -> str:
    first = "the first" if d.after is None else str(d.after + 1)
    last = "the last" if d.resume is None else str(d.resume - 1)
    return first if first == last else f"{first}-{last}"


def _header(db: Path) -> bytes:
    with open(db, "rb") as handle:
        head = handle.read(100)
    return head if len(head) == 100 and head.startswith(SQLITE_MAGIC) else b""


def _page_size(db: Path) -> int | None:
    head = _header(db)
    if not head:
        return None
    page = int.from_bytes(head[16:18], "big")
    return 65536 if page == 1 else page


def _header_size(db: Path) -> int | None:
    """The database size in bytes its header states (page size x page count), None when unknown."""
    page, head = _page_size(db), _header(db)
    count = int.from_bytes(head[28:32], "big") if head else 0
    return page * count if page and count else None



def read_on(db: Path, name: Path, connections: Sequence[Connection], exc: Exception, count: int, last: int | None,
            same: int, start: int | None, stop: int | None) -> Generator[tuple[Connection, int, Raw], None, Stop | None]:
    """Go on where rosbags failed on a damaged page, after ``count`` messages, ``same`` of them at ``last``.

    Yields the caller's connections; returns the scan's Stop (None: nothing was lost after all).
    """
    LOG.warning("%s: %s after %d messages; reading on with the recovery scan", name, exc, count)
    with Sqlite3Scan(db, name) as scan:
        theirs = {(c.topic, c.msgtype): c for c in connections}
        mine = [c for c in scan.connections if (c.topic, c.msgtype) in theirs]
        begin = last if start is None or (last is not None and last > start) else start
        for conn, stamp, raw in scan.messages(mine, begin, stop):
            if stamp == last and same:
                same -= 1
                continue
            yield theirs[(conn.topic, conn.msgtype)], stamp, raw
        if scan.stopped is None:
            LOG.warning("%s: the recovery scan read every message, nothing lost", name)
        return scan.stopped
