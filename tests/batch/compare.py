"""Byte-for-byte comparison of two results folders, and what legitimately differs between runs.

Every file must be in both folders with the same bytes, except:

- ``take.json``: its ``provenance`` lists the steps in the order they ran (two parallel runs, make's
  or Dask's, order them differently) with the wall-clock ``time`` of each; the entries are compared
  with ``time`` left out, as a set (a step rerun on a damaged file adds the same entry again), and
  the rest of the manifest as parsed JSON (the order of the streams' keys follows the order the
  steps ran in too).
- the logs of simulate and extract (``bags/*.txt``): the simulator's speed ("simulated 2.12x real
  time") and the time extract ran ("step 2026-12-22T01:04:19+00:00 vbeam 0.1.0 extract"), wall-clock
  figures both.
- files that are no result: ``.take.lock`` (the manifest's lock) and batch's own ``.vbeam-batch/``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

IGNORED = {".take.lock", ".vbeam-batch"}
CLOCK = re.compile(rb"simulated [0-9.]+x real time|\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d[+-]\d\d:\d\d")


def files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and not IGNORED & set(p.relative_to(root).parts)}


def _manifest(path: Path) -> dict:
    data = json.loads(path.read_text(encoding="utf-8"))
    steps = [{k: v for k, v in step.items() if k != "time"} for step in data.pop("provenance", [])]
    data["provenance"] = sorted({json.dumps(s, sort_keys=True) for s in steps})
    return data


def differences(a: Path, b: Path) -> list[str]:
    """What differs between results folders ``a`` and ``b`` (empty: the same results)."""
    fa, fb = files(a), files(b)
    out = [f"only in {a}: {n}" for n in sorted(fa - fb)] + [f"only in {b}: {n}" for n in sorted(fb - fa)]
    for name in sorted(fa & fb):
        pa, pb = a / name, b / name
        if pa.name == "take.json":
            same = _manifest(pa) == _manifest(pb)
        elif pa.parent.name == "bags" and pa.suffix == ".txt":
            same = CLOCK.sub(b"", pa.read_bytes()) == CLOCK.sub(b"", pb.read_bytes())
        else:
            same = pa.read_bytes() == pb.read_bytes()
        if not same:
            out.append(f"differs: {name}")
    return out
