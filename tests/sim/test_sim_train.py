"""vbeam simulate --train: EbT-like training takes in static scenes."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from vbcli.cli import cli
from vbcli.errors import UsageError
from vbcli.geometry import KINECT
from vbcli.sim.scene import Scene, array_to_room
from vbcli.sim.speech import reference_words, sentences
from vbcli.sim.train import Pose, Renderer, TrainRequest, TrainResult, render_training
from vbcli.take import Take
from vbcli.takecheck import validate_take

needs_flite = pytest.mark.skipif(shutil.which("flite") is None, reason="flite is not installed (Debian package flite)")
SCENE = replace(Scene(), rt60_s=0.3)


@pytest.fixture(scope="module")
def train_take(tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    if shutil.which("flite") is None:
        pytest.skip("flite is not installed (Debian package flite)")
    out = tmp_path_factory.mktemp("train") / "train"
    req = TrainRequest(utterances=8, seed=4, output=out, scene=SCENE, angles_deg=(-60.0, 90.0), distances_m=(1.0,))
    return render_training(req)


def test_pose_puts_the_loudspeaker_at_its_aoi_and_distance() -> None:
    scene = Scene()
    for aoi, dist in ((-150.0, 3.0), (30.0, 1.0), (90.0, 2.0)):
        centre, yaw = Pose(aoi, dist).array(scene)
        d = np.asarray(scene.target_xyz)[:2] - centre[:2]
        assert np.hypot(*d) == pytest.approx(dist)
        seen = math.degrees(math.atan2(d[1], d[0]) - yaw)
        assert (seen - aoi + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-9)


def test_a_source_at_plus_90_deg_reaches_ch4_before_ch1() -> None:
    """The rendered responses follow the take's AOI convention (docs/format.md: 10.5 samples)."""
    scene = replace(Scene(), rt60_s=0.2)
    req = TrainRequest(utterances=1, seed=0, output=Path("unused"), scene=scene)
    renderer = Renderer(req, KINECT, np.random.SeedSequence(0), [np.ones(16000)])
    rirs = renderer.pose(Pose(90.0, 2.0)).speech
    lag = int(np.argmax(np.abs(rirs[0]))) - int(np.argmax(np.abs(rirs[3])))
    assert lag in (10, 11)
    centre, yaw = Pose(90.0, 2.0).array(scene)
    mics = array_to_room(centre, yaw, KINECT.positions)
    assert np.linalg.norm(mics[0] - mics[3]) == pytest.approx(0.226)


def test_snr_and_level_of_a_noisy_utterance() -> None:
    scene = replace(Scene(), rt60_s=0.2, robot_noise=False)
    req = TrainRequest(utterances=1, seed=0, output=Path("unused"), scene=scene)
    rng = np.random.default_rng(3)
    babble = [np.sin(np.arange(32000) * 0.05 * (k + 1)) * rng.random(32000) for k in range(3)]
    renderer = Renderer(req, KINECT, np.random.SeedSequence(1), babble)
    dry = rng.standard_normal(16000) * np.hanning(16000)
    pose = Pose(-30.0, 2.0)
    clean, start = renderer.render(dry, pose, False, 0.0, 1, 0.0, np.random.default_rng(9), 4800)
    noisy, start2 = renderer.render(dry, pose, True, 12.5, 2, 0.0, np.random.default_rng(9), 4800)
    assert start == start2 == 4800 + renderer.pose(pose).direct_samples
    active = slice(start, start + len(dry))
    level = 10 * math.log10(np.mean(clean[0, active] ** 2))
    assert level == pytest.approx(scene.speech_level_dbfs, abs=1e-6)
    noise = noisy - clean
    snr = 10 * math.log10(np.mean(clean[0, active] ** 2) / np.mean(noise[0, active] ** 2))
    assert snr == pytest.approx(12.5, abs=1e-6)
    assert np.mean(noise[0, :4800] ** 2) > 0  # the background starts before the speech


def test_training_take(train_take: TrainResult) -> None:
    take = Take.open(train_take.take)
    assert validate_take(train_take.take) == []
    audio = take.manifest.streams.audio
    assert audio is not None and audio.channels == 4 and audio.sample_rate_hz == 16000
    doc = json.loads(take.file("truth/scene.json").read_text())
    assert doc["schema"] == "vbeam.train-scene" and doc["seed"] == 4
    rows = doc["utterances"]
    assert len(rows) == 8 == train_take.utterances
    assert sum(not r["noisy"] for r in rows) == 2 == train_take.clean  # round(0.25 * 8)
    assert [r["speaker"] for r in rows[:4]] == ["slt", "rms", "awb", "kal16"]
    assert all(10 <= r["snr_db"] <= 20 for r in rows if r["noisy"])
    assert sorted({(r["aoi_deg"], r["distance_m"]) for r in rows}) == [(-60.0, 1.0), (90.0, 1.0)]
    train_ids = {s.id for s in sentences("train")}
    assert {r["sentence"] for r in rows} <= train_ids and doc["sentence_split"] == "train"
    test_words = {reference_words(s.text) for s in sentences("test")}
    assert not test_words & {line.split(" ", 1)[1] for line in take.file("refs/text").read_text().splitlines()}
    segs = [line.split() for line in take.file("refs/segments").read_text().splitlines()]
    text = dict(line.split(" ", 1) for line in take.file("refs/text").read_text().splitlines())
    assert [s[0] for s in segs] == [r["utt"] for r in rows] and set(text) == {r["utt"] for r in rows}
    x, rate = sf.read(str(take.file("audio.wav")), always_2d=True)
    for (utt, _, a, b), row in zip(segs, rows, strict=True):
        if not row["noisy"]:  # noise-free: silent before the direct sound, at the speech level during it
            i, j = int(round(float(a) * rate)), int(round(float(b) * rate))
            assert np.max(np.abs(x[i - 800:i - 10, 0])) < 1e-3, utt
            assert 10 * math.log10(np.mean(x[i:j, 0] ** 2)) == pytest.approx(-26.0, abs=0.2)


def test_same_seed_same_take(train_take: TrainResult, tmp_path: Path) -> None:
    again = render_training(TrainRequest(utterances=8, seed=4, output=tmp_path / "again", scene=SCENE,
                                         angles_deg=(-60.0, 90.0), distances_m=(1.0,)))
    a = sf.read(str(train_take.take / "audio.wav"))[0]
    b = sf.read(str(again.take / "audio.wav"))[0]
    np.testing.assert_array_equal(a, b)


def test_pose_outside_the_room_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="outside the 8 x 6 m room"):
        render_training(TrainRequest(utterances=1, seed=0, output=tmp_path / "t", distances_m=(3.6,)))
    assert not (tmp_path / "t").exists()


def test_cli_train_refuses_bag_options(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["simulate", "--train", "--preset", "sample", "-o", str(tmp_path / "t")])
    assert res.exit_code == 2 and "--preset does not apply" in res.output


@needs_flite
def test_cli_train_writes_a_take(tmp_path: Path) -> None:
    out = tmp_path / "train"
    res = CliRunner().invoke(cli, ["simulate", "--train", "--utterances", "2", "--rt60", "0.2", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "2 utterances, 1 noise-free" in res.output  # 25 % of 2, rounded half up
    assert Take.open(out).manifest.streams.references is not None
    res = CliRunner().invoke(cli, ["simulate", "--train", "--utterances", "2", "-o", str(out)])
    assert res.exit_code == 1 and "output exists" in res.output
