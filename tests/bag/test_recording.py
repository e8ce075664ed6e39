"""Plain recordings (WAV + image folder or video) -> takes: frame formats, stamps, skipped files."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import soundfile as sf

from vbcli.bag import recording
from vbcli.bag.frames import FrameWriter, image_format
from vbcli.bag.recording import RecordingOptions, extract_recording
from vbcli.errors import UsageError
from vbcli.take import TABLES, Take, read_table
from vbcli.takecheck import validate_take


def encoded(ext: str, value: int = 90, w: int = 16, h: int = 12) -> bytes:
    img = np.full((h, w, 3), value, np.uint8)
    ok, buf = cv2.imencode(f".{ext}", img)
    assert ok
    return buf.tobytes()


def wav(path: Path) -> Path:
    sf.write(str(path), np.zeros((1600, 4), np.int16), 16000, subtype="PCM_16")
    return path


@pytest.mark.parametrize("ext, expected", [
    ("jpg", "jpg"), ("png", "png"), ("webp", "webp"), ("tiff", "tiff"), ("bmp", "bmp"), ("ppm", "ppm"),
    ("pam", "pam"), ("ras", "ras"), ("gif", "gif"),
])
def test_image_format_by_content(ext: str, expected: str) -> None:
    assert image_format(encoded(ext)[:16]) == expected


def test_image_format_refuses_what_only_looks_like_an_image() -> None:
    assert image_format(b"P5 is the form we filled") is not None  # netpbm magic + white space
    assert image_format(b"P5x: not netpbm") is None
    assert image_format(b"RIFF\x10\x00\x00\x00WAVEfmt ") is None  # a WAV, not a WebP
    assert image_format(b"hello, world") is None


def test_folder_frames_are_read_by_content_and_skips_are_reported(tmp_path: Path,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "f0.jpg").write_bytes(encoded("jpg", 10))
    (frames / "f1.jpg").write_bytes(encoded("webp", 20))  # WebP bytes behind a .jpg name
    (frames / "f2.webp").write_bytes(encoded("webp", 30))
    (frames / "f3.PNG").write_bytes(encoded("png", 40))
    (frames / "notes.txt").write_text("recorded on Tuesday\n")
    (frames / "thumbs").mkdir()
    with caplog.at_level(logging.WARNING, logger="vbcli.bag"):
        result = extract_recording(wav(tmp_path / "r.wav"), tmp_path / "t",
                                   RecordingOptions(frames_dir=frames, fps=10))
    take = Take.open(result.path)
    idx = read_table(take.file("frames.csv"), TABLES["frames"])
    assert [Path(f).suffix for f in idx["file"]] == [".jpg", ".webp", ".webp", ".png"]
    assert take.file(idx["file"][1]).read_bytes() == (frames / "f1.jpg").read_bytes()
    means = [int(cv2.imread(str(take.file(f))).mean()) for f in idx["file"]]
    assert means == pytest.approx([10, 20, 30, 40], abs=2)
    stream = take.manifest.streams.frames
    assert stream is not None and stream.count == 4 and stream.encoding == "jpeg+webp+png"
    assert "notes.txt (not an image format OpenCV reads)" in caplog.text and "thumbs (not a file)" in caplog.text
    assert "f1.jpg (webp)" in caplog.text
    assert "2 file(s)" in take.manifest.source.notes and "notes.txt" in take.manifest.source.notes
    assert validate_take(result.path) == []


def test_a_folder_without_images_names_what_it_skipped(tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.jpg").write_text("not really a JPEG")
    with pytest.raises(UsageError, match=r"no images that OpenCV reads \(skipped: a.jpg"):
        extract_recording(wav(tmp_path / "r.wav"), tmp_path / "t", RecordingOptions(frames_dir=frames, fps=10))


@pytest.mark.parametrize("named, fps, stamps", [(False, 10.0, "fps"), (True, None, "names")])
def test_folder_takes_say_how_their_frames_are_stamped(tmp_path: Path, named: bool, fps: float | None,
                                                       stamps: str) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        (frames / (f"{1000 + 50_000_000 * i}.png" if named else f"img{i}.png")).write_bytes(encoded("png", i))
    result = extract_recording(wav(tmp_path / "r.wav"), tmp_path / "t", RecordingOptions(frames_dir=frames, fps=fps))
    assert result.manifest.source.stamps == stamps
    idx = read_table(Take.open(result.path).file("frames.csv"), TABLES["frames"])
    assert list(idx["stamp_ns"]) == ([1000, 50_001_000, 100_001_000] if named else [0, 100_000_000, 200_000_000])


def test_a_take_without_frames_has_no_stamps(tmp_path: Path) -> None:
    result = extract_recording(wav(tmp_path / "r.wav"), tmp_path / "t")
    assert result.manifest.source.stamps == "none"


class FakeCapture:
    """cv2.VideoCapture over given frames and presentation times (ms)."""

    def __init__(self, pts_ms: list[float], fps: float) -> None:
        self.pts_ms, self.fps, self.i = pts_ms, fps, -1

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def read(self) -> tuple[bool, Any]:
        self.i += 1
        if self.i >= len(self.pts_ms):
            return False, None
        return True, np.full((12, 16, 3), 10 * self.i, np.uint8)

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        assert prop == cv2.CAP_PROP_POS_MSEC
        return self.pts_ms[self.i]

    def release(self) -> None:
        pass


@pytest.mark.parametrize("pts_ms, fps, want_ms, stamps", [
    ([500.0, 540.0, 600.0, 700.0, 710.0], None, [0, 40, 100, 200, 210], "video"),  # variable rate kept
    ([0.0, 0.0, 0.0], None, [0, 40, 80], "fps"),  # no timestamps: the nominal 25 fps
    ([0.0, 40.0, 30.0, 30.0], None, [0, 40, 80, 120], "video"),  # they stop increasing: 25 fps from there
    ([0.0, 40.0, 100.0], 10.0, [0, 100, 200], "fps"),  # --fps rules
])
def test_video_frames_follow_the_video_timestamps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   pts_ms: list[float], fps: float | None, want_ms: list[int],
                                                   stamps: str) -> None:
    monkeypatch.setattr(recording.cv2, "VideoCapture", lambda path: FakeCapture(pts_ms, 25.0))
    (tmp_path / "v.mp4").write_bytes(b"\0" * 64)
    t0 = 1_700_000_000_000_000_000
    result = extract_recording(wav(tmp_path / "r.wav"), tmp_path / "t",
                               RecordingOptions(video=tmp_path / "v.mp4", fps=fps, start_ns=t0))
    assert result.manifest.source.stamps == stamps
    idx = read_table(Take.open(result.path).file("frames.csv"), TABLES["frames"])
    assert list(idx["stamp_ns"]) == [t0 + ms * 1_000_000 for ms in want_ms]


def test_compressed_frames_of_any_opencv_format(tmp_path: Path) -> None:
    with FrameWriter(tmp_path, "/cam/image/compressed") as frames:
        frames.add_compressed(0, np.frombuffer(encoded("jpg"), np.uint8), "jpeg")
        frames.add_compressed(1, np.frombuffer(encoded("webp"), np.uint8), "webp")
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["000000.jpg", "000001.webp"]
    assert frames.encoding == "jpeg+webp"
