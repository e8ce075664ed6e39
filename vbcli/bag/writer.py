"""Write ROS 1 and ROS 2 (sqlite3, mcap) bags with rosbags, atomically."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from vbcli.bag.formats import BAG_FORMATS
from vbcli.bag.types import Messages, ros_of, typestore_for
from vbcli.errors import UsageError
from vbcli.fsio import check_writable


class BagWriter:
    """``with BagWriter(path, "ros2-mcap") as bag: bag.write(topic, msgtype, stamp_ns, msg)``.

    The bag is written under a temporary name beside ``path`` and renamed
    into place only when the ``with`` block ends without an error, so a
    failed run never leaves a bag that looks complete.
    """

    def __init__(self, path: str | os.PathLike[str], fmt: str = "ros1", overwrite: bool = False) -> None:
        if fmt not in BAG_FORMATS:
            raise UsageError(f"unknown bag format {fmt!r}", hint=f"use one of {', '.join(BAG_FORMATS)}")
        self.path = Path(path)
        self.fmt = fmt
        self.overwrite = overwrite
        self.ros = ros_of(fmt)
        self.store = typestore_for(self.ros)
        self.msgs = Messages(self.store, self.ros)
        self._conns: dict[str, Any] = {}
        self._tmpdir: Path | None = None
        self._writer: Any = None

    def __enter__(self) -> BagWriter:
        check_writable(self.path, self.overwrite)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=self.path.parent))
        inner = self._tmpdir / self.path.name
        if self.fmt == "ros1":
            self._writer = Writer1(inner)
        else:
            plugin = StoragePlugin.MCAP if self.fmt == "ros2-mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(inner, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def write(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        self.write_raw(topic, msgtype, stamp_ns, self.serialize(msg, msgtype))

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        """``msg`` as this bag stores it (ROS 1 serialisation or CDR)."""
        if self.ros == "ros1":
            return bytes(self.store.serialize_ros1(msg, msgtype))
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def write_raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """A message already serialised (``serialize``), written as it is."""
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.store)
            self._conns[topic] = conn
        self._writer.write(conn, int(stamp_ns), data)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        assert self._tmpdir is not None
        try:
            self._writer.close()
            if exc_type is None:
                check_writable(self.path, self.overwrite)
                if self.path.is_dir():
                    shutil.rmtree(self.path)
                os.replace(self._tmpdir / self.path.name, self.path)
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
