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

from vbcli.batch.graph import KINDS, REPRODUCE_DEFAULTS, archive, check_graph, reproduction
from vbcli.errors import UsageError

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


def make_commands(*args: str) -> list[list[str]]:
    """The vbeam command lines ``make -n -B`` would run, as token lists."""
    out = subprocess.run(["make", "-n", "-B", "reproduce", "VBEAM=vbeam", "METHODS=ds", *args], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    lines = out.replace("\\\n", " ").splitlines()
    return sorted(shlex.split(line) for line in lines if line.startswith("vbeam "))


def test_the_reproduction_runs_the_makefiles_command_lines():
    steps = reproduction("results", utts=2, snrs=[5, 15], conditions=["NST-1", "VbST-2"],
                         methods=REPRODUCE_DEFAULTS["methods"], seed=3, baseline="beamformit", score_jobs=2)
    ours = sorted(shlex.split(s.shell(["vbeam"])) for s in steps)
    theirs = make_commands("RESULTS=results", "UTTS=2", "SNRS=5 15", "CONDITIONS=NST-1 VbST-2", "SEED=3",
                           "SCORE_JOBS=2")
    assert len(ours) == 2 * 2 * (2 + 1 + 2 * 6 + 2) + 2 + 1 + 2 + 1
    assert ours == theirs


def test_fewer_methods_and_another_baseline_are_the_makefiles_too():
    steps = reproduction("r", utts=1, snrs=[10], conditions=["NST-2"], methods=["ds", "ds-aoi"], seed=1,
                         baseline="ds")
    assert sorted(shlex.split(s.shell(["vbeam"])) for s in steps) == make_commands(
        "RESULTS=r", "UTTS=1", "SNRS=10", "CONDITIONS=NST-2", "REPRO_METHODS=ds ds-aoi", "BASELINE=ds")


def _ancestors(steps, key, by_key):
    seen, todo = set(), [key]
    while todo:
        for dep in by_key[todo.pop()].deps:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


@pytest.mark.parametrize("graph", ["reproduction", "archive"])
def test_every_file_a_step_reads_is_made_by_a_step_it_waits_for(graph):
    if graph == "reproduction":
        steps = reproduction("res", utts=2, snrs=[5, 20], conditions=["NST-1", "VbST-1"],
                             methods=REPRODUCE_DEFAULTS["methods"], seed=1, baseline="beamformit")
    else:
        steps = archive(["in/a.bag", "in/b.bag"], ["in/a_refs", "in/b_refs"], "out", methods=["ds", "ds-aoi"],
                        baseline="ds", truths=["in/a.truth", "in/b.truth"])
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
                                            methods=["ds", "ds-aoi"], seed=1, baseline="ds")}
    assert steps["beamform:snr5/NST-1:ds-aoi"].deps == ("extract:snr5/NST-1", "track:snr5/NST-1")
    assert steps["beamform:snr5/NST-1:ds"].deps == ("extract:snr5/NST-1",)
    assert steps["beamform:snr5/NST-1:ds-aoi"].inputs == ("r/snr5/NST-1/audio.wav", "r/snr5/NST-1/aoi.csv")
    assert set(steps["report:snr5"].deps) == {"score:snr5/NST-1:ds", "score:snr5/NST-1:ds-aoi"}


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


def test_every_kind_is_used():
    steps = reproduction("r", utts=1, snrs=[5], conditions=["NST-1"], methods=["ds"], seed=1, baseline="ds")
    steps += archive(["a.bag"], ["a_refs"], "o", methods=["ds"], baseline="ds", truths=["a.truth"])
    assert {s.kind for s in steps} == set(KINDS)


def test_an_archive_without_truth_has_no_tracking_steps():
    steps = archive(["x/a.bag", "y/b.bag"], ["ra", "rb"], "o", methods=["ds"], baseline="ds")
    assert [s.key for s in steps] == ["extract:a", "track:a", "beamform:a:ds", "score:a:ds", "extract:b",
                                      "track:b", "beamform:b:ds", "score:b:ds", "report"]
    assert steps[0].argv == ("extract", "-q", "x/a.bag", "--refs", "ra", "-o", "o/a", "--overwrite")
    assert steps[-1].argv == ("report", "-q", "o/a", "o/b", "--baseline", "ds", "-o", "o/report", "--overwrite")


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"refs": ["ra"]}, "one reference"),
    ({"bags": ["a.bag", "x/a.bag"], "refs": ["r", "s"]}, "bag given twice: a"),
    ({"baseline": "mvdr-aoi"}, "baseline 'mvdr-aoi' is not one of the methods"),
    ({"truths": ["t"]}, "every bag or none"),
])
def test_archive_refuses_what_cannot_work(kwargs, message):
    args = {"bags": ["a.bag", "b.bag"], "refs": ["ra", "rb"], "out": "o", "methods": ["ds"], "baseline": "ds",
            **kwargs}
    with pytest.raises(UsageError, match=message):
        archive(**args)


def test_make_reproduce_with_a_scheduler_runs_the_same_graph_through_vbeam_batch():
    args = ["RESULTS=res", "UTTS=3", "SNRS=5 20", "CONDITIONS=VbST-1 NST-2", "REPRO_METHODS=ds beamformit ds-aoi",
            "SEED=7", "SCORE_JOBS=2"]
    out = subprocess.run(["make", "-n", "reproduce", "VBEAM=vbeam", "METHODS=ds", "SCHEDULER=tcp://10.0.0.1:8786",
                          *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    batch = [shlex.split(line) for line in out.splitlines() if line.startswith("vbeam batch")]
    assert len(batch) == 1 and batch[0][-2:] == ["--scheduler", "tcp://10.0.0.1:8786"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    dry = subprocess.run([sys.executable, "-m", "vbcli", *batch[0][1:], "--dry-run"], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True).stdout
    prefix = len(shlex.split(shlex.join([sys.executable, "-m", "vbcli"])))
    ours = sorted(["vbeam", *shlex.split(line)[prefix:]] for line in dry.splitlines())
    assert ours == make_commands(*args)
