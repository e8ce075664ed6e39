"""studies/servo_components.py on a tiny simulated take: the parts add up to the take's beam, and
the directions are the scene's."""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from tests.sim.conftest import tiny_request
from vbcli.bag.extract import extract_bag
from vbcli.sim.run import mix_images, render_images
from vbcli.take import Take

ROOT = Path(__file__).resolve().parents[2]
SNR = 10.0


def load_study():
    spec = importlib.util.spec_from_file_location("servo_components", ROOT / "studies" / "servo_components.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["servo_components"] = module
    spec.loader.exec_module(module)
    return module


study = load_study()


@pytest.fixture(scope="module", params=["NST-1", "VbST-1"])
def made(request, tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp(request.param)
    req = replace(tiny_request(tmp / "unused.bag", seed=4, utterances=2), condition=request.param)
    images = render_images(req, tmp / "images")
    mixed = mix_images(images, SNR, tmp / "take.bag")
    extract_bag([mixed.bag], tmp / "take")
    return tmp / "images", tmp / "take"


def gains(rows: list[dict], method: str, band: str) -> dict[str, float]:
    return {r["part"]: r["gain_db"] for r in rows if r["method"] == method and r["band"] == band}


def test_the_parts_are_the_takes_beam_and_a_beam_keeps_what_it_is_steered_at(made) -> None:
    images, take = made
    rows = study.study(images, take, SNR, ["ds-aoi", "ds"], truth=True)  # stops unless the parts sum to the take
    assert {r["band"] for r in rows} == {b for b, _, _ in study.BANDS}
    for band, _, _ in study.BANDS:
        steered = gains(rows, "ds-aoi", band)
        assert set(steered) == {*study.PARTS, "snr gain (speech - noise)"}
        assert steered["snr gain (speech - noise)"] == pytest.approx(steered["speech"] - steered["noise"], abs=0.02)
    # delay-and-sum keeps the source it is steered at (the direct sound adds in phase; it loses some
    # reverberation, more at high frequencies) and is directional only where the wavelength is short
    for band in ("250 Hz", "500 Hz", "1 kHz", "2 kHz"):
        assert -2.0 < gains(rows, "ds-aoi", band)["speech"] <= 0.5, band
    high = gains(rows, "ds-aoi", "4 kHz")
    assert high["loudspeakers"] < high["speech"] - 3.0  # the loudspeaker is 30-40 deg from the target
    assert abs(gains(rows, "ds-aoi", "250 Hz")["loudspeakers"]) < 1.0
    inputs = {r["part"]: r["input_dbfs"] for r in rows if r["method"] == "ds" and r["band"] == "all"}
    assert inputs["speech"] - inputs["loudspeakers"] == pytest.approx(SNR, abs=1.0)  # the mix's calibration
    if not study.Images.open(images, SNR).scene.head_servo:  # the robot at 0 deg, the target at about 18
        assert all(abs(gains(rows, "ds", b)["robot"]) < 1.0 for b, _, _ in study.BANDS)
        assert gains(rows, "ds-aoi", "4 kHz")["robot"] < -3.0


def test_a_take_of_another_snr_is_refused(made) -> None:
    images, take = made
    with pytest.raises(SystemExit, match="not the mix of"):
        study.study(images, take, SNR + 6, ["ds"], truth=True)


def test_the_directions_are_the_scenes(made) -> None:
    images, take = made
    im = study.Images.open(images, SNR)
    angles = study.cone_angles(im)
    t = Take.open(str(take))
    truth = t.read_table(t.manifest.streams.truth.aoi)
    stamps = (np.asarray(truth["stamp_ns"]) - t.manifest.time_base_ns) * 16000 // 10**9
    speech = np.zeros(len(stamps), bool)
    for a, b in im.intervals:
        speech |= (stamps >= a) & (stamps < b)
    # the target 15 cm below the array: its cone angle is within a degree of its horizontal AOI
    assert angles["target"] == pytest.approx(float(np.mean(np.abs(np.asarray(truth["aoi_deg"])[speech]))), abs=1.0)
    if im.scene.head_servo:  # the servo turns the array toward the target
        fixed = float(np.mean(np.abs(np.asarray(truth["head_fixed_aoi_deg"])[speech])))
        assert angles["target"] < 0.8 * fixed
    else:  # the robot's body below and behind the array, which moves with it: straight at the MRA's plane
        assert angles["robot"] == pytest.approx(0.0, abs=1e-6)


def test_the_kept_beams_differ_by_the_robots_beam(made, tmp_path: Path) -> None:
    images, take = made
    study.study(images, take, SNR, ["ds-aoi"], truth=True, keep=tmp_path / "beams")
    cond = study.Images.open(images, SNR).state["request"]["condition"]
    whole, _ = sf.read(tmp_path / "beams" / f"{cond}-ds-aoi.wav")
    without, _ = sf.read(tmp_path / "beams" / f"{cond}-ds-aoi-without-robot.wav")
    im, t = study.Images.open(images, SNR), Take.open(str(take))
    with study.audio_writer(tmp_path / "robot.wav", 16000, im.n_ch, "FLOAT") as handle:
        for block in im.part("robot"):
            handle.write(block.T)
    robot, _ = sf.read(study.beam_of("ds-aoi", tmp_path / "robot.wav", t, study.steering(t, truth=True),
                                     tmp_path / "robot-beam.wav"))
    # the take's audio is int16: its beam is the parts' beams to within the rounding
    assert np.max(np.abs(whole - without - robot)) < 1e-4 < 1e-2 < np.max(np.abs(robot))
