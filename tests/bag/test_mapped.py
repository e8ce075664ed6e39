"""The memory-mapped readers (ROS 1 indexed, MCAP) yield what rosbags' own readers yield, in the same order."""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer

from tests.bag.bagmaker import T0, Spec, jpeg, write_bag
from vbcli.bag import types as T
from vbcli.bag.mapped import McapMessages, Ros1Messages, _ros1
from vbcli.bag.raw import decoder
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
        assert _ros1(conns)
        return [(c.topic, t, bytes(raw)) for c, t, raw in Ros1Messages(conns, start, stop)]


def mixed_bag(path: Path, compression: str | None = None, chunk_threshold: int | None = None) -> None:
    """Audio, frames and joints, some sharing a receive time (ties), in several chunks."""
    rng = np.random.default_rng(3)
    writer = Writer(path)
    if compression:
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    if chunk_threshold:
        writer.chunk_threshold = chunk_threshold  # rosbags has no setter; several chunks per bag
    with writer:
        write_mixed(writer, "ros1", rng, joint_lag=5)


def write_mixed(writer: Any, ros: str, rng: np.random.Generator, joint_lag: int) -> None:
    """60 audio chunks, a frame every 3rd at the same receive time (a tie), joints ``joint_lag`` ns off."""
    store = T.typestore_for(ros)
    m = T.Messages(store, ros)
    ser = store.serialize_ros1 if ros == "ros1" else store.serialize_cdr
    a = writer.add_connection("/audio", T.AUDIO_DATA_STAMPED, typestore=store)
    f = writer.add_connection("/image/compressed", T.COMPRESSED_IMAGE, typestore=store)
    j = writer.add_connection("/joint_states", T.JOINT_STATE, typestore=store)
    for i in range(60):
        t = T0 + i * 10_000_000
        writer.write(a, t, ser(m.audio_data_stamped(t, rng.bytes(512)), T.AUDIO_DATA_STAMPED))
        if i % 3 == 0:
            writer.write(f, t, ser(m.compressed_image(t, "cam", jpeg(i)), T.COMPRESSED_IMAGE))
        writer.write(j, t + joint_lag, ser(m.joint_state(t, ["a", "b"], [0.1 * i, -0.1]), T.JOINT_STATE))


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


def test_a_damaged_record_ends_its_chunk_only(tmp_path: Path) -> None:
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
        assert src.stopped is None  # the next chunks are read
        assert src.lost and all("expected message data" in why and "chunk at byte" in why
                                for _t, _s, _n, why in src.lost)
        assert 19 <= len(got) < total and len(got) + sum(n for _t, _s, n, _w in src.lost) == total
        assert ("/kinect/audio", got[-1][1]) not in {(t, s) for t, s, _n, _w in src.lost}


def mcap_bag(path: Path, zstd: bool = False) -> None:
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    rng = np.random.default_rng(4)
    writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if zstd:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        writer.storage.chunk_threshold = 4096  # type: ignore[union-attr]  # several chunks
        write_mixed(writer, "ros2", rng, joint_lag=-5)


def mapped_vs_rosbags(bag: Path, start: int | None = None, stop: int | None = None,
                      topics: set[str] | None = None) -> tuple[list, list]:
    with open_bag([bag]) as src:
        conns = [c for c in src.connections if topics is None or c.topic in topics]
        got = [(c.topic, t, bytes(raw)) for c, t, raw in src.messages(conns, start, stop)]
        assert isinstance(src.indexed, McapMessages) and src.stopped is None
        want = [(c.topic, t, bytes(raw)) for c, t, raw in src.reader.messages(conns, start, stop)]
    return got, want


@pytest.mark.parametrize("zstd", [False, True])
def test_mcap_same_messages_and_order_as_rosbags(tmp_path: Path, zstd: bool) -> None:
    bag = tmp_path / "rec"
    mcap_bag(bag, zstd)
    got, want = mapped_vs_rosbags(bag)
    assert len(want) == 140 and got == want
    lo, hi = T0 + 95_000_000, T0 + 305_000_000
    got, want = mapped_vs_rosbags(bag, lo, hi, {"/image/compressed", "/joint_states"})
    assert got == want and 0 < len(got) < 140


def test_mcap_frames_are_located_and_crc_checked(tmp_path: Path) -> None:
    bag = tmp_path / "rec"
    mcap_bag(bag)
    (mcap,) = bag.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    with open_bag([bag]) as src:
        conns = [c for c in src.connections if c.msgtype == T.COMPRESSED_IMAGE]
        decode = decoder(src.typestore, "ros2-mcap", T.COMPRESSED_IMAGE, src.deserialize, lambda m: (0, "", m.data))
        for n, (_c, _t, raw) in enumerate(src.messages(conns)):
            payload = decode(raw)[2]
            where = src.locate(payload)
            assert where is not None and where[0] == str(mcap)
            assert data[where[1]:where[1] + payload.size] == jpeg(3 * n)
        chunks = list(conns[0].owner.storages[0].chunks)  # close() empties the list
    # write the right CRC into every chunk: still read; then break one byte of a chunk's data
    for chunk in chunks:
        begin = chunk.chunk_start_offset + 9 + 40 + len(chunk.compression)
        crc = zlib.crc32(data[begin:begin + chunk.compressed_size])
        data[chunk.chunk_start_offset + 9 + 24:chunk.chunk_start_offset + 9 + 28] = crc.to_bytes(4, "little")
    mcap.write_bytes(bytes(data))
    with open_bag([bag]) as src:
        assert len(list(src.messages(src.connections))) == 140 and src.stopped is None
    last = chunks[-1]
    data[last.chunk_start_offset + 9 + 40 + len(last.compression) + 30] ^= 0xFF
    mcap.write_bytes(bytes(data))
    with open_bag([bag]) as src:
        got = list(src.messages(src.connections))
        assert src.stopped is None and len(got) < 140  # the damaged chunk is left out, the others read
        assert src.lost and all("CRC mismatch" in why for _t, _s, _n, why in src.lost)
        assert len(got) + sum(n for _t, _s, n, _w in src.lost) == 140


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_damaged_bytes_give_a_take_or_a_clear_error(tmp_path: Path, fmt: str) -> None:
    """Random bytes overwritten inside a bag: extract either reads it or raises a VbeamError, nothing else."""
    from vbcli.bag.extract import ExtractOptions, extract_bag
    from vbcli.errors import VbeamError

    bag = tmp_path / ("rec.bag" if fmt == "ros1" else "rec")
    write_bag(bag, Spec(fmt=fmt, frames=12, chunks=40, joints=30))
    target = bag if fmt == "ros1" else next(bag.glob("*.mcap"))
    clean = target.read_bytes()
    rng = np.random.default_rng(11)
    outcomes = {"ok": 0, "error": 0}
    for trial in range(12):
        data = bytearray(clean)
        for at in rng.integers(len(data) // 10, len(data) * 9 // 10, 8):
            data[at] = int(rng.integers(0, 256))
        target.write_bytes(bytes(data))
        try:
            extract_bag([bag], tmp_path / f"t{trial}", ExtractOptions(allow_truncated=True), jobs=1)
            outcomes["ok"] += 1
        except VbeamError as exc:
            assert str(exc)
            outcomes["error"] += 1
    assert outcomes["ok"] >= 1  # most flipped bytes land in frame or audio data, which stays readable


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_a_bag_cut_short_while_it_is_read_stops_cleanly(tmp_path: Path, fmt: str) -> None:
    """Touching a memory map past the end of its file would kill the process (SIGBUS): each chunk's
    end is checked against the file's size before the chunk is read."""
    bag = tmp_path / ("rec.bag" if fmt == "ros1" else "rec")
    write_bag(bag, Spec(fmt=fmt, chunks=400, frames=40))
    target = bag if fmt == "ros1" else next(bag.glob("*.mcap"))
    with open_bag([bag]) as src:
        owner = src.connections[0].owner
        if fmt == "ros1":
            ends = sorted(c.datapos + c.datasize for c in owner.chunks.values())
        else:
            ends = sorted(c.chunk_start_offset + c.chunk_length for c in owner.storages[0].chunks)
        assert len(ends) >= 3
        gen = src.messages(src.connections)
        next(gen)  # inside the first chunk: cut the file in the second
        os.truncate(target, (ends[0] + ends[1]) // 2)
        rest = list(gen)
        assert len(rest) > 0
        assert src.stopped is not None and "cut short while it was read" in src.stopped.reason
