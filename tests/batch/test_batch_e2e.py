"""``vbeam batch`` with real Dask processes against ``make reproduce`` on a reduced run.

The reduced run is the sample preset's scene: condition NST-1, 2 utterances, 15 dB, four beams (a
blind one, one steered by the tracker, a fixed one, a post-filtered steered one) and the adapted
recogniser trained on 4 utterances (23 steps).  ``make reproduce`` runs once into ``run/results``; the
folder is then renamed and each test runs ``vbeam batch`` into the same path ``run/results`` (the
score files and the manifests record absolute paths, so the same path is what makes the bytes
comparable) and compares every file (tests/batch/compare.py says what legitimately differs).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import psutil
import pytest

from tests.batch.compare import differences

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
METHODS = ("beamformit", "ds-aoi", "ds", "ds-aoi+pf")  # blind, steered, fixed, post-filtered: every dependency
TRAIN_UTTS = "4"  # the adapted recogniser (RECOGNISER's default) on a training take small enough to be cheap
REDUCED = {"UTTS": "2", "SNRS": "15", "CONDITIONS": "NST-1", "REPRO_METHODS": " ".join(METHODS),
           "TRAIN_UTTS": TRAIN_UTTS}
BATCH = ["--reproduce", "-o", "results", "--utterances", "2", "--snr", "15", "--condition", "NST-1",
         *[a for m in METHODS for a in ("--method", m)], "--train-utterances", TRAIN_UTTS]
# train, adapt, lm, images, mix, extract, track, 4 x (beamform, score), eval, tracking, report, the pooled
# report, curves, 2 concat, summary
STEPS = 23
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("make") is None or shutil.which("flite") is None,
                                 reason="needs make and flite")]


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``make`` folder: what ``make -j2 reproduce`` wrote into run/results."""
    base = tmp_path_factory.mktemp("batch")
    run = base / "run"
    run.mkdir()
    args = [f"{k}={v}" for k, v in REDUCED.items()]
    proc = subprocess.run(["make", "-s", "-j2", "-f", str(ROOT / "Makefile"), "reproduce", "RESULTS=results",
                           f"VBEAM={sys.executable} -m vbcli", "METHODS=ds", *args],
                          cwd=run, env=ENV, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    run.rename(base / "make")
    return base


def fresh(base: Path) -> Path:
    run = base / "run"
    if run.exists():
        shutil.rmtree(run)
    run.mkdir()
    return run


def batch(run: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "vbcli", "batch", *args], cwd=run, env=ENV,
                          capture_output=True, text=True, timeout=900)


def counts(stderr: str) -> tuple[int, ...]:
    m = re.search(r"batch: (\d+) ran, (\d+) up to date, (\d+) failed, (\d+) not run", stderr)
    assert m, stderr
    return tuple(int(g) for g in m.groups())


def test_a_local_cluster_makes_the_makefiles_bytes_and_resumes_by_hash(base: Path) -> None:
    run = fresh(base)
    proc = batch(run, *BATCH, "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    assert counts(proc.stderr) == (STEPS, 0, 0, 0)
    assert differences(base / "make" / "results", run / "results") == []

    again = batch(run, *BATCH, "--workers", "2")  # idempotent: nothing to do
    assert again.returncode == 0, again.stderr
    assert counts(again.stderr) == (0, STEPS, 0, 0)

    beam = run / "results" / "snr15" / "NST-1" / "beams" / "ds.wav"
    beam.write_bytes(beam.read_bytes()[:1000])  # damaged: only the beam reruns (its score sees the same bytes)
    os.utime(run / "results" / "snr15" / "NST-1" / "aoi.csv")  # touched: a timestamp decides nothing
    third = batch(run, *BATCH, "--workers", "1")
    assert third.returncode == 0, third.stderr
    assert counts(third.stderr) == (1, STEPS - 1, 0, 0)
    assert differences(base / "make" / "results", run / "results") == []
    run.rename(base / "run-local")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen[bytes], timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, "the scheduler exited"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"nothing listens on port {port}")


@contextlib.contextmanager
def dask_cluster(tmp_path: Path, *wrappers: Callable[[list[str]], list[str]]
                 ) -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    """A ``dask scheduler`` and a ``dask worker`` per wrapper (which turns the worker's command line
    into the one to run; no nanny: a killed worker stays dead)."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = open(tmp_path / "dask.log", "wb")  # noqa: SIM115
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], env=ENV, stdout=log, stderr=log, cwd=tmp_path)]
    workers: list[subprocess.Popen[bytes]] = []
    try:
        wait_port(port, procs[0])
        for i, wrap in enumerate(wrappers):
            worker = [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1", "--no-nanny",
                      "--no-dashboard", "--name", f"w{i}", "--local-directory", f"/tmp/vbeam-test-w{port}-{i}"]
            workers.append(subprocess.Popen(wrap(worker), env=ENV, stdout=log, stderr=log, cwd="/tmp"))
        procs += workers
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(len(wrappers), timeout=60)
        yield address, workers
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    with dask_cluster(tmp_path, list, list) as running:
        yield running


def scoring_children(worker: subprocess.Popen[bytes]) -> list[psutil.Process]:
    try:
        children = psutil.Process(worker.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    found = []
    for child in children:
        try:
            if "score" in child.cmdline():
                found.append(child)
        except psutil.Error:
            pass
    return found


def test_a_worker_killed_mid_run_loses_nothing(base: Path, cluster) -> None:
    address, workers = cluster
    run = fresh(base)
    proc = subprocess.Popen([sys.executable, "-m", "vbcli", "batch", *BATCH, "--scheduler", address], cwd=run,
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 600
    victims: list[psutil.Process] = []
    while not victims and time.monotonic() < end and proc.poll() is None:
        victims = scoring_children(workers[0])
        time.sleep(0.1)
    assert victims, "worker w0 never ran a score step"
    workers[0].send_signal(signal.SIGKILL)
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    assert counts(err) == (STEPS, 0, 0, 0)
    for victim in victims:  # the step's own process died with its worker: no orphan races the rerun
        assert not victim.is_running() or victim.status() == psutil.STATUS_ZOMBIE
    assert differences(base / "make" / "results", run / "results") == []
    run.rename(base / "run-tcp")

    from distributed import Client

    with Client(address, timeout="30s") as client:  # a task group per step kind: what the scheduler balances by
        groups = client.run_on_scheduler(lambda dask_scheduler: sorted(dask_scheduler.task_prefixes))
    assert groups == ["adapt", "beamform", "concat", "curves", "eval", "extract", "images", "lm", "mix", "report",
                      "score", "summary", "track", "tracking", "train"]


def test_a_bag_that_fails_is_reported_once_and_the_others_go_on(base: Path, tmp_path: Path) -> None:
    bags = base / "make" / "results" / "snr15" / "bags"
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + bytes(200))
    proc = batch(tmp_path, str(bags / "NST-1.bag"), str(broken), "--refs", str(bags / "NST-1.truth"),
                 "--refs", str(bags / "NST-1.truth"), "--method", "ds", "--baseline", "ds", "-o", "archive",
                 "--train-utterances", TRAIN_UTTS, "--workers", "2")
    assert proc.returncode == 1, proc.stderr
    # the recogniser's 3 steps and NST-1's 5 (its tracking row too) ran; broken's extract failed; its 4
    # steps, the report, the tracking concat and the summary wait
    assert counts(proc.stderr) == (8, 0, 1, 7)
    assert proc.stderr.count("failed: extract broken (take archive/broken)") == 1
    assert "1 step(s) failed:\n  extract broken: exit 1" in proc.stderr
    assert "Traceback" not in proc.stderr
    ours = json.loads((tmp_path / "archive" / "NST-1" / "scores" / "ds.json").read_text())
    made = json.loads((base / "make" / "results" / "snr15" / "NST-1" / "scores" / "ds.json").read_text())
    assert ours["totals"] == made["totals"] and ours["audio"]["sha256"] == made["audio"]["sha256"]
    model = ("model", "map", "means")  # the archive's own recogniser is make's, trained the same way
    assert (tmp_path / "archive").joinpath(*model).read_bytes() == (base / "make" / "results").joinpath(*model).read_bytes()
    assert (tmp_path / "archive" / "tracking" / "NST-1.csv").is_file()
    assert not (tmp_path / "archive" / "report").exists() and not (tmp_path / "archive" / "summary.md").exists()


def _can_unshare() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(
        ["unshare", "-m", "true"], capture_output=True, check=False).returncode == 0


@pytest.mark.skipif(not _can_unshare(), reason="needs unshare -m (root) for a worker with its own mounts")
def test_a_worker_that_does_not_see_the_results_folder_stops_the_run_with_the_fix(tmp_path: Path) -> None:
    work = tmp_path / "work"
    work.mkdir()

    def hidden(worker: list[str]) -> list[str]:  # its own mounts: an empty tmpfs over the work folder
        return ["unshare", "-m", "--propagation", "private", "sh", "-c",
                f"mount -t tmpfs none {shlex.quote(str(work))} && exec {shlex.join(worker)}"]

    with dask_cluster(tmp_path, list, hidden) as (address, _):
        proc = batch(work, "a.bag", "--refs", "a_refs", "--method", "ds", "--baseline", "ds", "-o", "results",
                     "--scheduler", address)
    assert proc.returncode == 1, proc.stderr
    assert f"1 of 2 Dask workers do not see the results folder {work / 'results'}" in proc.stderr
    assert "mount the same shared filesystem at the same path on every worker" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not list((work / "results" / ".vbeam-batch").glob("token-*"))  # the token is removed


def test_an_unreachable_scheduler_is_named(tmp_path: Path) -> None:
    env = {**ENV, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"}
    address = f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.run([sys.executable, "-m", "vbcli", "batch", "a.bag", "--refs", "r", "--method", "ds",
                           "--baseline", "ds", "-o", "results", "--scheduler", address], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert f"cannot reach the Dask scheduler at {address}" in proc.stderr
    assert "Traceback" not in proc.stderr
