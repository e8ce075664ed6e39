"""Byte-for-byte comparison of two results folders, and what legitimately differs between runs.

Every file must be in both folders with the same bytes, except:

- ``take.json``: its ``provenance`` lists the steps in the order they ran (two parallel runs, make's
  or Dask's, order them differently) with the wall-clock ``time`` of each; the entries are compared
  with ``time`` left out, as a set (a step rerun on a damaged file adds the same entry again), and
  the rest of the manifest as parsed JSON (the order of the streams' keys follows the order the
  steps ran in too).
- the logs of simulate, extract, adapt (``*.txt``) and of sphinxtrain's Baum-Welch (``*.log``): the
  simulator's speed ("simulated 2.12x real time", "rendered in 10.3 s"), the time extract ran ("step
  2026-12-22T01:04:19+00:00 vbeam 0.1.0 extract"), adapt's CPU time ("CPU 1.4 s for features, ...,
  6.8 s per minute of audio") and bw's speed ("utt 0.024x 2.097e", per utterance and overall): wall-clock and CPU
  figures all.
- the adapted model's ``manifest.json``, adapt's stage stamps (``work/stamps/*.json``) and a
  condition's ``images.json`` (``vbeam simulate --images``): compared as parsed JSON without their
  clock entries (``created``, ``time``, ``cpu_s``, ``wall_s``, ``cpu_s_per_audio_minute``,
  ``timings_s``); the model's files and the images themselves byte for byte.
- files that are no result: ``.take.lock`` (the manifest's lock) and batch's own ``.vbeam-batch/``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

IGNORED = {".take.lock", ".vbeam-batch"}
CLOCK = re.compile(rb"simulated [0-9.]+x real time|rendered in [0-9.]+ s|\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d[+-]\d\d:\d\d"
                   rb"|CPU [0-9.]+ s for .*?, [0-9.]+ s per minute of audio"
                   rb"|\b(?:utt|upd|fwd|bwd|gau|rsts|rstf|rstu)? +[0-9.]+x +[0-9.]+e\b")
CLOCK_KEYS = {"created", "time", "cpu_s", "wall_s", "cpu_s_per_audio_minute", "timings_s"}


def files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and not IGNORED & set(p.relative_to(root).parts)}


def _manifest(path: Path) -> dict:
    data = json.loads(path.read_text(encoding="utf-8"))
    steps = [{k: v for k, v in step.items() if k != "time"} for step in data.pop("provenance", [])]
    data["provenance"] = sorted({json.dumps(s, sort_keys=True) for s in steps})
    return data


def _without_clock(value: object) -> object:
    if isinstance(value, dict):
        return {k: _without_clock(v) for k, v in value.items() if k not in CLOCK_KEYS}
    if isinstance(value, list):
        return [_without_clock(v) for v in value]
    return value


def _clocked_json(path: Path) -> bool:
    """The adapted model's manifest, one of adapt's stage stamps, or a condition's images.json."""
    return path.suffix == ".json" and (path.name == "manifest.json" and (path.parent / "mdef").is_file()
                                       or path.parent.name == "stamps" and path.parent.parent.name == "work"
                                       or path.name == "images.json")


def differences(a: Path, b: Path) -> list[str]:
    """What differs between results folders ``a`` and ``b`` (empty: the same results)."""
    fa, fb = files(a), files(b)
    out = [f"only in {a}: {n}" for n in sorted(fa - fb)] + [f"only in {b}: {n}" for n in sorted(fb - fa)]
    for name in sorted(fa & fb):
        pa, pb = a / name, b / name
        if pa.name == "take.json":
            same = _manifest(pa) == _manifest(pb)
        elif _clocked_json(pa):
            same = _without_clock(json.loads(pa.read_bytes())) == _without_clock(json.loads(pb.read_bytes()))
        elif pa.suffix in (".txt", ".log"):
            same = CLOCK.sub(b"", pa.read_bytes()) == CLOCK.sub(b"", pb.read_bytes())
        else:
            same = pa.read_bytes() == pb.read_bytes()
        if not same:
            out.append(f"differs: {name}")
    return out
