"""End to end without ROS: a plain 4-channel WAV and a folder of frames -> extract -> track ->
beamform -> score, through the command line.  The sign is drawn at a known AOI and the audio is a
plane wave from that direction, so each step's output can be checked against the truth."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import soundfile as sf
from click.testing import CliRunner

from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from tests.vision import testframes as tf
from vbcli.cli import cli
from vbcli.geometry import KINECT_RGB
from vbcli.take import TABLES, Take, read_table

AOI_DEG = 15.0  # the sign's (and the talker's) AOI: left of the image centre
FPS = 10.0


def vbeam(*args: object) -> str:
    res = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)
    assert res.exit_code == 0, f"vbeam {' '.join(map(str, args))}: exit {res.exit_code}\n{res.output}"
    return res.output


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.dot(a, b) / np.sqrt(np.dot(a, a) * np.dot(b, b)))


def test_plain_wav_and_frames_folder_through_every_step(tmp_path: Path) -> None:
    rng = np.random.default_rng(21)
    source = bandlimited_noise(rng, 3 * FS)
    mics = plane_wave(source, AOI_DEG) + 0.05 * rng.standard_normal((4, 3 * FS))
    sf.write(str(tmp_path / "rec.wav"), (0.25 * mics / np.max(np.abs(mics))).T, FS, subtype="PCM_16")
    frames = tmp_path / "frames"
    frames.mkdir()
    u, v = tf.aoi_to_pixel(AOI_DEG, 220.0, KINECT_RGB)  # a 640x480 Kinect-like camera, no camera.json
    background = tf.background(rng)
    for i in range(20):
        img = background.copy()
        tf.draw_sign(img, u, v, 70.0)
        cv2.imwrite(str(frames / f"frame_{i:03d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    (frames / "README.txt").write_text("frames of the take, 10 fps\n")
    refs = tmp_path / "refs"
    refs.mkdir()
    (refs / "text").write_text("spk1-001 the cat sat\n")
    (refs / "segments").write_text("spk1-001 rec 0.50 2.50\n")

    vbeam("extract", tmp_path / "rec.wav", "-o", tmp_path / "take", "--frames", frames, "--fps", FPS,
          "--refs", refs)
    take = Take.open(tmp_path / "take")
    assert take.manifest.source.stamps == "fps" and "README.txt" in take.manifest.source.notes
    assert take.manifest.streams.frames is not None and take.manifest.streams.frames.count == 20

    vbeam("track", tmp_path / "take")
    aoi = read_table(tmp_path / "take" / "aoi.csv", TABLES["aoi"])
    assert list(aoi["stamp_ns"]) == [round(i * 1e9 / FPS) for i in range(20)]
    assert np.all(aoi["state"] == "tracked")
    np.testing.assert_allclose(aoi["aoi_deg"], AOI_DEG, atol=0.3)

    vbeam("beamform", tmp_path / "take", "--method", "ds-aoi")
    vbeam("beamform", tmp_path / "take", "--method", "ds", "--angle", -AOI_DEG, "--name", "mirrored")
    sidecar = json.loads((tmp_path / "take" / "beams" / "ds-aoi.json").read_text())
    np.testing.assert_allclose(sidecar["windows"]["aoi_deg"], AOI_DEG, atol=0.3)
    steered, _ = sf.read(str(tmp_path / "take" / "beams" / "ds-aoi.wav"))
    mirrored, _ = sf.read(str(tmp_path / "take" / "beams" / "mirrored.wav"))
    inner = slice(FS // 4, -FS // 4)
    assert correlation(steered[inner], source[inner]) > 0.98  # the talker's wave adds up in phase
    assert correlation(mirrored[inner], source[inner]) < 0.8  # steered at the mirror image, it does not

    say = f"{sys.executable} -c \"print('the cat sat')\" {{wav}}"
    vbeam("score", tmp_path / "take", "--beam", "ds-aoi", "--decoder", "command", "--command", say, "-j", "1")
    doc = json.loads((tmp_path / "take" / "scores" / "ds-aoi.json").read_text())
    assert (doc["totals"]["words"], doc["totals"]["errors"]) == (3, 0)
    (tmp_path / "hyp.txt").write_text("spk1-001 the cat sat down\n")
    out = vbeam("score", tmp_path / "take" / "beams" / "ds-aoi.wav", "--decoder", "hyp", "--hyp",
                tmp_path / "hyp.txt", "--refs", refs, "-o", "-")
    assert json.loads(out)["totals"]["ins"] == 1
    assert vbeam("validate", tmp_path / "take").strip().endswith("ok")
