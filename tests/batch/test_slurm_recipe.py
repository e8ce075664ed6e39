"""docs/cluster.md's SLURM recipe against the real dask-jobqueue: the script it documents builds a
cluster whose job script starts one single-threaded worker per job with the given prologue.

No SLURM is installed here: the recipe is run up to the point where it would submit jobs
(``cluster.scale``), and the batch script dask-jobqueue would hand to ``sbatch`` is checked."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def recipe() -> str:
    text = (ROOT / "docs" / "cluster.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    found = [b for b in blocks if b.startswith("# slurm_dask.py")]
    assert len(found) == 1, "docs/cluster.md should hold one slurm_dask.py block"
    return found[0]


def test_the_documented_slurm_cluster_makes_a_job_per_single_threaded_worker():
    pytest.importorskip("dask_jobqueue", reason="dask-jobqueue is a dev dependency (pip install -e '.[dev]')")
    code = recipe()
    before_submit = code[:code.index("cluster.scale")]
    namespace: dict = {}
    exec(compile(before_submit, "docs/cluster.md slurm_dask.py", "exec"), namespace)  # noqa: S102
    cluster = namespace["cluster"]
    try:
        script = cluster.job_script()
        address = cluster.scheduler_address
    finally:
        cluster.close()
    assert address.startswith("tcp://")
    directives = dict(re.findall(r"^#SBATCH (--[\w-]+|-\w)[ =](\S+)", script, flags=re.M))
    assert directives["-n"] == "1" and directives["--cpus-per-task"] == "1"
    assert directives["-t"] == "08:00:00" and directives["-p"] == "normal"
    assert directives["--mem"] == "4G"
    lines = script.splitlines()
    prologue = lines.index("source /shared/vbeam/.venv/bin/activate")
    worker = next(i for i, line in enumerate(lines) if "distributed.cli.dask_worker" in line)
    assert prologue < worker
    command = lines[worker].split()
    assert address in command and command.count("--nthreads") == 1
    assert command[command.index("--nthreads") + 1] == "1"
    assert "--nworkers" not in command  # one worker process per job
