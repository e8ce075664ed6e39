"""Reading ROS bags (ROS 1 ``.bag``, ROS 2 sqlite3 and mcap) with rosbags, no ROS install.

``open_bag`` returns a ``BagSource`` (``vbcli.bag.base``): the connections, a typestore built
from the definitions stored in the bag (``vbcli.bag.types`` fills in for ROS 2 bags without
definitions), and ``messages()`` yielding ``(connection, receive time ns, raw bytes)`` in time order.

Each format has an opener in ``OPENERS``: rosbags' reader (``vbcli.bag.anysource.AnySource``)
first, and when rosbags cannot open the bag the format's recovery scan: a ROS 1 bag whose index is
missing or damaged (``vbcli.bag.ros1scan.Ros1Scan``), an MCAP without its summary
(``vbcli.bag.mcapscan.McapScan``), a ROS 2 sqlite3 bag without metadata.yaml, with a left-over
``-wal``, or damaged (``vbcli.bag.sqlite3scan.Sqlite3Scan``).  A scan yields every complete
message and records where the file stopped (``BagSource.stopped``); errors while iterating any
bag are caught the same way: the messages read so far stand and ``stopped`` says where reading
ended.  A damaged chunk loses its own messages (``BagSource.lost``) and reading goes on.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

from vbcli.bag.anysource import AnySource
from vbcli.bag.base import (
    LOG,
    MCAP_MAGIC,
    ROS1_MAGIC,
    SQLITE_MAGIC,
    BagSource,
    Stop,
    TopicSummary,
    conn_key,
)
from vbcli.bag.mcapscan import McapScan
from vbcli.bag.ros1scan import Ros1Scan
from vbcli.bag.sqlite3scan import Sqlite3Scan, sqlite_file
from vbcli.errors import BagError

__all__ = ["OPENERS", "BagSource", "Stop", "TopicSummary", "bag_format", "conn_key", "open_bag"]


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


def open_bag(paths: Sequence[str | os.PathLike[str]]) -> BagSource:
    """Open one ROS 2 bag or one or more ROS 1 bags with their format's opener (``OPENERS``)."""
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
    return OPENERS[fmt](items)


def _open_ros1(items: list[Path]) -> BagSource:
    """rosbags' reader; one bag it cannot open (no index, a damaged one): the chunk scan."""
    for f in items:
        _check_magic(f, ROS1_MAGIC, "a ROS 1 bag")
    try:
        return AnySource(items, "ros1")
    except BagError as exc:
        if len(items) > 1:
            raise
        LOG.warning("%s; scanning the file sequentially", exc.message)
        scan = Ros1Scan(items[0])
        return _scanned(scan, exc.message)


def _open_mcap(items: list[Path]) -> BagSource:
    """rosbags' reader; an MCAP it cannot open (no summary, a cut footer): the record scan."""
    files = sorted(items[0].glob("*.mcap")) if items[0].is_dir() else items
    for f in files:
        _check_magic(f, MCAP_MAGIC, "an MCAP file")
    try:
        return AnySource([_ros2_target(items[0])], "ros2-mcap")
    except BagError as exc:
        if len(files) != 1:
            raise
        LOG.warning("%s; scanning the file sequentially", exc.message)
        return _scanned(McapScan(files[0], items[0]), exc.message)


def _open_sqlite3(items: list[Path]) -> BagSource:
    """rosbags' reader; a bag without metadata.yaml, with a left-over -wal or that rosbags cannot
    open: the row scan (which names a database it cannot read at all better than a magic check)."""
    db = sqlite_file(items[0])
    if db is not None and (not (db.parent / "metadata.yaml").is_file() or db.with_name(db.name + "-wal").exists()):
        return _sqlite_scan(db, items[0], "no metadata.yaml (the recorder did not close the bag)"
                            if not (db.parent / "metadata.yaml").is_file() else "a write-ahead log is left over")
    try:
        return AnySource([_ros2_target(items[0])], "ros2-sqlite3")
    except BagError as exc:
        if db is not None and _has_magic(db, SQLITE_MAGIC):
            return _sqlite_scan(db, items[0], f"rosbags cannot open it ({exc.__cause__ or exc.message})")
        raise


# format (vbcli.bag.formats.BAG_FORMATS) -> how its bags are opened
OPENERS: dict[str, Callable[[list[Path]], BagSource]] = {
    "ros1": _open_ros1,
    "ros2-mcap": _open_mcap,
    "ros2-sqlite3": _open_sqlite3,
}


def _check_magic(path: Path, magic: bytes, what: str) -> None:
    """Refuse a file that does not start as its format's files do (random bytes, another format)."""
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


def _scanned(scan: BagSource, why: str) -> BagSource:
    """A bag read by a recovery scan (``why``: what rosbags could not do), with a warning when the scan
    found every message (only the index, summary or metadata was lost)."""
    scan.recovered_why = why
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


def _sqlite_scan(db: Path, name: Path, why: str) -> BagSource:
    """A sqlite3 bag read by the recovery scan, with a warning saying why and what was lost."""
    wal = db.with_name(db.name + "-wal")
    LOG.warning("%s: %s; reading %s%s directly", name, why, db.name,
                f" and its write-ahead log {wal.name}" if wal.exists() else "")
    return _scanned(Sqlite3Scan(db, name), why)


def _has_magic(path: Path, magic: bytes) -> bool:
    with open(path, "rb") as handle:
        return handle.read(len(magic)) == magic
