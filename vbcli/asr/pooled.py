"""Pooled paired tests: one method against another over many cells at once, stratified by cell.

A cell (one condition at one SNR) has too few words for a difference of a few percent to be
significant; the same pair of methods over every cell has several times more.  Pooling keeps the
cells apart where it matters:

* the paired bootstrap resamples the utterances *within* each cell (stratum), so every resample
  keeps each cell's share of the words, and the statistic is the pooled WER difference
  ``100 (sum E_B - sum E_A) / sum N`` over all cells (``vbcli.asr.stats.paired_bootstrap`` with
  ``strata``);
* MAPSSWE takes the pooled segments: every utterance of every cell is one matched pair
  (``vbcli.asr.stats.mapsswe``).

Each cell pairs two score files with ``vbcli.asr.compare.paired_arrays`` (the same checks as a
per-cell comparison).  The tests made (``pooled_tests``): each method pair of ``METHOD_PAIRS`` (or those asked for), a
post-filtered beam ``X+pf`` against its plain ``X``, and, per method, the visual servo against
the fixed head (condition ``VbST-k`` against ``NST-k`` of the same group, utterances paired by
their position: the same seed reads the same sentences in both, the ids differ only by the
condition's name).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from vbcli.asr.compare import paired_arrays
from vbcli.asr.evaluate import ScoreFile
from vbcli.asr.pooledtable import PooledLine, pooled_table
from vbcli.asr.stats import MatchedPairs, PairedBootstrap, mapsswe, paired_bootstrap
from vbcli.errors import ScoreError

#: (baseline A, system B) pairs of methods tested over the pooled cells, when both were scored.
METHOD_PAIRS: tuple[tuple[str, str], ...] = (
    ("beamformit", "ds-aoi"),
    ("beamformit", "beamformit-aoi"),
    ("ds-aoi", "mvdr-aoi"),
)
POSTFILTER_SUFFIX = "+pf"
FIXED, SERVO = "NST", "VbST"  # condition families: head fixed, visual servo


@dataclass(frozen=True)
class Stratum:
    """One cell of a pooled test: A's and B's scores of the same utterances."""

    label: str  # e.g. "snr5/NST-1"
    a: ScoreFile
    b: ScoreFile


@dataclass(frozen=True)
class PooledTest:
    kind: str  # "method", "postfilter" or "servo"
    baseline: str  # what A is (a method, or "NST fixed head (ds-aoi)")
    system: str
    strata: tuple[str, ...]
    utterances: int
    words: int  # reference words behind the p-values
    wer_a: float
    wer_b: float
    rel_change_percent: float  # 100 (WER_B - WER_A) / WER_A; NaN when WER_A is 0
    bootstrap: PairedBootstrap  # stratified by cell
    mapsswe: MatchedPairs  # on the pooled segments

    @property
    def name(self) -> str:
        return f"{self.system} vs {self.baseline}"

    @property
    def p_bootstrap(self) -> float:
        """Two-sided p-value of the stratified paired bootstrap: twice the smaller tail."""
        p = self.bootstrap.prob_b_better
        return min(1.0, 2.0 * min(p, 1.0 - p))


def pooled_test(kind: str, baseline: str, system: str, strata: Sequence[Stratum], resamples: int = 1000,
                seed: int = 0) -> PooledTest:
    """Pool the strata's paired utterances and test B against A (see the module docstring)."""
    if not strata:
        raise ScoreError(f"pooled test {system} vs {baseline}: no cell has both")
    arrays = [paired_arrays(s.a, s.b) for s in strata]
    ea = np.concatenate([a for a, _, _ in arrays])
    eb = np.concatenate([b for _, b, _ in arrays])
    n = np.concatenate([k for _, _, k in arrays])
    sizes = [len(k) for _, _, k in arrays]
    words = int(n.sum())
    wer_a = 100.0 * float(ea.sum()) / words if words else math.nan
    wer_b = 100.0 * float(eb.sum()) / words if words else math.nan
    rel = 100.0 * (wer_b - wer_a) / wer_a if wer_a else math.nan
    boot = paired_bootstrap(ea, eb, n, resamples=resamples, seed=seed, strata=sizes)
    return PooledTest(kind, baseline, system, tuple(s.label for s in strata), int(n.size), words, wer_a, wer_b,
                      rel, boot, mapsswe(ea, eb))


Cells = Mapping[tuple[str, str, str], ScoreFile]  # (group, condition, method) -> score


def cell_label(group: str, condition: str) -> str:
    """A cell's name in a report over several folders: ``snr5/NST-1`` (just ``NST-1`` in one folder)."""
    return f"{group}/{condition}" if group else condition


def _method_strata(cells: Cells, a: str, b: str) -> list[Stratum]:
    return [Stratum(cell_label(g, c), f, cells[(g, c, b)]) for (g, c, m), f in cells.items()
            if m == a and (g, c, b) in cells]


def _position_ids(score: ScoreFile) -> ScoreFile:
    """``score`` with its condition's name taken out of its utterance ids (``kal16-NST1-0003`` ->
    ``kal16--0003``), so that the same utterance of two conditions pairs up."""
    token = score.condition.replace("-", "")
    return replace(score, ids=tuple(u.replace(token, "", 1) for u in score.ids))


def _servo_strata(cells: Cells, method: str) -> list[Stratum]:
    out = []
    for (g, c, m), fixed in cells.items():
        if m != method or not c.startswith(FIXED + "-"):
            continue
        servo = cells.get((g, SERVO + c[len(FIXED):], m))
        if servo is None:
            continue
        a, b = _position_ids(fixed), _position_ids(servo)
        if set(a.ids) != set(b.ids):
            continue  # not the same utterances (another seed or recording): not a paired cell
        out.append(Stratum(cell_label(g, c[len(FIXED) + 1:]), a, b))
    return out


def pooled_tests(cells: Cells, resamples: int = 1000, seed: int = 0,
                 method_pairs: Sequence[tuple[str, str]] = METHOD_PAIRS) -> list[PooledTest]:
    """Every pooled test ``cells`` allow (module docstring), in a fixed order; ``method_pairs``: the
    (A, B) method pairs tested (default ``METHOD_PAIRS``)."""
    methods = list(dict.fromkeys(m for _, _, m in cells))
    pairs: list[tuple[str, str, str]] = [("method", a, b) for a, b in method_pairs]
    pairs += [("postfilter", m[: -len(POSTFILTER_SUFFIX)], m) for m in methods if m.endswith(POSTFILTER_SUFFIX)]
    out = []
    for kind, a, b in pairs:
        strata = _method_strata(cells, a, b)
        if strata:
            out.append(pooled_test(kind, a, b, strata, resamples, seed))
    for m in methods:
        strata = _servo_strata(cells, m)
        if strata:
            out.append(pooled_test("servo", f"{FIXED} fixed head ({m})", f"{SERVO} servo ({m})", strata,
                                   resamples, seed))
    return out


POOLED_COLUMNS = ("test", "kind", "baseline", "system", "cells", "strata", "utterances", "words",
                  "wer_a_percent", "wer_b_percent", "rel_change_percent", "prob_b_better",
                  "delta_low_points", "delta_high_points", "p_bootstrap", "mapsswe_z", "p_mapsswe",
                  "resamples", "seed")


def pooled_rows(tests: Iterable[PooledTest]) -> list[dict[str, object]]:
    """One row per test, the columns of ``POOLED_COLUMNS`` (numbers unformatted)."""
    return [
        {"test": t.name, "kind": t.kind, "baseline": t.baseline, "system": t.system, "cells": len(t.strata),
         "strata": " ".join(t.strata), "utterances": t.utterances, "words": t.words,
         "wer_a_percent": f"{t.wer_a:.4f}", "wer_b_percent": f"{t.wer_b:.4f}",
         "rel_change_percent": f"{t.rel_change_percent:.4f}", "prob_b_better": f"{t.bootstrap.prob_b_better:.4f}",
         "delta_low_points": f"{t.bootstrap.delta_low:.4f}", "delta_high_points": f"{t.bootstrap.delta_high:.4f}",
         "p_bootstrap": f"{t.p_bootstrap:.6g}", "mapsswe_z": f"{t.mapsswe.statistic:.4f}",
         "p_mapsswe": f"{t.mapsswe.p_value:.6g}", "resamples": t.bootstrap.resamples, "seed": t.bootstrap.seed}
        for t in tests
    ]


def pooled_line(t: PooledTest) -> PooledLine:
    """What ``pooled_table`` shows of ``t``."""
    return PooledLine(t.system, t.baseline, len(t.strata), t.utterances, t.words, t.wer_a, t.wer_b,
                      t.rel_change_percent, t.bootstrap.prob_b_better, t.bootstrap.delta_low, t.bootstrap.delta_high,
                      t.p_bootstrap, t.mapsswe.p_value)


def pooled_markdown(tests: Sequence[PooledTest], scope: str = "the conditions") -> str:
    """The pooled tests as a Markdown table (``vbcli.asr.pooledtable.pooled_table``)."""
    return pooled_table([pooled_line(t) for t in tests], scope)
