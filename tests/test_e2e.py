"""End to end: the demo pipeline on the sample bag, through the command line (as `make demo`).

simulate -> extract -> track -> beamform (every method of the registry) ->
score (two methods, real pocketsphinx decoding) -> report, then `vbeam
validate` on the take.  The bag and the take are made once per session.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.take import Take

ROOT = Path(__file__).resolve().parents[1]
SCORED = ("ref", "ds-aoi")


def vbeam(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-m", "vbcli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"vbeam {' '.join(args)} exited {proc.returncode}:\n{proc.stderr}"
    return proc


@pytest.fixture(scope="session")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sample bag through every step; returns the working directory."""
    work = tmp_path_factory.mktemp("e2e")
    vbeam("simulate", "-q", "--preset", "sample", "--seed", "1", "-o", "sample.bag", cwd=work)
    vbeam("extract", "-q", "sample.bag", "-o", "take", cwd=work)
    vbeam("track", "-q", "take", cwd=work)
    for method in BEAMFORMERS:
        vbeam("beamform", "-q", "take", "--method", method, cwd=work)
    for method in SCORED:
        vbeam("score", "-q", "take", "--beam", method, cwd=work)
    return work


def test_every_step_leaves_its_outputs(demo: Path) -> None:
    assert (demo / "sample.bag").stat().st_size > 1_000_000
    assert (demo / "sample.truth" / "clean.wav").is_file()
    take = Take.open(demo / "take")
    s = take.manifest.streams
    assert s.audio is not None and s.audio.channels == 4 and s.audio.duration_s > 15
    assert s.frames is not None and s.frames.count > 100
    assert s.references is not None and s.references.utterances == 4
    assert s.aoi is not None and (demo / "take" / "aoi.csv").is_file()
    aoi = take.read_table(s.aoi)
    assert len(aoi["stamp_ns"]) == s.frames.count
    assert set(s.beams) == set(BEAMFORMERS)
    for name, beam in s.beams.items():
        assert (demo / "take" / beam.audio.path).is_file(), name
        assert beam.samples == s.audio.samples, name
    assert set(s.scores) == set(SCORED)
    commands = [p.command for p in take.manifest.provenance]
    assert commands[0] == "extract" and "track" in commands and "beamform" in commands and "score" in commands


def test_validate_passes_on_the_take(demo: Path) -> None:
    proc = vbeam("validate", "take", cwd=demo)  # exit 0: no problem found
    assert (proc.stdout + proc.stderr).strip() == "take: ok"


def test_wer_is_a_finite_number_from_real_decoding(demo: Path) -> None:
    words_heard = 0
    for method in SCORED:
        doc = json.loads((demo / "take" / "scores" / f"{method}.json").read_text())
        assert doc["decoder"]["name"] == "pocketsphinx"
        totals = doc["totals"]
        wer = totals["wer_percent"]
        assert math.isfinite(wer) and 0 <= wer <= 200, (method, wer)
        assert totals["utterances"] == 4 and totals["words"] > 20
        assert totals["cor"] + totals["sub"] + totals["del"] == totals["words"]
        assert wer == pytest.approx(100 * (totals["sub"] + totals["del"] + totals["ins"]) / totals["words"])
        assert len(doc["utterances"]) == 4
        words_heard += sum(len(u["hyp"].split()) for u in doc["utterances"])
    assert words_heard > 0, "the decoder produced no words at all"


def test_tracking_finds_the_target(demo: Path) -> None:
    proc = vbeam("experiment", "aoi", "take", cwd=demo)
    rows = proc.stdout.splitlines()
    header, values = rows[0].split(","), rows[1].split(",")
    row = dict(zip(header, values, strict=True))
    assert float(row["detection_rate"]) > 0.8
    assert float(row["error_mean_abs_deg"]) < 3.0
    assert abs(float(row["true_mean_abs_aoi_deg"]) - 15.2) < 1.0


def test_report_table(demo: Path) -> None:
    proc = vbeam("report", "take", "--baseline", "ref", cwd=demo)
    assert "| `ref` |" in proc.stdout and "| `ds-aoi` |" in proc.stdout


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_demo_plans_every_method(tmp_path: Path) -> None:
    """`make -n demo` beamforms and scores every method of the registry."""
    proc = subprocess.run(["make", "-n", "-C", str(ROOT), "demo", f"DEMO={tmp_path / 'demo'}",
                           f"VBEAM={sys.executable} -m vbcli"], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    for method in BEAMFORMERS:
        assert f"beamform -q {tmp_path / 'demo' / 'NST-1'} --method {method} " in proc.stdout, method
        assert f"score -q {tmp_path / 'demo' / 'NST-1'} --beam {method} " in proc.stdout, method


def _make_n(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", "-n", "-C", str(ROOT), *args, f"VBEAM={sys.executable} -m vbcli"],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_recognisers_plans_the_grid_and_leaves_each_voice_out(tmp_path: Path) -> None:
    """`make -n recognisers`: every recogniser decodes the baseline beam of each take and the clean image,
    map-lovo+lm and mllr-lovo+lm each voice with the model adapted without it, merged into one score; the
    pairs pooled."""
    r = tmp_path / "r"
    proc = _make_n("recognisers", f"RESULTS={r}", "SNRS=5 20", "CONDITIONS=NST-1 VbST-1")
    assert proc.returncode == 0, proc.stderr
    out = " ".join(proc.stdout.split())
    assert f"adapt -q {r}/model/train --method mllr -o {r}/model/mllr " in out
    for cell in ("snr5/NST-1", "snr20/VbST-1"):
        beam = f"{r}/{cell}/beams/beamformit.wav --refs {r}/{cell}/refs"
        assert f"{beam} --lm {r}/model/task.lm.bin --system bundled+lm " in out
        assert f"{beam} --hmm {r}/model/mllr --lm {r}/model/task.lm.bin --system mllr+lm " in out
        assert f"{beam} --hmm {r}/model/map --lm {r}/model/task.lm.bin --system map+lm " in out
        parts = f"{r}/recognisers/{cell}/parts/map-lovo+lm"
        for voice in ("awb", "kal16", "rms", "slt"):
            assert f"--exclude-speaker {voice} -o {r}/model/map-without-{voice} " in out
            assert (f"{beam} --speaker {voice} --hmm {r}/model/map-without-{voice} --lm {r}/model/task.lm.bin "
                    f"--system map-lovo+lm --condition {cell.split('/')[1]} --trn {parts}/{voice} ") in out
        assert f"{beam} --decoder hyp --hyp {parts}/hyp.trn --system map-lovo+lm " in out
        for voice in ("awb", "slt"):  # MLLR left one voice out, the same way
            assert f"--method mllr --exclude-speaker {voice} -o {r}/model/mllr-without-{voice} " in out
            assert (f"{beam} --speaker {voice} --hmm {r}/model/mllr-without-{voice} --lm {r}/model/task.lm.bin "
                    f"--system mllr-lovo+lm ") in out
    clean = f"{r}/snr5/VbST-1/truth/clean.wav --refs {r}/snr5/VbST-1/refs"
    assert f"{clean} --hmm {r}/model/map --lm {r}/model/task.lm.bin --system map+lm --condition VbST-1 " in out
    assert "snr20/VbST-1/truth/clean.wav" not in out  # one clean image per condition
    assert ("--baseline bundled+lm --pair bundled+lm:mllr+lm --pair bundled+lm:map+lm --pair mllr+lm:map+lm "
            f"--pair map+lm:map-lovo+lm --pair mllr+lm:mllr-lovo+lm --pair map-lovo+lm:mllr-lovo+lm "
            f"--pair bundled+lm:mllr-lovo+lm -o {r}/recognisers/report-beam ") in out
    assert f"experiment voices -q {r}/recognisers/snr5/NST-1/scores/bundled+lm.json" in out
    proc = _make_n("recognisers", f"RESULTS={r}", "RECOGNISERS=bundled map", "REC_SNRS=",
                   "CONDITIONS=NST-1 NST-2 VbST-2 VbST-1")
    assert proc.returncode == 0, proc.stderr
    out = " ".join(proc.stdout.split())
    assert f"{r}/snr5/NST-1/truth/clean.wav --refs {r}/snr5/NST-1/refs --system bundled " in out
    assert f"{r}/snr5/VbST-2/truth/clean.wav --refs {r}/snr5/VbST-2/refs --system bundled " in out
    # a head mode's conditions share their speech image: one clean cell each
    assert "NST-2/truth/clean.wav" not in out and "VbST-1/truth/clean.wav" not in out
    assert f"--refs {r}/snr5/NST-1/refs --hmm {r}/model/map --system map " in out
    assert "beams/beamformit.wav --refs" not in out and "report-beam" not in out
    assert "--baseline bundled --pair bundled:map -o" in out and "mllr" not in out
    proc = subprocess.run(["make", "-C", str(ROOT), "recognisers", f"BAGS={tmp_path}/a.bag", f"REFS={tmp_path}/a"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "needs a simulated run's clean images" in proc.stderr
