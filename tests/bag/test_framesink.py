"""Frame files written by worker processes: content, index order, hashes, failures."""

from __future__ import annotations

import csv
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.bag.bagmaker import Spec, jpeg, write_bag
from vbcli.bag.extract import extract_bag
from vbcli.bag.frames import FrameWriter
from vbcli.bag.framesink import FrameSink, SinkError, write_file
from vbcli.errors import BagError

HEADER = ["index", "stamp_ns", "file", "sha256"]


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_bytes_and_file_ranges_in_index_order(tmp_path: Path, workers: int) -> None:
    rng = np.random.default_rng(5)
    source = tmp_path / "source.bin"
    blob = rng.bytes(200_000)
    source.write_bytes(blob)
    (tmp_path / "frames").mkdir()
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER, workers)
    want = {}
    for i in range(100):  # more than a few batches per worker
        rel = f"frames/{i:06d}.jpg"
        if i % 2:  # written by the caller, hashed by a worker
            payload = rng.bytes(int(rng.integers(1, 5000)))
            write_file(str(tmp_path / rel), payload)
            sink.add((i, 1000 + i, rel, "", 0, len(payload), b"", ""))
        else:  # copied from a range of the source file by a worker
            offset, length = int(rng.integers(0, 150_000)), int(rng.integers(1, 50_000))
            payload = blob[offset:offset + length]
            sink.add((i, 1000 + i, rel, str(source), offset, length, b"", ""))
        want[rel] = payload
    assert sink.close() == 100
    index = rows(tmp_path / "frames.csv")
    assert [int(r["index"]) for r in index] == list(range(100))
    assert [int(r["stamp_ns"]) for r in index] == [1000 + i for i in range(100)]
    for r in index:
        data = (tmp_path / r["file"]).read_bytes()
        assert data == want[r["file"]]
        assert r["sha256"] == hashlib.sha256(data).hexdigest()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "frames.csv", "source.bin"]  # no parts left


def test_a_failing_write_is_reported_with_the_file(tmp_path: Path) -> None:
    (tmp_path / "src").write_bytes(b"x" * 100)
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER, 2)
    for i in range(40):
        sink.add((i, i, f"missing-dir/{i}.jpg", str(tmp_path / "src"), 0, 10, b"", ""))
    with pytest.raises(SinkError) as err:
        sink.close()
    assert "missing-dir" in str(err.value.filename) and "No such file" in err.value.strerror
    assert not list(tmp_path.glob("frames.csv*"))  # no index left behind


def test_a_range_past_the_end_of_the_file_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "src").write_bytes(b"abc")
    (tmp_path / "frames").mkdir()
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER)
    sink.add((0, 0, "frames/0.jpg", str(tmp_path / "src"), 1, 10, b"", ""))
    with pytest.raises(SinkError, match="fewer than 10 bytes at byte 1"):
        sink.close()


def test_frame_writer_turns_failures_into_bag_errors(tmp_path: Path) -> None:
    (tmp_path / "src").write_bytes(jpeg(0))
    writer = FrameWriter(tmp_path, "/camera", workers=1)
    writer.add_bytes(0, jpeg(0), "jpg", None, "jpeg", (str(tmp_path / "src"), 0))
    os.rmdir(tmp_path / "frames")  # the worker's write will fail
    with pytest.raises(BagError, match="writing frames into .*frames failed"):
        writer.close()
    (tmp_path / "second").mkdir()
    writer = FrameWriter(tmp_path / "second", "/camera", workers=1)
    os.rmdir(tmp_path / "second" / "frames")  # the caller's own write fails
    with pytest.raises(BagError, match="cannot write frame 0 into"):
        writer.add_bytes(0, jpeg(0), "jpg", None, "jpeg")
    writer.abort()


def test_workers_leave_ctrl_c_to_the_reading_process(tmp_path: Path) -> None:
    (tmp_path / "src").write_bytes(b"abcdef")
    (tmp_path / "frames").mkdir()
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER, 1)
    sink.add((0, 0, "frames/0.jpg", str(tmp_path / "src"), 2, 3, b"", ""))
    sink._flush()
    deadline = time.monotonic() + 60
    while not (tmp_path / "frames" / "0.jpg").exists() and time.monotonic() < deadline:
        time.sleep(0.01)  # the worker has started (and installed its handler) once it wrote a frame
    os.kill(sink._workers[0].proc.pid, signal.SIGINT)
    sink.add((1, 1, "frames/1.jpg", str(tmp_path / "src"), 0, 2, b"", ""))
    assert sink.close() == 2
    assert (tmp_path / "frames" / "0.jpg").read_bytes() == b"cde"
    assert (tmp_path / "frames" / "1.jpg").read_bytes() == b"ab"


def test_abort_stops_the_workers(tmp_path: Path) -> None:
    (tmp_path / "frames").mkdir()
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER, 2)
    procs = [w.proc for w in sink._workers]
    sink.add((0, 0, "frames/0.jpg", "", 0, 1, b"", ""))
    sink.abort()
    assert all(p.poll() is not None for p in procs)
    assert not list(tmp_path.glob("frames.csv*"))


def test_works_from_a_script_without_a_main_guard(tmp_path: Path) -> None:
    """multiprocessing's spawn would re-run such a script in the child; the worker is a plain subprocess."""
    bag = tmp_path / "rec.bag"
    write_bag(bag, Spec(frames=6, chunks=10))
    script = tmp_path / "script.py"
    script.write_text(f"from vbcli.bag.extract import extract_bag\n"
                      f"print(extract_bag([{str(bag)!r}], {str(tmp_path / 'take')!r}).manifest.streams.frames.count)\n")
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "6"


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_extract_output_does_not_depend_on_jobs(tmp_path: Path, fmt: str) -> None:
    bag = tmp_path / ("rec.bag" if fmt == "ros1" else "rec")
    write_bag(bag, Spec(fmt=fmt, frames=50, chunks=60))
    for jobs in (1, 2):
        extract_bag([bag], tmp_path / f"t{jobs}", jobs=jobs)
    assert (tmp_path / "t1" / "frames.csv").read_bytes() == (tmp_path / "t2" / "frames.csv").read_bytes()
    index = rows(tmp_path / "t1" / "frames.csv")
    assert len(index) == 50
    for i, r in enumerate(index):
        assert (tmp_path / "t1" / r["file"]).read_bytes() == jpeg(i)


def test_workers_report_their_own_peak_memory(tmp_path: Path) -> None:
    (tmp_path / "frames").mkdir()
    (tmp_path / "src").write_bytes(bytes(300_000))
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER, 2)
    for i in range(4):
        sink.add((i, i, f"frames/{i}.jpg", str(tmp_path / "src"), 0, 300_000, b"", ""))
    sink.close()
    assert 1_000 < sink.peak_kb < 100_000  # a small interpreter, not the pages it shared with its parent


def test_prefix_and_pixel_transforms(tmp_path: Path) -> None:
    (tmp_path / "frames").mkdir()
    pixels = np.arange(2 * 3 * 3, dtype=np.uint8)  # 2x3 colour pixels, RGB triplets 0 1 2, 3 4 5...
    depth = np.array([1, 258, 65535, 4096], "<u2")
    (tmp_path / "src").write_bytes(b"xx" + pixels.tobytes() + depth.tobytes())
    sink = FrameSink(str(tmp_path), str(tmp_path / "frames.csv"), HEADER, 1)
    sink.add((0, 0, "frames/0.ppm", str(tmp_path / "src"), 2, 18, b"P6\n3 2\n255\n", "swap3"))
    sink.add((1, 1, "frames/1.pgm", str(tmp_path / "src"), 20, 8, b"P5\n2 2\n65535\n", "swap16"))
    sink.close()
    first = (tmp_path / "frames" / "0.ppm").read_bytes()
    assert first == b"P6\n3 2\n255\n" + pixels.reshape(-1, 3)[:, ::-1].tobytes()
    assert (tmp_path / "frames" / "1.pgm").read_bytes() == b"P5\n2 2\n65535\n" + depth.astype(">u2").tobytes()
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "frames" / "1.pgm"), cv2.IMREAD_UNCHANGED),
                                  depth.reshape(2, 2))
    index = rows(tmp_path / "frames.csv")
    assert index[0]["sha256"] == hashlib.sha256(first).hexdigest()


def test_padded_rows_and_odd_encodings_take_the_decoding_path(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    img = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)  # rgb8
    padded = np.zeros((4, 16), np.uint8)  # step 16 > 5 * 3
    padded[:, :15] = img.reshape(4, 15)
    rgba = rng.integers(0, 256, (4, 5, 4), dtype=np.uint8)
    with FrameWriter(tmp_path, "/camera", workers=1) as writer:
        writer.add_raw(0, 4, 5, "rgb8", 0, 16, padded.reshape(-1))
        writer.add_raw(1, 4, 5, "rgba8", 0, 20, rgba.reshape(-1))
        writer.add_raw(2, 4, 5, "rgb8", 0, 15, img.reshape(-1))
    index = rows(tmp_path / "frames.csv")
    assert [r["file"].rsplit(".", 1)[1] for r in index] == ["ppm", "png", "ppm"]
    for r, want in zip(index, (img[..., ::-1], rgba[..., [2, 1, 0, 3]], img[..., ::-1]), strict=True):
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / r["file"]), cv2.IMREAD_UNCHANGED), want)
    with pytest.raises(BagError, match="needs 60 bytes, has 30"), \
            FrameWriter(tmp_path / "frames", "/camera", workers=1) as writer:
        writer.add_raw(0, 4, 5, "rgb8", 0, 15, img.reshape(-1)[:30])
