"""How run_graph talks to Dask: a task group per step kind, and one task at a time per local worker."""

from __future__ import annotations

from dask.utils import key_split

from vbcli.batch.cluster import connect, task_key
from vbcli.batch.graph import KINDS, make_step


def test_every_step_of_a_kind_is_in_the_kinds_task_group() -> None:
    a = make_step("concat", "concat:eval", [], None, parts=["a.csv"], out="eval.csv")
    b = make_step("concat", "concat:tracking", [], None, parts=["b.csv"], out="tracking.csv")
    for run in ("1a2b3c4d", "deadbeef", "12345678"):  # Dask drops hex-looking words from a key's group
        assert {key_split(task_key(s, run, n)) for n, s in enumerate((a, b))} == {"concat"}
        assert task_key(a, run, 0) != task_key(b, run, 1)
    assert all(key_split(f"{kind}-1a2b3c4d-7") == kind for kind in KINDS)


def test_a_local_worker_is_given_one_task_at_a_time() -> None:
    with connect(None, 1) as client:
        saturation = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.WORKER_SATURATION)
    assert saturation == 1.0  # Dask's default, 1.1, gives a one-thread worker two
