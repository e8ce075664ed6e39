"""The indexed ROS 1 reader yields what rosbags' own reader yields, in the same order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer

from tests.bag.bagmaker import T0, Spec, jpeg, write_bag
from vbcli.bag import types as T
from vbcli.bag.raw import decoder
from vbcli.bag.ros1index import IndexedMessages, supports
from vbcli.bag.source import open_bag
from vbcli.bag.writer import BagWriter

STORE = T.typestore_for("ros1")


def rosbags_messages(paths: list[Path], start: int | None = None, stop: int | None = None,
                     topics: set[str] | None = None) -> list[tuple[str, int, bytes]]:
    with AnyReader(paths, default_typestore=STORE) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages(connections=conns, start=start, stop=stop)]


def indexed(paths: list[Path], start: int | None = None, stop: int | None = None,
            topics: set[str] | None = None) -> list[tuple[str, int, bytes]]:
    with AnyReader(paths, default_typestore=STORE) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        assert supports(conns)
        return [(c.topic, t, bytes(raw)) for c, t, raw in IndexedMessages(conns, start, stop)]


def mixed_bag(path: Path, compression: str | None = None, chunk_threshold: int | None = None) -> None:
    """Audio, frames and joints, some sharing a receive time (ties), in several chunks."""
    rng = np.random.default_rng(3)
    writer = Writer(path)
    if compression:
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    if chunk_threshold:
        writer.chunk_threshold = chunk_threshold  # rosbags has no setter; several chunks per bag
    m = T.Messages(STORE, "ros1")
    with writer:
        a = writer.add_connection("/audio", T.AUDIO_DATA_STAMPED, typestore=STORE)
        f = writer.add_connection("/image/compressed", T.COMPRESSED_IMAGE, typestore=STORE)
        j = writer.add_connection("/joint_states", T.JOINT_STATE, typestore=STORE)
        for i in range(60):
            t = T0 + i * 10_000_000
            writer.write(a, t, STORE.serialize_ros1(m.audio_data_stamped(t, rng.bytes(512)), T.AUDIO_DATA_STAMPED))
            if i % 3 == 0:  # same receive time as the audio chunk: a tie
                writer.write(f, t, STORE.serialize_ros1(m.compressed_image(t, "cam", jpeg(i)), T.COMPRESSED_IMAGE))
            writer.write(j, t + 5, STORE.serialize_ros1(m.joint_state(t, ["a", "b"], [0.1 * i, -0.1]), T.JOINT_STATE))


@pytest.mark.parametrize(("compression", "threshold"), [(None, None), (None, 4096), ("bz2", 4096), ("lz4", 8192)])
def test_same_messages_and_order_as_rosbags(tmp_path: Path, compression: str | None, threshold: int | None) -> None:
    bag = tmp_path / "mixed.bag"
    mixed_bag(bag, compression, threshold)
    want = rosbags_messages([bag])
    assert len(want) == 60 + 20 + 60
    assert indexed([bag]) == want
    # a window and a subset of topics (the stop is exclusive, as in rosbags)
    lo, hi = T0 + 100_000_000, T0 + 300_000_000
    assert indexed([bag], lo, hi, {"/audio", "/joint_states"}) == rosbags_messages([bag], lo, hi,
                                                                                    {"/audio", "/joint_states"})
    assert indexed([bag], hi, hi) == []


def test_split_bags_merge_by_time(tmp_path: Path) -> None:
    paths = []
    for part in range(2):
        path = tmp_path / f"part{part}.bag"
        with BagWriter(path) as bag:
            # the second file adds its connections in the other order: the ids mean other topics
            order = ["/audio", "/joint_states"] if part == 0 else ["/joint_states", "/audio"]
            for k in range(20):
                t = T0 + (2 * k + part) * 1_000_000
                for topic in order:
                    if topic == "/audio":
                        bag.write(topic, T.AUDIO_DATA_STAMPED, t, bag.msgs.audio_data_stamped(t, bytes([k, part]) * 8))
                    else:
                        bag.write(topic, T.JOINT_STATE, t, bag.msgs.joint_state(t, ["a"], [float(k)]))
        paths.append(path)
    got = indexed(paths)
    assert got == rosbags_messages(paths)
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    assert len(got) == 80


def test_locate_points_at_the_frame_bytes_in_the_file(tmp_path: Path) -> None:
    bag = tmp_path / "rec.bag"
    write_bag(bag, Spec(frames=5, chunks=8))
    data = bag.read_bytes()
    with open_bag([bag]) as src:
        conns = [c for c in src.connections if c.msgtype == T.COMPRESSED_IMAGE]
        decode = decoder(src.typestore, "ros1", T.COMPRESSED_IMAGE, src.deserialize, lambda m: (0, "", m.data))
        n = 0
        for _c, _t, raw in src.messages(conns):
            _stamp, _fmt, payload = decode(raw)
            where = src.locate(payload)
            assert where is not None and where[0] == str(bag)
            assert data[where[1]:where[1] + payload.size] == jpeg(n)
            assert src.locate(np.array(payload)) is None  # a copy is not in the file
            n += 1
        assert n == 5


def test_compressed_chunks_are_not_located(tmp_path: Path) -> None:
    bag = tmp_path / "bz2.bag"
    mixed_bag(bag, "bz2", 4096)
    with open_bag([bag]) as src:
        conns = [c for c in src.connections if c.msgtype == T.COMPRESSED_IMAGE]
        decode = decoder(src.typestore, "ros1", T.COMPRESSED_IMAGE, src.deserialize, lambda m: (0, "", m.data))
        seen = [src.locate(decode(raw)[2]) for _c, _t, raw in src.messages(conns)]
    assert len(seen) == 20 and all(w is None for w in seen)


def test_a_damaged_record_stops_reading_with_a_message(tmp_path: Path) -> None:
    bag = tmp_path / "rec.bag"
    write_bag(bag, Spec(chunks=30))
    with open_bag([bag]) as src:
        total = len(list(src.messages(src.connections)))
        assert src.stopped is None
        conns = [c for c in src.connections if c.topic == "/kinect/audio"]
        raw = list(src.messages(conns))[19][2]
        assert src.indexed is not None
        where = src.indexed.locate(np.frombuffer(raw, np.uint8))
    assert where is not None
    data = bytearray(bag.read_bytes())
    op_at = data.rfind(b"op=\x02", 0, where[1])  # the op field of the 20th audio record's header
    data[op_at + 3] = 9  # an op no record has
    bag.write_bytes(bytes(data))
    with open_bag([bag]) as src:
        got = list(src.messages(src.connections))
        assert src.stopped is not None and "expected message data" in src.stopped.reason
        assert 19 <= len(got) < total
