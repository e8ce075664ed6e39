"""Shared fixtures: a complete small take with every file type."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from vbcli.audio import write_audio
from vbcli.geometry import KINECT, KINECT_RGB
from vbcli.take import (
    TABLES,
    AudioStream,
    BeamStream,
    CameraStream,
    FramesStream,
    ReferencesStream,
    ScoreStream,
    Source,
    TableStream,
    TruthStream,
    create_take,
    file_ref,
    new_manifest,
    provenance,
    write_manifest,
    write_table,
)

T0 = 1_700_000_000_000_000_000
FS = 16000


def build_full_take(path: Path, seed: int = 0, seconds: float = 2.0) -> Path:
    """A take with audio, frames, camera, joints, base pose, AOI, refs, truth, a beam and a score."""
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    with create_take(path) as root:
        audio = (0.1 * rng.standard_normal((4, n))).clip(-1, 1)
        write_audio(root / "audio.wav", audio, FS, "PCM_16")
        a = AudioStream(file_ref(root, "audio.wav"), FS, 4, n, "PCM_16", T0, ("ch1", "ch2", "ch3", "ch4"))
        (root / "frames").mkdir()
        names, stamps, hashes = [], [], []
        from vbcli.fsio import sha256_file

        for i in range(5):
            img = np.full((48, 64, 3), 40 * i, np.uint8)
            rel = f"frames/{i:06d}.png"
            cv2.imwrite(str(root / rel), img)
            names.append(rel)
            stamps.append(T0 + i * 66_666_667)
            hashes.append(sha256_file(root / rel))
        write_table(root / "frames.csv", TABLES["frames"], {"index": range(5), "stamp_ns": stamps, "file": names, "sha256": hashes})
        fr = FramesStream(file_ref(root, "frames.csv"), "frames", 5, 64, 48, "png")
        (root / "camera.json").write_text(json.dumps({**KINECT_RGB.to_dict(), "frame_id": "cam"}))
        cam = CameraStream(file_ref(root, "camera.json"))
        joints = {"stamp_ns": stamps, "head_pan_joint_rad": [0.0, 0.01, 0.02, 0.03, 0.04]}
        write_table(root / "joints.csv", TABLES["joints"], joints)
        jt = TableStream(file_ref(root, "joints.csv"), "joints", 5, tuple(joints))
        aoi = {
            "stamp_ns": stamps, "aoi_deg": [10.0, 9.5, 9.0, float("nan"), 8.0], "confidence": [0.9] * 5,
            "state": ["tracked", "tracked", "tracked", "lost", "tracked"],
            "box_x_px": [1.0] * 5, "box_y_px": [2.0] * 5, "box_w_px": [3.0] * 5, "box_h_px": [4.0] * 5,
        }
        write_table(root / "aoi.csv", TABLES["aoi"], aoi)
        at = TableStream(file_ref(root, "aoi.csv"), "aoi", 5, tuple(aoi))
        (root / "refs").mkdir()
        (root / "refs/text").write_text("slt-x-0001 hello robot\nslt-x-0002 go left\n")
        (root / "refs/segments").write_text("slt-x-0001 rec 0.10 0.90\nslt-x-0002 rec 1.00 1.80\n")
        (root / "refs/utt2spk").write_text("slt-x-0001 slt\nslt-x-0002 slt\n")
        refs = ReferencesStream(file_ref(root, "refs/text"), 2, file_ref(root, "refs/segments"), file_ref(root, "refs/utt2spk"))
        (root / "truth").mkdir()
        truth = {"stamp_ns": stamps, "aoi_deg": [10.0, 9.6, 9.1, 8.6, 8.1], "head_pan_rad": [0.0] * 5, "in_view": [1] * 5}
        write_table(root / "truth/truth_aoi.csv", TABLES["truth_aoi"], truth)
        write_audio(root / "truth/clean.wav", audio[0], FS, "PCM_16")
        write_audio(root / "truth/clean_early.wav", 0.5 * audio[0], FS, "PCM_16")
        tr = TruthStream(
            aoi=TableStream(file_ref(root, "truth/truth_aoi.csv"), "truth_aoi", 5, tuple(truth)),
            clean=AudioStream(file_ref(root, "truth/clean.wav"), FS, 1, n, "PCM_16", T0),
            clean_early=AudioStream(file_ref(root, "truth/clean_early.wav"), FS, 1, n, "PCM_16", T0),
        )
        (root / "beams").mkdir()
        write_audio(root / "beams/ref.wav", audio[0], FS, "PCM_16")
        (root / "beams/ref.json").write_text(json.dumps({"schema": "vbeam.beam", "version": "1.0", "method": "ref"}))
        beam = BeamStream("ref", file_ref(root, "beams/ref.wav"), file_ref(root, "beams/ref.json"), FS, n, "PCM_16")
        (root / "scores").mkdir()
        (root / "scores/ref.json").write_text(json.dumps({"schema": "vbeam.score", "version": "1.0"}))
        score = ScoreStream(file_ref(root, "scores/ref.json"), "ref", 0.25, 4)
        m = new_manifest(KINECT, Source("test", topics={"audio": "/kinect/audio"}), T0)
        m = m.with_streams(
            audio=a, frames=fr, camera=cam, joints=jt, aoi=at, references=refs, truth=tr,
            beams={"ref": beam}, scores={"ref": score},
        ).with_provenance(provenance("test", {"seed": seed}, argv=["pytest"]))
        write_manifest(root, m)
    return path


@pytest.fixture
def full_take(tmp_path: Path) -> Path:
    return build_full_take(tmp_path / "take")


# Hypothesis profiles: ``ci`` (the default: few examples, the same ones every run) and ``thorough`` for
# local runs (``pytest --hypothesis-profile thorough``: many random examples; failures kept in .hypothesis/).
settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True, database=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "thorough", max_examples=1000, deadline=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile("ci")
