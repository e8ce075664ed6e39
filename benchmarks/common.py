"""Shared helpers for the stage benchmarks: real-time factor and peak memory.

Each ``bench_<stage>.py`` runs on its own (``python benchmarks/bench_x.py``)
and prints lines like::

    beamform ds-aoi   600.0 s audio   0.41 s wall   1463.4x real time   peak 88.1 MB
"""

from __future__ import annotations

import resource
import sys
import time
from collections.abc import Callable
from typing import Any


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB (Linux: ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def report(stage: str, what: str, media_s: float | None, wall_s: float, extra: str = "") -> str:
    """Print (and return) one result line with its units."""
    parts = [f"{stage:<10} {what:<28}"]
    if media_s is not None:
        parts.append(f"{media_s:8.1f} s media  {wall_s:8.2f} s wall  {media_s / wall_s:9.1f}x real time")
    else:
        parts.append(f"{wall_s:8.2f} s wall")
    parts.append(f"peak {peak_rss_mb():7.1f} MB")
    if extra:
        parts.append(extra)
    line = "  ".join(parts)
    print(line, flush=True)
    return line


def single_thread() -> None:
    """Pin BLAS/FFT to one thread (call before importing numpy) for one-core figures."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run benchmarks/run.py or a bench_<stage>.py script")
