"""Damaged bags: an undecodable message or chunk is left out and listed (source.skipped), the rest
of the bag is extracted; bags that cannot be read at all fail with a message naming the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import soundfile as sf

from tests.bag.bagmaker import Spec, chunk_ns, write_bag
from vbcli.bag.extract import ExtractOptions, extract_bag
from vbcli.bag.source import open_bag
from vbcli.errors import BagError
from vbcli.take import TABLES, Skipped, Take, read_table

FORMATS = ["ros1", "ros2-sqlite3", "ros2-mcap"]


def bag_path(tmp: Path, fmt: str) -> Path:
    return tmp / ("b.bag" if fmt == "ros1" else "b")


@pytest.mark.parametrize("fmt", FORMATS)
def test_corrupt_messages_are_left_out_and_listed(tmp_path: Path, fmt: str) -> None:
    spec = Spec(fmt=fmt, chunks=20, chunk=800, frames=5, camera_infos=2, joints=10, tf=6,
                corrupt=(("joint", 3), ("tf", 2), ("caminfo", 0), ("frame", 1), ("audio", 7)))
    sig = write_bag(bag_path(tmp_path, fmt), spec)
    with pytest.raises(BagError, match="5 unreadable messages left out") as err:
        extract_bag([bag_path(tmp_path, fmt)], tmp_path / "t")
    assert "/joint_states message 3" in str(err.value) and "--allow-truncated" in str(err.value)
    m = Take.open(tmp_path / "t").manifest
    got = {(s.topic, s.index, s.count) for s in m.source.skipped}
    assert got == {("/joint_states", 3, 1), ("/tf", 2, 1), ("/camera/rgb/camera_info", 0, 1),
                   ("/camera/rgb/image_raw/compressed", 1, 1), ("/kinect/audio", 7, 1)}
    stamps = {s.topic: s.stamp_ns for s in m.source.skipped}
    assert stamps["/kinect/audio"] == chunk_ns(spec, 7) + 2_000_000  # its receive time
    assert all(s.reason for s in m.source.skipped)
    # everything else is there: the lost audio chunk is a gap of zeros, one frame and row fewer
    audio, _ = sf.read(tmp_path / "t" / "audio.wav", dtype="int16", always_2d=True)
    expected = sig.copy()
    expected[7 * 800:8 * 800] = 0
    np.testing.assert_array_equal(audio, expected)
    assert m.streams.frames is not None and m.streams.frames.count == 4
    assert m.streams.camera is not None
    assert m.streams.joints is not None and m.streams.joints.rows == 9
    assert m.streams.base_pose is not None and m.streams.base_pose.rows == 5
    joints = read_table(tmp_path / "t" / "joints.csv", TABLES["joints"])
    assert 3 * 20_000_000 + 1_700_000_000_000_000_000 not in set(joints["stamp_ns"])
    # stored in take.json as 1.3 records
    data = json.loads((tmp_path / "t" / "take.json").read_text())
    assert data["version"] == "1.3"
    assert {k: v for k, v in next(s for s in data["source"]["skipped"]
                                                  if s["topic"] == "/tf").items() if k != "reason"} == {"topic": "/tf", "index": 2, "stamp_ns": 1_700_000_000_000_000_000 + 2 * 50_000_000 + 1_000_000,
            "count": 1}
    # --allow-truncated accepts it (exit status 0), the same take
    extract_bag([bag_path(tmp_path, fmt)], tmp_path / "t2", ExtractOptions(allow_truncated=True))
    assert Take.open(tmp_path / "t2").manifest.source.skipped == m.source.skipped


def test_a_topic_none_of_whose_messages_reads_is_refused(tmp_path: Path) -> None:
    """Every JointState undecodable: not damage but a misread, refused with its first error."""
    spec = Spec(chunks=4, joints=3, corrupt=(("joint", 0), ("joint", 1), ("joint", 2)))
    write_bag(tmp_path / "j.bag", spec)
    with pytest.raises(BagError, match="JointState message cannot be decoded"):
        extract_bag([tmp_path / "j.bag"], tmp_path / "t")
    assert not (tmp_path / "t").exists()


def test_skipped_round_trip() -> None:
    s = Skipped("/tf", None, 5, "chunk at byte 9 cannot be decompressed", None)
    assert "the messages of /tf (how many unknown) (5 ns)" in s.describe()


def _unindexed(bag: Path) -> None:
    """The bag header's index position set to 0, as a recorder that never closed the bag leaves it."""
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at:at + 8] = bytes(8)
    bag.write_bytes(bytes(data))


def _ros1_chunks(bag: Path) -> list[int]:
    with open_bag([bag]) as src:
        return sorted(src.connections[0].owner.chunks)


def _spoil_record_in_chunk(path: Path, after: int, field: bytes = b"conn=") -> None:
    """The first ``field`` header field after byte ``after`` gets a length that runs past its header."""
    data = bytearray(path.read_bytes())
    at = data.index(field, after) - 4
    data[at:at + 4] = (0x7FFF).to_bytes(4, "little")
    path.write_bytes(bytes(data))


def test_ros1_scan_a_damaged_chunk_ends_that_chunk_only(tmp_path: Path) -> None:
    bag = tmp_path / "s.bag"
    spec = Spec(chunks=400, chunk=1024)
    sig = write_bag(bag, spec)
    chunks = _ros1_chunks(bag)
    assert len(chunks) >= 3
    _unindexed(bag)
    _spoil_record_in_chunk(bag, chunks[1] + 5000)
    with pytest.raises(BagError, match="unreadable messages left out") as err:
        extract_bag([bag], tmp_path / "t")
    assert "cannot be read at" not in str(err.value) and "chunk at byte" in str(err.value)
    m = Take.open(tmp_path / "t").manifest
    (lost,) = m.source.skipped
    assert lost.topic == "/kinect/audio" and lost.count is not None and lost.index is not None
    assert m.source.notes.count("index missing") <= 1
    audio, _ = sf.read(tmp_path / "t" / "audio.wav", dtype="int16", always_2d=True)
    first = lost.index
    assert lost.stamp_ns == chunk_ns(spec, first) + 2_000_000  # the receive time of the first lost chunk
    expected = sig.copy()
    expected[first * 1024:(first + lost.count) * 1024] = 0
    np.testing.assert_array_equal(audio, expected)  # every other chunk, before and after, is there
    assert m.streams.audio is not None and m.streams.audio.samples == len(sig)


def _mcap_of(path: Path) -> Path:
    return next(path.glob("*.mcap"))


def test_mcap_scan_a_damaged_chunk_ends_that_chunk_only(tmp_path: Path) -> None:
    bag = tmp_path / "m"
    spec = Spec(fmt="ros2-mcap", chunks=400, chunk=1024)
    sig = write_bag(bag, spec)
    mcap = _mcap_of(bag)
    data = bytearray(mcap.read_bytes())
    with open_bag([bag]) as src:
        chunks = sorted(c.chunk_start_offset for c in src.connections[0].owner.storages[0].chunks)
    assert len(chunks) >= 3
    end = data.rindex(bytes([0x0F]) + (4).to_bytes(8, "little"))  # the data end record
    data = data[:end + 13]  # summary and footer cut off: read by the scan
    # the 3rd message record of the 2nd chunk gets a length running past the chunk
    inner = chunks[1] + 9 + 40  # op, length, times, size, crc, compression "" (u32), records length
    pos = inner
    for _ in range(2):
        pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
    assert data[pos] == 0x05
    data[pos + 1:pos + 9] = (1 << 40).to_bytes(8, "little")
    mcap.write_bytes(bytes(data))
    (tmp_path / "m" / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="unreadable messages left out"):
        extract_bag([bag], tmp_path / "t")
    m = Take.open(tmp_path / "t").manifest
    (lost,) = m.source.skipped
    assert lost.topic == "/kinect/audio" and lost.count and lost.index is not None
    audio, _ = sf.read(tmp_path / "t" / "audio.wav", dtype="int16", always_2d=True)
    expected = sig.copy()
    expected[lost.index * 1024:(lost.index + lost.count) * 1024] = 0
    np.testing.assert_array_equal(audio, expected)


def _run(*args: str) -> Any:
    from click.testing import CliRunner

    from vbcli.cli import cli

    return CliRunner().invoke(cli, list(args))


def test_random_bytes_named_bag_is_a_clear_error(tmp_path: Path) -> None:
    bag = tmp_path / "noise.bag"
    bag.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    res = _run("extract", str(bag), "-o", str(tmp_path / "t"))
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert f"{bag}: not a ROS 1 bag: its first bytes are" in res.output
    assert not (tmp_path / "t").exists()
    mcap = tmp_path / "noise.mcap"
    mcap.write_bytes(bag.read_bytes())
    res = _run("extract", str(mcap), "-o", str(tmp_path / "t"))
    assert res.exit_code == 1 and f"{mcap}: not an MCAP file" in res.output


def test_inflated_index_count_is_read_by_scanning(tmp_path: Path) -> None:
    """An index data record claiming 2^31 entries: rosbags cannot open the bag; the scan reads it all."""
    bag = tmp_path / "i.bag"
    sig = write_bag(bag, Spec(chunks=30, joints=10))
    data = bytearray(bag.read_bytes())
    at = data.index(b"count=") + len(b"count=")
    data[at:at + 4] = (0x7FFFFFFF).to_bytes(4, "little")
    bag.write_bytes(bytes(data))
    res = _run("extract", str(bag), "-o", str(tmp_path / "t"))
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output
    audio, _ = sf.read(tmp_path / "t" / "audio.wav", dtype="int16", always_2d=True)
    np.testing.assert_array_equal(audio, sig)


def test_corrupt_sqlite3_message_definitions_use_the_built_in_types(tmp_path: Path, caplog: Any) -> None:
    import sqlite3

    bag = tmp_path / "q"
    sig = write_bag(bag, Spec(fmt="ros2-sqlite3", chunks=10, joints=5))
    con = sqlite3.connect(bag / "q.db3")
    con.execute("UPDATE message_definitions SET encoded_message_definition = 'uint8[ garbage )))'")
    con.commit()
    con.close()
    res = _run("extract", str(bag), "-o", str(tmp_path / "t"))
    assert res.exit_code == 0, res.output
    assert "cannot be parsed" in caplog.text and "using vbeam's own definition" in caplog.text
    audio, _ = sf.read(tmp_path / "t" / "audio.wav", dtype="int16", always_2d=True)
    np.testing.assert_array_equal(audio, sig)


def test_a_damaged_record_header_in_a_scanned_bag_is_a_named_stop(tmp_path: Path) -> None:
    """A header field length running past its header (was struct.error from Ros1Scan._read_header)."""
    bag = tmp_path / "h.bag"
    write_bag(bag, Spec(chunks=400, chunk=1024))
    chunks = _ros1_chunks(bag)
    _unindexed(bag)
    data = bytearray(bag.read_bytes())
    at = chunks[2]  # the third chunk record's own header
    (hlen,) = np.frombuffer(bytes(data[at:at + 4]), "<u4")
    data[at + 4:at + 8] = (int(hlen) + 100).to_bytes(4, "little")  # its first field runs past the header
    bag.write_bytes(bytes(data))
    res = _run("extract", str(bag), "-o", str(tmp_path / "t"))
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert f"{bag}: reading stopped at byte {at}: a damaged record" in res.output
    m = Take.open(tmp_path / "t").manifest
    assert m.streams.audio is not None and 0 < m.streams.audio.samples < 400 * 1024


def test_mcap_with_its_footer_cut_is_noted(tmp_path: Path, caplog: Any) -> None:
    """The file ends inside the footer: every message is read by the scan, and the take says how."""
    bag = tmp_path / "f"
    sig = write_bag(bag, Spec(fmt="ros2-mcap", chunks=30))
    mcap = _mcap_of(bag)
    mcap.write_bytes(mcap.read_bytes()[:-12])
    res = _run("extract", str(bag), "-o", str(tmp_path / "t"))
    assert res.exit_code == 0, res.output
    assert "scanning the file sequentially" in caplog.text and "nothing lost" in caplog.text
    m = Take.open(tmp_path / "t").manifest
    assert "read by a recovery scan (summary missing: records read by scanning)" in m.source.notes
    audio, _ = sf.read(tmp_path / "t" / "audio.wav", dtype="int16", always_2d=True)
    np.testing.assert_array_equal(audio, sig)


def test_joints_only_take_claims_no_array_and_starts_at_its_first_row(tmp_path: Path) -> None:
    from tests.bag.bagmaker import T0
    from vbcli.bag import types as T
    from vbcli.bag.writer import BagWriter
    from vbcli.takecheck import validate_take

    bag = tmp_path / "arm.bag"
    names = ["head_pan_joint", "torso_lift_joint", "finger_slide_joint", "wrist_joint"]
    with BagWriter(bag) as w:
        for k in range(5):
            w.write("/joint_states", T.JOINT_STATE, T0 + k * 10_000_000 + 1000,
                    w.msgs.joint_state(T0 + k * 10_000_000, names, [0.1 * k, 0.2, 0.01 * k, -0.5]))
    m = extract_bag([bag], tmp_path / "t", ExtractOptions(joints="all")).manifest
    assert m.time_base_ns == T0  # the first row, not 0
    assert m.geometry["name"] == "none" and m.geometry["mics_m"] == []  # not the Kinect
    assert m.streams.joints is not None
    assert m.streams.joints.columns == ("stamp_ns", "head_pan_joint_rad", "torso_lift_joint_m",
                                        "finger_slide_joint_pos", "wrist_joint_pos")
    table = read_table(tmp_path / "t" / "joints.csv", TABLES["joints"])
    np.testing.assert_allclose(table["finger_slide_joint_pos"], [0.0, 0.01, 0.02, 0.03, 0.04])
    assert validate_take(tmp_path / "t") == []
    assert Take.open(tmp_path / "t").manifest.array.name == "none"


def test_a_damaged_indexed_chunk_is_one_entry_per_topic(tmp_path: Path) -> None:
    """The messages of several topics interleaved in a damaged chunk: one skipped entry per topic,
    with the count of its messages lost (not one entry per message)."""
    bag = tmp_path / "c.bag"
    spec = Spec(chunks=400, chunk=1024, joints=1200)
    write_bag(bag, spec)
    chunks = _ros1_chunks(bag)
    data = bytearray(bag.read_bytes())
    at = data.index(b"op=\x02", chunks[1] + 64)
    data[at + 3] = 9  # the first message record of the 2nd chunk: an op no record has
    bag.write_bytes(bytes(data))
    with pytest.raises(BagError, match="unreadable messages left out"):
        extract_bag([bag], tmp_path / "t")
    skipped = Take.open(tmp_path / "t").manifest.source.skipped
    assert sorted(s.topic for s in skipped if s.topic) == ["/joint_states", "/kinect/audio"]
    assert all(s.count and s.count > 1 for s in skipped)
