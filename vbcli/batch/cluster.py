"""Running a graph of steps on Dask distributed: a ``LocalCluster`` or a running scheduler.

One Dask task per step, depending on the tasks of the steps it needs; a task returns its
:class:`~vbcli.batch.steps.Outcome` (a failure too), so that Dask retries a task only when its
worker died under it (the scheduler's ``allowed-failures``), never for bad input.
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import vbcli
from vbcli.batch.graph import Step
from vbcli.batch.steps import STATE, Outcome, read_token, run_step
from vbcli.errors import VbeamError
from vbcli.fsio import write_text
from vbcli.progress import Progress

LOG = logging.getLogger(__name__)
WORKERS_TIMEOUT_S = 120
DASHBOARD_PROBE_S = 3
#: Tasks a single-threaded worker of a LocalCluster holds at once: one.  A step is a subprocess of
#: seconds to minutes with nothing to prefetch, and Dask's default (1.1, i.e. two tasks per one-thread
#: worker) can leave one worker with a step waiting while the other has none at the end of a run.
WORKER_SATURATION = 1.0


class ClusterError(VbeamError):
    """The Dask cluster cannot run the graph: unreachable, no workers, no shared filesystem."""


@dataclass
class RunReport:
    """What a run did: every step's outcome, in the graph's order, and where it ran."""

    outcomes: dict[str, Outcome] = field(default_factory=dict)
    workers: int = 0

    def count(self, status: str) -> int:
        return sum(1 for o in self.outcomes.values() if o.status == status)

    @property
    def failures(self) -> list[Outcome]:
        return [o for o in self.outcomes.values() if o.status == "failed"]


@contextlib.contextmanager
def connect(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` when given, else to a new ``LocalCluster`` of
    ``workers`` single-threaded worker processes (their scratch space in a temporary folder)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=dask.config.get("distributed.comm.timeouts.connect"))
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler}: {exc}",
                               hint="start one with `dask scheduler` (and workers with `dask worker "
                                    f"{scheduler}`), or leave out --scheduler for a local cluster") from exc
        with client:
            yield client
        return
    with tempfile.TemporaryDirectory(prefix="vbeam-dask-") as scratch, \
            dask.config.set({"distributed.scheduler.worker-saturation": WORKER_SATURATION}), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, local_directory=scratch,
                         dashboard_address=":0" if _has_dashboard() else None,
                         silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def _has_dashboard() -> bool:
    try:
        import bokeh  # noqa: F401  (Dask's dashboard needs it)
    except ImportError:
        return False
    return True


def dashboard_link(client: Any) -> str | None:
    """The dashboard's address when the scheduler serves one (without bokeh, the scheduler serves
    only a page saying so: that is no dashboard)."""
    import urllib.error
    import urllib.request

    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        link = str(client.dashboard_link)
        with urllib.request.urlopen(link, timeout=DASHBOARD_PROBE_S) as page:
            text = page.read(4096).decode("utf-8", "replace")
    except (OSError, AttributeError, ValueError, urllib.error.URLError):
        return None
    return None if "needs bokeh" in text else link


def check_shared(client: Any, results: str | os.PathLike[str]) -> int:
    """Every worker sees ``results`` (a token file the client writes) and runs this vbeam version;
    returns the number of workers.  ``ClusterError`` naming the workers otherwise."""
    try:
        client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
    except (TimeoutError, OSError) as exc:
        raise ClusterError(f"no Dask worker joined the scheduler in {WORKERS_TIMEOUT_S} s",
                           hint="start workers with `dask worker SCHEDULER_ADDRESS` on machines that "
                                "mount the results folder") from exc
    token = uuid.uuid4().hex
    path = Path(results).resolve() / STATE / f"token-{token}"
    write_text(path, token + "\n")
    try:
        seen = client.run(read_token, str(path), token, os.getcwd())
    except Exception as exc:  # a worker without vbcli cannot even unpickle the call
        raise ClusterError(f"the Dask workers cannot run vbeam's code: {type(exc).__name__}: {exc}",
                           hint="install this vbeam (make install) on every worker, in the Python "
                                "environment `dask worker` runs in") from exc
    finally:
        path.unlink(missing_ok=True)
    blind = {w: r["seen"] for w, r in seen.items() if r["seen"] != "ok"}
    if blind:
        listed = "; ".join(f"{w}: {why}" for w, why in sorted(blind.items()))
        raise ClusterError(
            f"{len(blind)} of {len(seen)} Dask workers do not see the results folder {Path(results).resolve()} "
            f"({listed})",
            hint="every worker reads and writes the takes there: mount the same shared filesystem at the "
                 "same path on every worker machine (NFS, Lustre, ...) or give -o a folder on one")
    versions = {w: r["version"] for w, r in seen.items() if r["version"] != vbcli.__version__}
    if versions:
        listed = "; ".join(f"{w}: {v}" for w, v in sorted(versions.items()))
        raise ClusterError(f"workers run another vbeam than this one ({vbcli.__version__}): {listed}",
                           hint="install the same vbeam on every worker (results would differ otherwise)")
    return len(seen)


def task_key(step: Step, run: str, n: int) -> str:
    """The Dask key of ``step``, the ``n``-th of run ``run``: ``KIND-RUN-N``.  Dask groups tasks by
    the key's prefix (``KIND``): the scheduler learns each kind's duration and so balances the
    workers' queues, and queues a large group of ready tasks instead of assigning them all at
    submission (a key per step, such as the step's name, made every task its own group and left
    cores idle at the end of a run)."""
    return f"{step.kind}-{run}-{n}"


def run_graph(steps: Sequence[Step], results: str | os.PathLike[str], client: Any,
              progress: Progress | None = None,
              on_outcome: Callable[[Outcome, Step], None] | None = None) -> RunReport:
    """Submit every step as a task (after the steps it needs) and wait for all of them."""
    from distributed import as_completed

    report = RunReport(workers=check_shared(client, results))
    run = uuid.uuid4().hex[:8]
    cwd = os.getcwd()
    by_key = {s.key: s for s in steps}
    futures: dict[str, Any] = {}
    for n, step in enumerate(steps):  # the builders list a step after the steps it needs
        needed = [futures[d] for d in step.deps]
        futures[step.key] = client.submit(run_step, step, str(results), cwd, *needed,
                                          key=task_key(step, run, n), pure=False, retries=0)
    key_of = {f.key: k for k, f in futures.items()}
    if progress:
        progress(0, len(steps))
    for done, future in enumerate(as_completed(list(futures.values())), start=1):
        key = key_of[future.key]
        if future.status == "error":
            exc = future.exception()
            after = [d for d in by_key[key].deps if d in report.outcomes and not report.outcomes[d].ok]
            outcome = (Outcome(key, "skipped", error=f"needs {', '.join(after)}") if after
                       else Outcome(key, "failed", error=f"{type(exc).__name__}: {exc}"))
        else:
            outcome = future.result()
        report.outcomes[key] = outcome
        if on_outcome:
            on_outcome(outcome, by_key[key])
        if progress:
            progress(done, len(steps))
        future.release()
    report.outcomes = {s.key: report.outcomes[s.key] for s in steps}
    return report
