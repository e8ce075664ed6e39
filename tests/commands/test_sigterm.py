"""SIGTERM is handled like Ctrl-C: partial outputs removed, worker processes ended, exit 143.

Real processes (``python -m vbcli ...``): the signal is sent, to the command's
process alone (as ``kill PID``), once the work has visibly started (a partial
output or a busy worker exists); the work is long enough not to end first.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.asr.speech import make_take
from tests.bag.bagmaker import Spec, write_bag
from tests.conftest import build_full_take

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")

ROOT = Path(__file__).resolve().parents[2]
HANG = 300  # s: only so that a broken build cannot hang the test run; the processes end at once


class Command:
    """``python -m vbcli ARGS`` running in ``cwd``; stdout and stderr go to files (the processes it starts
    inherit them, so a pipe would not end with it)."""

    def __init__(self, *args: object, cwd: Path) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.err_path = cwd / "stderr.txt"
        with open(cwd / "stdout.txt", "w") as out, open(self.err_path, "w") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "vbcli", *map(str, args)], cwd=cwd, env=env,
                                         stdout=out, stderr=err)
        self.started: list[int] = []  # the processes it had started when it was sent SIGTERM

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def stderr(self) -> str:
        return self.err_path.read_text()

    def terminate(self) -> int:
        """SIGTERM to the command alone (as `kill PID`); its exit status."""
        self.started = descendants(self.pid)
        os.kill(self.pid, signal.SIGTERM)
        return self.proc.wait(timeout=HANG)

    def kill_left(self) -> None:
        """SIGKILL whatever it started that is still running (a failed test leaves nothing behind)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pid in self.started:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def descendants(pid: int, depth: int | None = None) -> list[int]:
    """The processes started by ``pid`` (``depth`` 1: its children only)."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [(pid, 0)]
    while todo:
        parent, level = todo.pop()
        if depth is not None and level >= depth:
            continue
        for child in parents.get(parent, []):
            out.append(child)
            todo.append((child, level + 1))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def wait_until(started: Callable[[], bool], cmd: Command) -> None:
    """Poll until the work has started; fail if the command ends first."""
    while not started():
        if cmd.poll() is not None:
            pytest.fail(f"the command ended (exit {cmd.poll()}) before its work was seen: {cmd.stderr()}")
        time.sleep(0.005)


def gone(pids: list[int]) -> list[int]:
    """The processes of ``pids`` still running once they have had the time to end (none, if all is well)."""
    deadline = time.monotonic() + 30
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


def partials(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if ".partial" in p.name)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores for two decoding workers")
def test_score_ends_its_pool_workers(tmp_path: Path) -> None:
    rows = [(f"spk-{i:03d}", "hello robot", 0.5 * i + 0.1, 0.5 * i + 0.4) for i in range(6)]
    audio = 0.05 * np.random.default_rng(0).standard_normal((1, 3 * 16000 + 1600))
    take = make_take(tmp_path / "take", audio, rows, beams={"ds": audio[0]})
    marks = tmp_path / "busy"
    marks.mkdir()
    busy = (f"{sys.executable} -c \"import os, pathlib, sys, time; pathlib.Path(sys.argv[1], str(os.getpid()))"
            f".touch(); time.sleep(600)\" {marks} {{wav}}")
    cmd = Command("score", take, "--beam", "ds", "--decoder", "command", "--command", busy, "-j", "2", cwd=tmp_path)
    try:
        wait_until(lambda: len(list(marks.iterdir())) >= 2, cmd)
        pool = descendants(cmd.pid, depth=1)  # the decoding workers (their children run the --command)
        assert len(pool) == 2
        assert cmd.terminate() == 143, cmd.stderr()
        assert "terminated (SIGTERM)" in cmd.stderr() and "Traceback" not in cmd.stderr()
        assert gone(pool) == []
        assert not (take / "scores").exists()
    finally:
        cmd.kill_left()


def test_extract_removes_its_partial_take(tmp_path: Path) -> None:
    bag = tmp_path / "big.bag"
    write_bag(bag, Spec(chunks=6000, frames=6000))
    cmd = Command("extract", bag, "-o", tmp_path / "take", "-j", "2", cwd=tmp_path)
    try:
        wait_until(lambda: any(p.name.startswith(".take.partial-") for p in tmp_path.iterdir()), cmd)
        assert cmd.terminate() == 143, cmd.stderr()
        assert "terminated (SIGTERM)" in cmd.stderr() and "Traceback" not in cmd.stderr()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["big.bag", "stderr.txt", "stdout.txt"]
        assert gone(cmd.started) == []
    finally:
        cmd.kill_left()


def test_beamform_workers_remove_their_partial_beams(tmp_path: Path) -> None:
    takes = [build_full_take(tmp_path / f"t{i}", seed=i, seconds=90.0) for i in range(3)]

    def writing() -> list[Path]:
        return [t for t in takes if not (t / "beams" / "x.wav").exists()
                and any(p.name.startswith(".x.wav.partial-") for p in (t / "beams").iterdir())]

    cmd = Command("beamform", *takes, "-m", "beamformit", "--name", "x", "-j", "2", cwd=tmp_path)
    try:
        wait_until(lambda: bool(writing()), cmd)
        interrupted = writing()
        assert cmd.terminate() == 143, cmd.stderr()
        assert "terminated (SIGTERM)" in cmd.stderr() and "Traceback" not in cmd.stderr()
        assert interrupted and all(not (t / "beams" / "x.wav").exists() for t in interrupted)
        assert {str(t.name): partials(t) for t in takes} == {str(t.name): [] for t in takes}
        assert gone(cmd.started) == []
    finally:
        cmd.kill_left()
