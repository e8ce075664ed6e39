"""``vbeam batch`` on a local Dask cluster: speed-up of 2 workers over 1, overhead per task, and the
measured cost of every step kind (what docs/cluster.md extrapolates to the full reproduction).

1. Decoding-bound graph: the sample bag (``simulate --preset sample``, 4 utterances, 19.6 s) is
   extracted, tracked and beamformed with the Makefile's six methods (set-up, not timed), the take
   copied ``--takes`` times; the graph is the score step of every take and method (``vbeam score -j 1``,
   real PocketSphinx decoding).  It runs the same command lines as plain subprocesses one and two at
   a time (what ``make -j1`` and ``make -j2`` do: the machine's own speed-up), then through ``vbeam
   batch``'s run_graph on a LocalCluster of 1 and of 2 single-threaded workers (stamps removed before
   each run, so every step runs).
   Overhead per task = (1-worker wall - serial wall) / tasks: scheduling, the stamp and the sha256
   of inputs and outputs.
2. ``--alternate N``: where a step's time goes under a worker.  One score step of the sample take,
   run N times plainly and N times through run_graph on a 1-worker LocalCluster, alternately (plain,
   Dask, plain, Dask...), so that a slow spell of the machine falls on both sides alike; each run's
   wall and CPU seconds (``wait4``: the command's own) and their means.
3. ``--pairs N``: N rounds of the decoding-bound graph run plainly two at a time and then on two Dask
   workers, each run's wall and the steps' CPU seconds (plain: ``getrusage`` of the children), and
   how far each wall is above half the CPU (the cores' idle share).
4. ``--costs``: the reduced reproduction (``--utts`` utterances, NST-1, 15 dB, six methods) on one
   worker; the seconds of each step from its stamp, per second of the take's audio.

    python benchmarks/bench_batch.py [--takes 2] [--alternate 12] [--pairs 3] [--costs --utts 4]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vbcli.batch.cluster import connect, run_graph  # noqa: E402
from vbcli.batch.graph import REPRODUCE_DEFAULTS, Step, make_step, reproduction  # noqa: E402
from vbcli.batch.steps import STATE, stamp_path, vbeam_command  # noqa: E402

# the six plain methods (a +pf beam costs the same to decode; docs/benchmarks.md measured these six)
METHODS = tuple(m for m in REPRODUCE_DEFAULTS["methods"] if not m.endswith("+pf"))
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def vbeam(*args: str, cwd: Path) -> None:
    subprocess.run([*vbeam_command(), *args], cwd=cwd, env=ENV, check=True, stdout=subprocess.DEVNULL)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min) {five:.2f} (5 min)"


def sample_take(work: Path, methods: tuple[str, ...] = METHODS) -> None:
    """work/t0: the sample take, tracked and beamformed with ``methods``."""
    vbeam("simulate", "-q", "--preset", "sample", "--seed", "1", "--snr", "15", "-o", "sample.bag", cwd=work)
    vbeam("extract", "-q", "sample.bag", "-o", "t0", cwd=work)
    vbeam("track", "-q", "t0", cwd=work)
    for m in methods:
        vbeam("beamform", "-q", "t0", "--method", m, cwd=work)


def score_step(take: str, method: str) -> Step:
    return make_step("score", f"score:{take}:{method}", [], take, method=method, q="-q", score_jobs=1,
                     score_opts=[], score_deps=[], dir=".", cond=take)


def decoding_steps(work: Path, takes: int) -> list[Step]:
    sample_take(work)
    for i in range(1, takes):
        shutil.copytree(work / "t0", work / f"t{i}")
    os.chdir(work)
    return [score_step(f"t{i}", m) for i in range(takes) for m in METHODS]


def plain_run(steps: list[Step], n: int) -> tuple[float, float]:
    """The steps' command lines without Dask, ``n`` at a time (make -jN): wall and the steps' CPU seconds."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=n) as pool:
        list(pool.map(lambda step: subprocess.run([*vbeam_command(), *step.argv], check=True,
                                                  stdout=subprocess.DEVNULL), steps))
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    print(f"plain, {n} at a time  {len(steps)} score steps  {wall:7.1f} s wall  {cpu:7.1f} s CPU in steps  "
          f"({load()})", flush=True)
    return wall, cpu


def dask_run(steps: list[Step], n: int) -> tuple[float, float, float]:
    """The steps through run_graph on a LocalCluster of ``n`` workers: wall, the steps' wall and CPU seconds."""
    shutil.rmtree(STATE, ignore_errors=True)
    with connect(None, n) as client:
        start = time.perf_counter()
        report = run_graph(steps, ".", client)
        wall = time.perf_counter() - start
    assert report.count("ran") == len(steps), report.outcomes
    busy = sum(o.seconds for o in report.outcomes.values())
    cpu = sum(o.cpu_seconds for o in report.outcomes.values())
    print(f"{n} worker(s)   {len(steps)} score steps  {wall:7.1f} s wall  {busy:7.1f} s in steps  "
          f"{cpu:7.1f} s CPU in steps  ({load()})", flush=True)
    return wall, busy, cpu


def pairs(work: Path, takes: int, rounds: int) -> None:
    """``rounds`` rounds of plain two at a time, then two Dask workers, on the same steps."""
    steps = decoding_steps(work, takes)
    for r in range(rounds):
        wall_p, cpu_p = plain_run(steps, 2)
        wall_d, _, cpu_d = dask_run(steps, 2)
        print(f"round {r}: Dask 2 over plain 2: wall {100 * (wall_d / wall_p - 1):+.1f} %, steps' CPU "
              f"{100 * (cpu_d / cpu_p - 1):+.1f} %; wall over half the CPU: plain {100 * (2 * wall_p / cpu_p - 1):+.1f} %, "
              f"Dask {100 * (2 * wall_d / cpu_d - 1):+.1f} %", flush=True)


def decoding(work: Path, takes: int) -> None:
    steps = decoding_steps(work, takes)
    plain, walls = {}, {}
    for n in (1, 2):  # interleaved, so that a slow spell of the machine does not favour one side
        plain[n], _ = plain_run(steps, n)
        walls[n], busy, _ = dask_run(steps, n)
        if n == 1:  # one worker runs the steps one after the other: the rest of the wall time is batch's
            per_task = (walls[1] - busy) / len(steps)
            step_s = busy / len(steps)
    print(f"speed-up 2 at a time over 1 without Dask (the machine's own): {plain[1] / plain[2]:.2f}x", flush=True)
    print(f"speed-up 2 workers over 1: {walls[1] / walls[2]:.2f}x", flush=True)
    print(f"overhead per task: {per_task * 1000:.0f} ms ({100 * per_task / step_s:.2f} % of a score step's "
          f"{step_s:.2f} s)", flush=True)


def alternate(work: Path, rounds: int) -> None:
    sample_take(work, ("ds-aoi",))
    os.chdir(work)
    step = score_step("t0", "ds-aoi")
    plain: list[tuple[float, float]] = []
    dask: list[tuple[float, float]] = []
    with connect(None, 1) as client:
        for _ in range(rounds):
            start = time.perf_counter()
            proc = subprocess.Popen([*vbeam_command(), *step.argv], stdout=subprocess.DEVNULL)
            _, status, usage = os.wait4(proc.pid, 0)
            assert os.waitstatus_to_exitcode(status) == 0, step.argv
            plain.append((time.perf_counter() - start, usage.ru_utime + usage.ru_stime))
            shutil.rmtree(work / STATE, ignore_errors=True)
            outcome = run_graph([step], ".", client).outcomes[step.key]
            assert outcome.status == "ran", outcome
            dask.append((outcome.seconds, outcome.cpu_seconds))
    for name, runs in (("plain", plain), ("under a Dask worker", dask)):
        cpu = [c for _, c in runs]
        print(f"{name:<20} wall {' '.join(f'{w:5.2f}' for w, _ in runs)} s", flush=True)
        print(f"{'':<20} CPU  {' '.join(f'{c:5.2f}' for c in cpu)} s  mean {sum(cpu) / len(cpu):.2f} s "
              f"(range {min(cpu):.2f}-{max(cpu):.2f} s)", flush=True)
    mean_plain = sum(c for _, c in plain) / rounds
    mean_dask = sum(c for _, c in dask) / rounds
    print(f"a step under a worker: {100 * (mean_dask / mean_plain - 1):+.1f} % CPU against plain, "
          f"{rounds} alternating rounds ({load()})", flush=True)


def costs(work: Path, utts: int) -> None:
    os.chdir(work)
    steps = reproduction("r", utts=utts, snrs=[15], conditions=["NST-1"], methods=METHODS, seed=1,
                         baseline="beamformit")
    start = time.perf_counter()
    with connect(None, 1) as client:
        report = run_graph(steps, "r", client)
    wall = time.perf_counter() - start
    assert report.count("ran") == len(steps), report.outcomes
    audio = json.loads(Path("r/snr15/NST-1/take.json").read_text())["streams"]["audio"]
    seconds = audio["samples"] / audio["sample_rate_hz"]
    print(f"reduced reproduction, {utts} utterances ({seconds:.1f} s of audio), 1 worker: {wall:.1f} s wall "
          f"({load()})")
    for step in steps:
        stamp = json.loads(stamp_path("r", step.key).read_text())
        took, cpu = stamp["seconds"], stamp["cpu_seconds"]
        print(f"  {step.key:<36} {took:7.2f} s wall {cpu:7.2f} s CPU  {cpu / seconds:6.3f} s CPU per s of audio")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--takes", type=int, default=2, help="copies of the sample take to score")
    parser.add_argument("--alternate", type=int, default=0, metavar="N",
                        help="only the alternating plain/Dask runs of one step, N rounds")
    parser.add_argument("--pairs", type=int, default=0, metavar="N",
                        help="only N rounds of plain two at a time against two Dask workers (--takes copies)")
    parser.add_argument("--costs", action="store_true", help="also the per-step costs of a reduced reproduction")
    parser.add_argument("--utts", type=int, default=4, help="utterances of the reduced reproduction")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        if args.alternate:
            (Path(tmp) / "alternate").mkdir()
            alternate(Path(tmp) / "alternate", args.alternate)
            return
        if args.pairs:
            (Path(tmp) / "pairs").mkdir()
            pairs(Path(tmp) / "pairs", args.takes, args.pairs)
            return
        (Path(tmp) / "decode").mkdir()
        decoding(Path(tmp) / "decode", args.takes)
        if args.costs:
            (Path(tmp) / "costs").mkdir()
            costs(Path(tmp) / "costs", args.utts)


if __name__ == "__main__":
    main()
