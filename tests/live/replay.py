"""Bag messages as a subscriber receives them: (topic, ROS 1 type, receive time ns, serialised bytes)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from rosbags.rosbag1 import Reader


def ros1_type(store_type: str) -> str:
    return store_type.replace("/msg/", "/")


def messages(bag: Path) -> Iterator[tuple[str, str, int, bytes]]:
    with Reader(bag) as reader:
        for conn, t, raw in reader.messages():
            yield conn.topic, ros1_type(conn.msgtype), int(t), bytes(raw)
