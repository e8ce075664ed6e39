"""Render once, mix at every SNR: vbeam simulate --images / --mix-from make the direct run's bytes."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from vbcli.cli import cli
from vbcli.sim.run import IMAGES_FILES, mix_images, render_images, simulate
from vbcli.sim.scene import CONDITIONS, PRESETS, Scene
from vbcli.take import TRUTH_FILES, from_dict

from .conftest import tiny_request
from .test_sim_run import read_bag


def same_outputs(a: Path, b: Path) -> None:
    assert a.read_bytes() == b.read_bytes()
    for name in TRUTH_FILES.values():
        ta, tb = (p.with_suffix(".truth") / name for p in (a, b))
        assert ta.read_bytes() == tb.read_bytes(), name


def test_scene_round_trips_through_json() -> None:
    scene = replace(CONDITIONS["VbST-2"].apply(replace(Scene(), **PRESETS["sample"].overrides)),  # type: ignore[arg-type]
                    fps=7.5, room_m=(7.0, 5.5, 2.8))
    assert from_dict(Scene, json.loads(json.dumps(scene.to_dict()))) == scene
    assert from_dict(Scene, json.loads(json.dumps(asdict(scene)))) == scene


@pytest.mark.parametrize("condition", ["NST-2", "VbST-1"])
def test_mixes_are_the_direct_runs_bytes_at_every_snr(tmp_path: Path, condition: str) -> None:
    req = replace(tiny_request(tmp_path / "unused.bag", seed=5), condition=condition)
    images = render_images(req, tmp_path / "images")
    assert sorted(p.name for p in images.iterdir()) == sorted(IMAGES_FILES.values())
    for snr in (5.0, 20.0):
        direct = simulate(replace(req, output=tmp_path / f"direct{snr:g}.bag", scene=replace(req.scene, snr_db=snr)))
        mixed = mix_images(images, snr, tmp_path / f"mixed{snr:g}.bag")
        same_outputs(direct.bag, mixed.bag)
        assert mixed.snr_db == pytest.approx(snr)
        assert mixed.mean_abs_aoi_deg == direct.mean_abs_aoi_deg and mixed.frames == direct.frames


def test_the_mix_is_linear_in_the_noise(tmp_path: Path) -> None:
    """Bag audio - clean speech image = robot noise + noise_gain(SNR) x the stored noise image."""
    req = tiny_request(tmp_path / "unused.bag", seed=6)
    images = render_images(req, tmp_path / "images")
    state = json.loads((images / IMAGES_FILES["state"]).read_text())
    n_ch, ref, n = state["n_channels"], state["reference"], state["n_total"]
    spill = np.fromfile(images / IMAGES_FILES["audio"], np.float32).reshape(-1, 3 * n_ch + 2)[:n]
    residual, gains = {}, {}
    for snr in (0.0, 12.0):
        res = mix_images(images, snr, tmp_path / f"m{snr:g}.bag")
        _, audio = read_bag(res.bag)
        clean, _ = sf.read(res.truth_dir / "clean.wav")
        residual[snr], gains[snr] = audio[ref] - clean, res.noise_gain
    assert gains[0.0] / gains[12.0] == pytest.approx(10 ** (12 / 20))  # the gain is what sets the SNR
    expected = (gains[0.0] - gains[12.0]) * spill[:, n_ch + ref].astype(float)
    assert np.max(np.abs(expected)) > 100 / 32768  # far above the quantisation below
    np.testing.assert_allclose(residual[0.0] - residual[12.0], expected, atol=2.1 / 32768)


def test_cli_images_and_mix_on_the_sample_preset(tmp_path: Path) -> None:
    run = CliRunner().invoke
    direct, mixed, images = tmp_path / "direct.bag", tmp_path / "mixed.bag", tmp_path / "img"
    res = run(cli, ["simulate", "-q", "--preset", "sample", "--seed", "1", "--snr", "15", "-o", str(direct)])
    assert res.exit_code == 0, res.output
    res = run(cli, ["simulate", "-q", "--preset", "sample", "--seed", "1", "--images", str(images)])
    assert res.exit_code == 0, res.output
    res = run(cli, ["simulate", "-q", "--mix-from", str(images), "--snr", "15", "-o", str(mixed)])
    assert res.exit_code == 0, res.output
    assert "SNR 15.00 dB" in res.output
    same_outputs(direct, mixed)
    # the scene is the images': options that would change it are refused, naming them
    res = run(cli, ["simulate", "--mix-from", str(images), "--snr", "5", "--seed", "2", "--rt60", "0.4",
                    "-o", str(tmp_path / "x.bag")])
    assert res.exit_code == 2 and "--seed, --rt60 do not apply" in res.output
    res = run(cli, ["simulate", "--mix-from", str(images), "-o", str(tmp_path / "x.bag")])
    assert res.exit_code == 2 and "needs --snr" in res.output
    res = run(cli, ["simulate", "--preset", "sample", "--images", str(images), "--snr", "5"])
    assert res.exit_code == 2 and "--snr, -o and --train do not apply" in res.output
    res = run(cli, ["simulate", "--preset", "sample", "--images", str(images)])
    assert res.exit_code == 1 and "exists" in res.output
    # damaged images: named, nothing written
    (images / IMAGES_FILES["audio"]).write_bytes((images / IMAGES_FILES["audio"]).read_bytes()[:-56])
    res = run(cli, ["simulate", "--mix-from", str(images), "--snr", "5", "-o", str(tmp_path / "y.bag")])
    assert res.exit_code == 1 and "audio.f32" in res.output and "truncated" in res.output
    (images / IMAGES_FILES["state"]).unlink()
    res = run(cli, ["simulate", "--mix-from", str(images), "--snr", "5", "-o", str(tmp_path / "y.bag")])
    assert res.exit_code == 1 and "not a vbeam images directory (no images.json)" in res.output
    assert not (tmp_path / "y.bag").exists() and not (tmp_path / "y.truth").exists()
