"""The tracker's inputs: frame stamps, each frame's size and camera model, camera.json values."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf

from tests.vision import testframes as tf
from vbcli.bag.recording import RecordingOptions, extract_recording
from vbcli.errors import TakeError
from vbcli.fsio import write_text
from vbcli.geometry import KINECT_RGB, CameraIntrinsics
from vbcli.take import CAMERA_FILE, TABLES, CameraStream, Take, read_table, write_table
from vbcli.vision.pipeline import kinect_defaults, track_take

BASE = CameraIntrinsics(640, 480, 600.0, 600.0, 330.0, 250.0)


def sign_frame(rng: np.random.Generator, intr: CameraIntrinsics, aoi_deg: float, size_px: float) -> np.ndarray:
    """A frame of ``intr``'s size with the sign drawn where ``intr`` sees the AOI."""
    img = tf.background(rng, intr.width, intr.height)
    tf.draw_sign(img, *tf.aoi_to_pixel(aoi_deg, intr.cy, intr), size_px)
    return img


def set_camera(take_path: Path, data: dict[str, object]) -> None:
    take = Take.open(take_path)
    write_text(take.file(CAMERA_FILE), json.dumps(data), overwrite=True)
    take.update(lambda m: m.with_streams(camera=CameraStream(take.ref(CAMERA_FILE), made_by="test")))


def test_a_plain_take_stamped_from_fps_is_tracked(tmp_path: Path) -> None:
    take = tf.render_take(tmp_path / "t", np.full(6, 10.0), size_px=60)
    opened = Take.open(take)  # made as extract made plain takes before: stamps "none", frames timed
    opened.update(lambda m: dataclasses.replace(m, source=dataclasses.replace(m.source, stamps="none")))
    cols = track_take(Take.open(take), "sign").columns
    assert np.all(cols["state"] == "tracked")
    np.testing.assert_allclose(cols["aoi_deg"], 10.0, atol=0.3)


def test_frames_with_one_stamp_are_refused_with_the_truth(tmp_path: Path) -> None:
    take = tf.render_take(tmp_path / "t", np.full(3, 0.0))
    index = Take.open(take).file("frames.csv")
    table = read_table(index, TABLES["frames"])
    table["stamp_ns"][:] = table["stamp_ns"][0]
    write_table(index, TABLES["frames"], table, overwrite=True)
    with pytest.raises(TakeError, match=f"no time stamps \\(all {table['stamp_ns'][0]} ns\\)"):
        track_take(Take.open(take), "sign")


def test_frames_of_two_sizes_each_get_their_own_camera_model(tmp_path: Path) -> None:
    """A plain take whose second half is the same camera at twice the resolution (no camera.json)."""
    rng = np.random.default_rng(4)
    folder = tmp_path / "frames"
    folder.mkdir()
    small, large = kinect_defaults(640, 480), kinect_defaults(1280, 960)
    for i in range(8):
        intr = small if i < 4 else large
        cv2.imwrite(str(folder / f"f{i}.png"), sign_frame(rng, intr, 12.0, 60 if i < 4 else 120))
    sf.write(str(tmp_path / "r.wav"), np.zeros((16000, 4), np.int16), 16000)
    result = extract_recording(tmp_path / "r.wav", tmp_path / "t", RecordingOptions(frames_dir=folder, fps=10))
    cols = track_take(Take.open(result.path), "sign").columns
    assert np.all(cols["state"] == "tracked")
    np.testing.assert_allclose(cols["aoi_deg"], 12.0, atol=0.3)


def test_camera_json_is_scaled_to_a_frame_of_another_resolution(tmp_path: Path,
                                                                caplog: pytest.LogCaptureFixture) -> None:
    half = CameraIntrinsics(320, 240, 300.0, 300.0, 164.75, 124.75)  # BASE at half the resolution
    take = tf.render_take(tmp_path / "t", np.full(5, -8.0), size_px=40, intr=half)
    set_camera(take, BASE.to_dict())
    with caplog.at_level(logging.WARNING, logger="vbcli.vision"):
        cols = track_take(Take.open(take), "sign").columns
    np.testing.assert_allclose(cols["aoi_deg"], -8.0, atol=0.3)
    assert "is 320x240 px" in caplog.text and "is for 640x480 px" in caplog.text and "scaled by 0.5" in caplog.text


def test_a_frame_of_another_aspect_ratio_is_refused(tmp_path: Path) -> None:
    other = CameraIntrinsics(400, 240, 300.0, 300.0, 199.5, 119.5)
    take = tf.render_take(tmp_path / "t", np.full(3, 0.0), size_px=40, intr=other)
    set_camera(take, BASE.to_dict())
    with pytest.raises(TakeError, match=r"000000.jpg: the frame is 400x240 px, .*camera.json is for 640x480 px, "
                                        r"and the aspect ratios differ"):
        track_take(Take.open(take), "sign")


@pytest.mark.parametrize("change, message", [
    ({"fx": 0.0}, r"fx = 0.0 px"),
    ({"fy": -525.0}, r"fy = -525.0 px"),
    ({"cx": float("nan")}, r"cx = nan px"),
    ({"width": 0}, r"width = 0 px"),
])
def test_impossible_intrinsics_are_refused(tmp_path: Path, change: dict[str, float], message: str) -> None:
    take = tf.render_take(tmp_path / "t", np.full(3, 0.0), size_px=60)
    set_camera(take, {**KINECT_RGB.to_dict(), **change})
    with pytest.raises(TakeError, match=f"camera.json: not a camera model: {message}"):
        track_take(Take.open(take), "sign")


def test_an_uncalibrated_camera_falls_back_to_the_defaults_with_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    take = tf.render_take(tmp_path / "t", np.full(4, 15.0), size_px=60)  # drawn with the Kinect model
    set_camera(take, {**KINECT_RGB.to_dict(), "fx": 0.0, "fy": 0.0, "cx": 0.0, "cy": 0.0})
    with caplog.at_level(logging.WARNING, logger="vbcli.vision"):
        cols = track_take(Take.open(take), "sign").columns
    np.testing.assert_allclose(cols["aoi_deg"], 15.0, atol=0.3)
    assert "uncalibrated" in caplog.text
