"""The graph of ``vbeam batch --reproduce`` is the Makefile's: the same command lines (``make -n``),
dependencies that cover every file a step reads, and the Makefile's defaults."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vbcli.batch.graph import (
    KINDS,
    REPORT_FILES,
    REPRODUCE_DEFAULTS,
    archive,
    check_graph,
    reproduction,
)
from vbcli.errors import UsageError

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


def make_commands(*args: str) -> list[list[str]]:
    """The vbeam command lines ``make -n -B`` would run, as token lists."""
    out = subprocess.run(["make", "-n", "-B", "reproduce", "VBEAM=vbeam", "METHODS=ds", *args], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    lines = out.replace("\\\n", " ").splitlines()
    return sorted(shlex.split(line) for line in lines if line.startswith("vbeam "))


@pytest.mark.parametrize(("recogniser", "model_steps"), [("adapted", 3), ("tasklm", 1), ("bundled", 0)])
def test_the_reproduction_runs_the_makefiles_command_lines(recogniser, model_steps):
    steps = reproduction("results", utts=2, snrs=[5, 15], conditions=["NST-1", "VbST-2"],
                         methods=REPRODUCE_DEFAULTS["methods"], seed=3, baseline="beamformit", score_jobs=2,
                         recogniser=recogniser, train_utts=7, train_seed=4, adapt_jobs=2)
    ours = sorted(shlex.split(s.shell(["vbeam"])) for s in steps)
    theirs = make_commands("RESULTS=results", "UTTS=2", "SNRS=5 15", "CONDITIONS=NST-1 VbST-2", "SEED=3",
                           "SCORE_JOBS=2", f"RECOGNISER={recogniser}", "TRAIN_UTTS=7", "TRAIN_SEED=4",
                           "ADAPT_JOBS=2")
    # the model, an images step per condition, per SNR and condition mix, extract, track, 10 beams and
    # their scores, eval, tracking; a report per SNR, the pooled report, curves, 2 concats, summary
    assert len(ours) == model_steps + 2 + 2 * 2 * (3 + 2 * 10 + 2) + 2 + 1 + 1 + 2 + 1
    assert ours == theirs


def test_fewer_methods_and_another_baseline_are_the_makefiles_too():
    steps = reproduction("r", utts=1, snrs=[10], conditions=["NST-2"], methods=["ds", "ds-aoi+pf", "ds-aoi"], seed=1,
                         baseline="ds", recogniser="bundled")
    assert sorted(shlex.split(s.shell(["vbeam"])) for s in steps) == make_commands(
        "RESULTS=r", "UTTS=1", "SNRS=10", "CONDITIONS=NST-2", "REPRO_METHODS=ds ds-aoi+pf ds-aoi", "BASELINE=ds",
        "RECOGNISER=bundled")


def test_the_training_seed_is_the_simulations_unless_given():
    steps = {s.key: s for s in reproduction("r", utts=1, snrs=[10], conditions=["NST-2"], methods=["ds"], seed=5,
                                            baseline="ds", train_utts=3)}
    assert steps["train"].argv == ("simulate", "-q", "--train", "--utterances", "3", "--seed", "5", "-o", "r/model/train",
                                   "--overwrite")
    assert [shlex.split(s.shell(["vbeam"])) for s in steps.values() if s.kind == "train"] == [
        c for c in make_commands("RESULTS=r", "UTTS=1", "SNRS=10", "CONDITIONS=NST-2", "REPRO_METHODS=ds",
                                 "BASELINE=ds", "SEED=5", "TRAIN_UTTS=3") if "--train" in c]


def _ancestors(steps, key, by_key):
    seen, todo = set(), [key]
    while todo:
        for dep in by_key[todo.pop()].deps:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


@pytest.mark.parametrize("graph", ["reproduction", "archive", "archive without truth"])
def test_every_file_a_step_reads_is_made_by_a_step_it_waits_for(graph):
    if graph == "reproduction":
        steps = reproduction("res", utts=2, snrs=[5, 20], conditions=["NST-1", "VbST-1"],
                             methods=REPRODUCE_DEFAULTS["methods"], seed=1, baseline="beamformit")
    else:
        steps = archive(["in/a.bag", "in/b.bag"], ["in/a_refs", "in/b_refs"], "out", methods=["ds", "ds-aoi"],
                        baseline="ds", truths=["in/a.truth", "in/b.truth"] if graph == "archive" else [])
    check_graph(steps)
    by_key = {s.key: s for s in steps}
    maker = {out: s.key for s in steps for out in s.outputs}
    positions = {s.key: i for i, s in enumerate(steps)}
    checked = 0
    for step in steps:
        assert all(positions[d] < positions[step.key] for d in step.deps)  # listed after what it needs
        ancestors = _ancestors(steps, step.key, by_key)
        for name in step.inputs:
            made = maker.get(name) or next((k for out, k in maker.items() if name.startswith(out + "/")), None)
            if made is not None:
                assert made in ancestors, (step.key, name)
                checked += 1
    assert checked > len(steps) // 2


def test_aoi_methods_wait_for_the_tracker_and_the_others_do_not():
    steps = {s.key: s for s in reproduction("r", utts=1, snrs=[5], conditions=["NST-1"],
                                            methods=["ds", "ds-aoi", "ds-aoi+pf", "ds+pf"], seed=1, baseline="ds")}
    assert steps["beamform:snr5/NST-1:ds-aoi"].deps == ("extract:snr5/NST-1", "track:snr5/NST-1")
    assert steps["beamform:snr5/NST-1:ds-aoi+pf"].deps == ("extract:snr5/NST-1", "track:snr5/NST-1")
    assert steps["beamform:snr5/NST-1:ds"].deps == ("extract:snr5/NST-1",)
    assert steps["beamform:snr5/NST-1:ds+pf"].deps == ("extract:snr5/NST-1",)
    assert steps["beamform:snr5/NST-1:ds-aoi"].inputs == ("r/snr5/NST-1/audio.wav", "r/snr5/NST-1/aoi.csv")
    pf = steps["beamform:snr5/NST-1:ds-aoi+pf"]
    assert pf.argv == ("beamform", "-q", "r/snr5/NST-1", "--method", "ds-aoi", "--postfilter", "--overwrite")
    assert pf.outputs == ("r/snr5/NST-1/beams/ds-aoi+pf.wav",) and pf.manifest == (("beams", "ds-aoi+pf"),)
    assert set(steps["report:snr5"].deps) == {f"score:snr5/NST-1:{m}" for m in ("ds", "ds-aoi", "ds-aoi+pf", "ds+pf")}


def test_every_score_waits_for_the_recogniser_and_the_pooled_report_for_every_score():
    steps = {s.key: s for s in reproduction("r", utts=1, snrs=[5, 10], conditions=["NST-1", "VbST-1"],
                                            methods=["ds", "ds-aoi"], seed=1, baseline="ds")}
    scores = [s for s in steps.values() if s.kind == "score"]
    assert len(scores) == 8
    for score in scores:
        assert score.deps[1:] == ("adapt", "lm")
        assert score.inputs[1:] == ("r/model/map/manifest.json", "r/model/task.lm.bin")
    assert steps["adapt"].deps == ("train",) and steps["adapt"].inputs == ("r/model/train",)
    assert steps["mix:snr10/VbST-1"].deps == ("images:VbST-1",)
    assert steps["mix:snr10/VbST-1"].inputs == ("r/images/VbST-1",)
    pooled = steps["report:pooled"]
    assert set(pooled.deps) == {s.key for s in scores}
    assert pooled.argv[2:6] == ("r/snr5/NST-1", "r/snr5/VbST-1", "r/snr10/NST-1", "r/snr10/VbST-1")
    assert "report:pooled" in steps["summary"].deps and "r/pooled/pooled.csv" in steps["summary"].inputs
    tasklm = {s.key: s for s in reproduction("r", utts=1, snrs=[5], conditions=["NST-1"], methods=["ds"], seed=1,
                                             baseline="ds", recogniser="tasklm")}
    assert tasklm["score:snr5/NST-1:ds"].deps == ("beamform:snr5/NST-1:ds", "lm")
    assert "train" not in tasklm and "adapt" not in tasklm


def test_the_report_files_are_vbeam_reports():
    from vbcli.asr.report import REPORT_FILES as WRITTEN

    assert set(REPORT_FILES) == set(WRITTEN)


def test_the_defaults_are_the_makefiles():
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    value = {m[1]: m[2].split() for m in re.finditer(r"^(\w+) \?= ?(.*)$", text, re.M)}
    assert int(value["UTTS"][0]) == REPRODUCE_DEFAULTS["utts"]
    assert tuple(int(s) for s in value["SNRS"]) == REPRODUCE_DEFAULTS["snrs"]
    assert tuple(value["CONDITIONS"]) == REPRODUCE_DEFAULTS["conditions"]
    assert tuple(value["REPRO_METHODS"]) == REPRODUCE_DEFAULTS["methods"]
    assert int(value["SEED"][0]) == REPRODUCE_DEFAULTS["seed"]
    assert value["BASELINE"] == [REPRODUCE_DEFAULTS["baseline"]]
    assert int(value["SCORE_JOBS"][0]) == REPRODUCE_DEFAULTS["score_jobs"]
    assert value["RECOGNISER"] == [REPRODUCE_DEFAULTS["recogniser"]]
    assert int(value["TRAIN_UTTS"][0]) == REPRODUCE_DEFAULTS["train_utts"]
    assert value["TRAIN_SEED"] == ["$(SEED)"]  # reproduction(train_seed=None) is the seed
    assert int(value["ADAPT_JOBS"][0]) == REPRODUCE_DEFAULTS["adapt_jobs"]


def test_every_kind_is_used():
    steps = reproduction("r", utts=1, snrs=[5], conditions=["NST-1"], methods=["ds"], seed=1, baseline="ds")
    steps += archive(["a.bag"], ["a_refs"], "o", methods=["ds"], baseline="ds", truths=["a.truth"])
    assert {s.kind for s in steps} == set(KINDS)


def test_an_archive_without_truth_still_tracks_and_summarises():
    steps = archive(["x/a.bag", "y/b.bag"], ["ra", "rb"], "o", methods=["ds"], baseline="ds", recogniser="bundled")
    assert [s.key for s in steps] == ["extract:a", "track:a", "beamform:a:ds", "score:a:ds", "tracking:a",
                                      "extract:b", "track:b", "beamform:b:ds", "score:b:ds", "tracking:b", "report",
                                      "concat:tracking", "summary"]
    by_key = {s.key: s for s in steps}
    assert by_key["extract:a"].argv == ("extract", "-q", "x/a.bag", "--refs", "ra", "-o", "o/a", "--overwrite")
    assert by_key["score:a:ds"].argv == ("score", "-q", "o/a", "--beam", "ds", "--overwrite", "-j", "1")
    assert by_key["report"].argv == ("report", "-q", "o/a", "o/b", "--baseline", "ds", "-o", "o/report", "--overwrite")
    # the tracked |AOI| is a result without truth too (vbeam experiment aoi leaves the truth's columns n/a)
    assert by_key["tracking:b"].argv == ("experiment", "aoi", "o/b", "-o", "o/tracking/b.csv", "--overwrite")
    assert by_key["summary"].argv == ("experiment", "summary", "o/report/report.csv", "--tracking", "o/tracking.csv",
                                      "--baseline", "ds", "-o", "o/summary.md", "--overwrite")
    assert set(by_key["summary"].deps) == {"report", "concat:tracking"}


def test_an_archive_scores_with_the_recogniser_it_trains_first():
    steps = {s.key: s for s in archive(["x/a.bag"], ["ra"], "o", methods=["ds+pf"], baseline="ds+pf",
                                       train_utts=5, train_seed=2, adapt_jobs=3)}
    assert list(steps)[:3] == ["train", "adapt", "lm"]
    assert steps["train"].argv == ("simulate", "-q", "--train", "--utterances", "5", "--seed", "2", "-o",
                                   "o/model/train", "--overwrite")
    assert steps["adapt"].argv == ("adapt", "-q", "o/model/train", "-o", "o/model/map", "--jobs", "3", "--overwrite")
    assert steps["score:a:ds+pf"].argv == ("score", "-q", "o/a", "--beam", "ds+pf", "--hmm", "o/model/map", "--lm",
                                          "o/model/task.lm.bin", "--overwrite", "-j", "1")
    assert steps["score:a:ds+pf"].deps == ("beamform:a:ds+pf", "adapt", "lm")
    assert steps["beamform:a:ds+pf"].argv == ("beamform", "-q", "o/a", "--method", "ds", "--postfilter",
                                             "--overwrite")


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"refs": ["ra"]}, "one reference"),
    ({"bags": ["a.bag", "x/a.bag"], "refs": ["r", "s"]}, "bag given twice: a"),
    ({"baseline": "mvdr-aoi"}, "baseline 'mvdr-aoi' is not one of the methods"),
    ({"truths": ["t"]}, "every bag or none"),
    ({"bags": ["a.bag", "x/model.bag"]}, "bag named 'model' would be written over OUT/model"),
    ({"bags": ["a.bag", "summary.md.bag"]}, "bag named 'summary.md' would be written over OUT/summary.md"),
    ({"recogniser": "kaldi"}, "unknown recogniser 'kaldi'"),
])
def test_archive_refuses_what_cannot_work(kwargs, message):
    args = {"bags": ["a.bag", "b.bag"], "refs": ["ra", "rb"], "out": "o", "methods": ["ds"], "baseline": "ds",
            **kwargs}
    with pytest.raises(UsageError, match=message):
        archive(**args)


def batch_line(*args: str) -> list[str]:
    """The one ``vbeam batch`` command line ``make -n reproduce ARGS`` runs (with SCHEDULER or BATCH_WORKERS)."""
    out = subprocess.run(["make", "-n", "reproduce", "VBEAM=vbeam", "METHODS=ds", *args], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    batch = [shlex.split(line) for line in out.splitlines() if line.startswith("vbeam batch")]
    assert len(batch) == 1, out
    return batch[0]


def dry_run(batch: list[str]) -> list[list[str]]:
    """What ``vbeam batch ... --dry-run`` prints, as sorted token lists starting with ``vbeam``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    dry = subprocess.run([sys.executable, "-m", "vbcli", *batch[1:], "--dry-run"], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True).stdout
    prefix = len(shlex.split(shlex.join([sys.executable, "-m", "vbcli"])))
    return sorted(["vbeam", *shlex.split(line)[prefix:]] for line in dry.splitlines())


def test_make_reproduce_with_a_scheduler_runs_the_same_graph_through_vbeam_batch():
    args = ["RESULTS=res", "UTTS=3", "SNRS=5 20", "CONDITIONS=VbST-1 NST-2",
            "REPRO_METHODS=ds beamformit ds-aoi mvdr-aoi+pf", "SEED=7", "SCORE_JOBS=2", "TRAIN_UTTS=6",
            "ADAPT_JOBS=2"]
    batch = batch_line("SCHEDULER=tcp://10.0.0.1:8786", *args)
    assert batch[-2:] == ["--scheduler", "tcp://10.0.0.1:8786"]
    assert dry_run(batch) == make_commands(*args)


@pytest.fixture
def bags(tmp_path: Path) -> list[str]:
    """Two bags in different folders (make -n needs the files: they are the takes' prerequisites)."""
    paths = [tmp_path / "x" / "a.bag", tmp_path / "y" / "b.bag"]
    for path in paths:
        path.parent.mkdir()
        path.touch()
    return [str(p) for p in paths]


BAG_METHODS = ["ds", "ds-aoi", "mvdr-aoi+pf", "beamformit+pf"]


@pytest.mark.parametrize("truths", [[], ["t/a.truth", "t/b.truth"]])
@pytest.mark.parametrize(("recogniser", "model_steps"), [("adapted", 3), ("tasklm", 1), ("bundled", 0)])
def test_an_archive_runs_the_makefiles_bags_command_lines(bags, truths, recogniser, model_steps):
    steps = archive(bags, ["ra", "rb.stm"], "res", methods=BAG_METHODS, baseline="beamformit+pf", truths=truths,
                    score_jobs=2, recogniser=recogniser, train_utts=5, train_seed=3, adapt_jobs=2)
    ours = sorted(shlex.split(s.shell(["vbeam"])) for s in steps)
    theirs = make_commands("RESULTS=res", f"BAGS={' '.join(bags)}", "REFS=ra rb.stm", f"TRUTHS={' '.join(truths)}",
                           f"REPRO_METHODS={' '.join(BAG_METHODS)}", "BASELINE=beamformit+pf", "SCORE_JOBS=2",
                           f"RECOGNISER={recogniser}", "TRAIN_UTTS=5", "TRAIN_SEED=3", "ADAPT_JOBS=2")
    # the model; per bag extract, track, 4 beams and their scores, tracking; the report, concat, summary
    assert len(ours) == model_steps + 2 * (2 + 2 * 4 + 1) + 3
    assert ours == theirs
    extracts = [c for c in ours if c[1] == "extract"]
    assert extracts[1] == ["vbeam", "extract", "-q", bags[1], "--refs", "rb.stm",
                           *(["--truth", truths[1]] if truths else []), "-o", "res/b", "--overwrite"]
    assert ["vbeam", "experiment", "aoi", "res/a", "-o", "res/tracking/a.csv", "--overwrite"] in ours


@pytest.mark.parametrize("workers", [["SCHEDULER=tcp://10.0.0.1:8786"], ["BATCH_WORKERS=3"]])
@pytest.mark.parametrize("truths", [[], ["t/a.truth", "t/b.truth"]])
def test_make_reproduce_of_bags_on_dask_runs_the_same_graph_through_vbeam_batch(bags, truths, workers):
    args = ["RESULTS=res", f"BAGS={' '.join(bags)}", "REFS=ra rb", f"TRUTHS={' '.join(truths)}",
            "REPRO_METHODS=ds ds-aoi+pf", "BASELINE=ds", "SCORE_JOBS=2", "RECOGNISER=tasklm", "TRAIN_UTTS=6",
            "TRAIN_SEED=2", "ADAPT_JOBS=2"]
    batch = batch_line(*workers, *args)
    assert batch[:5] == ["vbeam", "batch", *bags, "--refs"]
    assert batch[-2:] == (["--scheduler", "tcp://10.0.0.1:8786"] if "SCHEDULER" in workers[0] else ["--workers", "3"])
    assert dry_run(batch) == make_commands(*args)


def test_a_bags_run_defaults_to_its_own_results_folder(bags):
    batch = batch_line("BATCH_WORKERS=1", f"BAGS={' '.join(bags)}", "REFS=ra rb", "REPRO_METHODS=ds", "BASELINE=ds")
    assert batch[batch.index("-o") + 1] == "results/user"  # a simulated run's summary.md is never replaced
    assert batch_line("BATCH_WORKERS=1", "REPRO_METHODS=ds", "BASELINE=ds")[3:5] == ["-o", "results"]


@pytest.mark.parametrize(("names", "extra", "message"), [
    (["x/a", "model"], {}, "a bag named 'model' would be written over res/model (the run's own output)"),
    (["report", "x/a"], {}, "a bag named 'report' would be written over res/report"),
    (["x/a", "logs"], {}, "a bag named 'logs' would be written over res/logs"),
    (["tracking", "x/a"], {}, "a bag named 'tracking' would be written over res/tracking"),
    (["x/a", "tracking.csv"], {}, "a bag named 'tracking.csv' would be written over res/tracking.csv"),
    (["x/a", "a"], {}, "two bags are named 'a' (a take is named after its bag)"),
    (["x/a", "y/b"], {"TRUTHS": "ta"}, "ground truth (TRUTHS=...) for every bag or none: 2 bags, 1 truths"),
    (["x/a", "y/b"], {"BASELINE": "beamformit"}, "BASELINE=beamformit is not one of REPRO_METHODS (ds)"),
    ([], {"BASELINE": "mvdr-aoi"}, "BASELINE=mvdr-aoi is not one of REPRO_METHODS (ds)"),  # simulated too
])
def test_make_reproduce_refuses_what_vbeam_batch_refuses(tmp_path, names, extra, message):
    variables = {"RESULTS": "res", "REPRO_METHODS": "ds", "BASELINE": "ds",
                 "BAGS": " ".join(f"{tmp_path}/{n}.bag" for n in names),
                 "REFS": " ".join(f"r{i}" for i in range(len(names))), **extra}
    proc = subprocess.run(["make", "-n", "reproduce", "VBEAM=vbeam", "METHODS=ds",
                           *(f"{k}={v}" for k, v in variables.items())], cwd=ROOT, capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert "vbeam" not in proc.stdout  # refused before any rule runs
