"""Byte-for-byte comparison of two results folders, and what legitimately differs between runs.

Every file must be in both folders with the same bytes, except:

- ``take.json``: its ``provenance`` lists the steps in the order they ran (two parallel runs, make's
  or Dask's, order them differently) with the wall-clock ``time`` of each; the entries are compared
  with ``time`` left out, as a set, and the rest of the manifest as parsed JSON (the order of the
  streams' keys follows the order the steps ran in too).
- the simulator's log (``bags/*.txt``) ends with its speed, "simulated 2.12x real time", a wall-clock
  figure.
- files that are no result: ``.take.lock`` (the manifest's lock) and batch's own ``.vbeam-batch/``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

IGNORED = {".take.lock", ".vbeam-batch"}
SPEED = re.compile(rb"simulated [0-9.]+x real time")


def files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and not IGNORED & set(p.relative_to(root).parts)}


def _manifest(path: Path) -> dict:
    data = json.loads(path.read_text(encoding="utf-8"))
    steps = [{k: v for k, v in step.items() if k != "time"} for step in data.pop("provenance", [])]
    data["provenance"] = sorted(json.dumps(s, sort_keys=True) for s in steps)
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
            same = SPEED.sub(b"", pa.read_bytes()) == SPEED.sub(b"", pb.read_bytes())
        else:
            same = pa.read_bytes() == pb.read_bytes()
        if not same:
            out.append(f"differs: {name}")
    return out
