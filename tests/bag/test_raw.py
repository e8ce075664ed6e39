"""The fast raw decoders (vbcli.bag.raw) against rosbags' deserialize, and extract with and without them."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tests.bag.bagmaker import Spec, write_bag
from vbcli.bag import raw as R
from vbcli.bag import types as T
from vbcli.bag.extract import extract_bag
from vbcli.bag.source import open_bag
from vbcli.bag.writer import BagWriter

FORMATS = ["ros1", "ros2-sqlite3", "ros2-mcap"]


def slow_tuple(msgtype: str, msg: Any) -> tuple[Any, ...]:
    """What the decoders must give, read off the fully deserialised message."""
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec if hasattr(msg, "header") else 0
    if msgtype == T.COMPRESSED_IMAGE:
        return stamp, msg.format, msg.data
    if msgtype == T.AUDIO_DATA_STAMPED:
        return stamp, msg.audio.data
    if msgtype == T.AUDIO_DATA:
        return stamp, msg.data
    return stamp, list(msg.name), msg.position


def same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) and np.asarray(x).dtype == np.asarray(y).dtype
        if isinstance(x, np.ndarray) else x == y for x, y in zip(a, b, strict=True))


def write_mixed(path: Path, fmt: str) -> int:
    """Messages of every fast type, with odd lengths (CDR alignment) and empty fields; returns the count."""
    rng = np.random.default_rng(3)
    n = 0
    with BagWriter(path, fmt, overwrite=True) as bag:
        m = bag.msgs
        for i in range(7):
            t = 1_700_000_000_000_000_000 + i * 123_456_789
            frame = "f" * i  # frame_id lengths 0..6 move everything after it off alignment
            data = rng.integers(0, 256, 5 + 3 * i, dtype=np.uint8).tobytes()
            bag.write("/img", T.COMPRESSED_IMAGE, t, m.compressed_image(t, frame, b"\xff\xd8" + data,
                                                                        "jpeg" if i % 2 else "png"))
            bag.write("/a", T.AUDIO_DATA_STAMPED, t, m.audio_data_stamped(t + 7, data[: i], frame))
            bag.write("/a2", T.AUDIO_DATA, t, m.audio_data(data))
            names = [f"j{k}" * (k + 1) for k in range(i)]
            bag.write("/j", T.JOINT_STATE, t, m.joint_state(t, names, list(rng.normal(size=i)),
                                                            list(rng.normal(size=i))))
            n += 4
    return n


@pytest.mark.parametrize("fmt", FORMATS)
def test_fast_decoders_equal_deserialize(tmp_path: Path, fmt: str) -> None:
    bag = tmp_path / ("b.bag" if fmt == "ros1" else "b")
    total = write_mixed(bag, fmt)
    seen = 0
    slow_calls: list[str] = []
    with open_bag([bag]) as src:

        def deserialize(raw: bytes, msgtype: str) -> Any:
            slow_calls.append(msgtype)
            return src.deserialize(raw, msgtype)

        for conn in src.connections:
            assert R.is_standard(src.typestore, conn.msgtype, src.fmt)
            dec = R.decoder(src.typestore, src.fmt, conn.msgtype, deserialize,
                            lambda msg, mt=conn.msgtype: slow_tuple(mt, msg))
            for _c, _t, raw in src.messages([conn]):
                got = dec(raw)
                assert not slow_calls, "the fast path fell back on a well-formed message"
                assert same(got, slow_tuple(conn.msgtype, src.deserialize(raw, conn.msgtype)))
                seen += 1
    assert seen == total


def test_nonstandard_definition_takes_the_slow_path() -> None:
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg("std_msgs/Header header\nstring[] name\nint32[] position\n", T.JOINT_STATE)
                   | get_types_from_msg("uint32 seq\ntime stamp\nstring frame_id\n", "std_msgs/msg/Header"))
    assert not R.is_standard(store, T.JOINT_STATE, "ros1")
    assert R.is_standard(T.typestore_for("ros1"), T.JOINT_STATE, "ros1")
    assert not R.is_standard(T.typestore_for("ros1"), "my_msgs/msg/Unknown", "ros1")
    dec = R.decoder(store, "ros1", T.JOINT_STATE, lambda raw, mt: ("slow", raw), lambda msg: msg)
    assert dec(b"abc") == ("slow", b"abc")


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_unreadable_messages_fall_back_to_deserialize(fmt: str) -> None:
    store = T.typestore_for(fmt)  # type: ignore[arg-type]
    m = T.Messages(store, fmt)  # type: ignore[arg-type]
    msg = m.compressed_image(1_700_000_000_000_000_001, "cam", b"\xff\xd8" + bytes(100))
    raw = bytes(store.serialize_ros1(msg, T.COMPRESSED_IMAGE) if fmt == "ros1"
                else store.serialize_cdr(msg, T.COMPRESSED_IMAGE))
    calls: list[bytes] = []
    dec = R.decoder(store, "ros1" if fmt == "ros1" else "ros2-mcap", T.COMPRESSED_IMAGE,
                    lambda r, mt: calls.append(r) or "slow", lambda x: x)
    assert dec(raw)[0] == 1_700_000_000_000_000_001 and not calls
    truncated = raw[:-10]
    assert dec(truncated) == "slow" and calls == [truncated]
    if fmt == "ros2":  # big-endian, parameter-list and XCDR2 encapsulations: left to rosbags
        for kind in (b"\x00\x00", b"\x00\x03", b"\x00\x07"):
            other = kind + raw[2:]
            assert dec(other) == "slow" and calls[-1] == other


def take_digest(take: Path) -> dict[str, str]:
    return {str(p.relative_to(take)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(take.rglob("*")) if p.is_file() and p.name != "take.json"}  # its times differ


@pytest.mark.parametrize("fmt", FORMATS)
def test_extract_fast_path_equals_slow_path(tmp_path: Path, fmt: str, monkeypatch: pytest.MonkeyPatch) -> None:
    bag = tmp_path / ("rec.bag" if fmt == "ros1" else "rec")
    write_bag(bag, Spec(fmt=fmt, drop=(5,), frames=5, joints=9, chunks=20))
    fast = extract_bag([bag], tmp_path / "fast").manifest
    monkeypatch.setattr(R, "FAST", {})
    slow = extract_bag([bag], tmp_path / "slow").manifest
    assert fast.streams == slow.streams and fast.source == slow.source
    digests = take_digest(tmp_path / "fast")
    assert {"audio.wav", "frames.csv", "joints.csv", "frames/000004.jpg"} <= set(digests)
    assert digests == take_digest(tmp_path / "slow")


@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_joint_names_memo_tracks_changes(fmt: str) -> None:
    store = T.typestore_for(fmt)  # type: ignore[arg-type]
    m = T.Messages(store, fmt)  # type: ignore[arg-type]
    ser = store.serialize_ros1 if fmt == "ros1" else store.serialize_cdr
    dec = R.decoder(store, "ros1" if fmt == "ros1" else "ros2-sqlite3", T.JOINT_STATE,
                    lambda r, mt: pytest.fail("slow path taken"), lambda x: x)
    names = [["ab", "c"], ["ab", "c"], ["cd", "c"], ["ab", "cde"], ["ab", "c"], [], ["ab", "c"]]
    for i, ns in enumerate(names):
        msg = m.joint_state(1_700_000_000_000_000_000 + i, ns, [0.5 * i] * len(ns))
        got = dec(bytes(ser(msg, T.JOINT_STATE)))
        assert got[1] == ns and list(got[2]) == [0.5 * i] * len(ns)
        got[1].append("x")  # the caller's list is its own: the memo is not changed by it
