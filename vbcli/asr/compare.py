"""Compare systems scored on the same utterances: relative change, paired bootstrap, matched pairs.

The first score is the baseline A; every other system B is compared with
it.  Relative change ``100 (WER_B - WER_A) / WER_A`` (negative: B is
better).  The utterance ids and reference lengths must agree, otherwise the
two scores did not use the same references or normalisation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vbcli.asr.evaluate import ScoreFile
from vbcli.asr.refs import MAX_LISTED
from vbcli.asr.stats import MatchedPairs, PairedBootstrap, mapsswe, paired_bootstrap, sign_test
from vbcli.errors import ScoreError


@dataclass(frozen=True)
class Comparison:
    baseline: str
    system: str
    wer_a: float
    wer_b: float
    rel_change_percent: float  # NaN when the baseline WER is 0
    bootstrap: PairedBootstrap
    mapsswe: MatchedPairs
    sign: MatchedPairs


def paired_arrays(a: ScoreFile, b: ScoreFile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors of A, errors of B (in A's order) and the reference lengths; checks they pair up."""
    only_a = sorted(set(a.ids) - set(b.ids))
    only_b = sorted(set(b.ids) - set(a.ids))
    if only_a or only_b:
        parts = []
        if only_a:
            parts.append(f"only in {a.path}: {', '.join(only_a[:MAX_LISTED])}" + (" ..." if len(only_a) > MAX_LISTED else ""))
        if only_b:
            parts.append(f"only in {b.path}: {', '.join(only_b[:MAX_LISTED])}" + (" ..." if len(only_b) > MAX_LISTED else ""))
        raise ScoreError(
            f"{a.path} and {b.path} score different utterances ({len(only_a)} and {len(only_b)} unpaired); "
            + "; ".join(parts),
            hint="compare systems scored against the same references",
        )
    order = {u: i for i, u in enumerate(b.ids)}
    idx = np.array([order[u] for u in a.ids], dtype=np.int64)
    eb, nb = b.errors[idx], b.n[idx]
    differ = [a.ids[i] for i in np.flatnonzero(nb != a.n)]
    if differ:
        raise ScoreError(
            f"{a.path} and {b.path}: the references differ in length for {len(differ)} utterance(s): "
            + ", ".join(differ[:MAX_LISTED]),
            hint="both must be scored with the same references and the same normalisation (--spell-numbers)",
        )
    return a.errors, eb, a.n


def compare_pair(a: ScoreFile, b: ScoreFile, resamples: int = 1000, seed: int = 0) -> Comparison:
    ea, eb, n = paired_arrays(a, b)
    rel = 100.0 * (b.wer_percent - a.wer_percent) / a.wer_percent if a.wer_percent else float("nan")
    return Comparison(
        a.system, b.system, a.wer_percent, b.wer_percent, rel,
        paired_bootstrap(ea, eb, n, resamples=resamples, seed=seed), mapsswe(ea, eb), sign_test(ea, eb),
    )


def compare_all(files: Sequence[ScoreFile], resamples: int = 1000, seed: int = 0) -> list[Comparison]:
    """Every system against the first (the baseline)."""
    if len(files) < 2:
        raise ScoreError("compare needs at least two score files (the first is the baseline)")
    return [compare_pair(files[0], b, resamples, seed) for b in files[1:]]


def format_comparisons(comps: Sequence[Comparison]) -> str:
    """A plain-text table (WER in %, p-values two-sided)."""
    head = (f"{'baseline':<14} {'system':<14} {'WER A %':>8} {'WER B %':>8} {'rel. %':>8} "
            f"{'P(B better)':>11} {'dWER 95% CI (pts)':>19} {'MAPSSWE z':>9} {'p':>8} {'sign p':>8} {'A<B/B<A/=':>11}")
    lines = [head, "-" * len(head)]
    for c in comps:
        ci = f"[{c.bootstrap.delta_low:+.2f}, {c.bootstrap.delta_high:+.2f}]"
        wins = f"{c.sign.a_better}/{c.sign.b_better}/{c.sign.ties}"
        lines.append(
            f"{c.baseline:<14} {c.system:<14} {c.wer_a:8.2f} {c.wer_b:8.2f} {c.rel_change_percent:+8.1f} "
            f"{c.bootstrap.prob_b_better:11.3f} {ci:>19} {c.mapsswe.statistic:9.2f} {c.mapsswe.p_value:8.4f} "
            f"{c.sign.p_value:8.4f} {wins:>11}"
        )
    return "\n".join(lines) + "\n"


def comparisons_json(comps: Sequence[Comparison]) -> list[dict[str, object]]:
    return [
        {
            "baseline": c.baseline, "system": c.system, "wer_a_percent": c.wer_a, "wer_b_percent": c.wer_b,
            "relative_change_percent": c.rel_change_percent,
            "paired_bootstrap": {"prob_b_better": c.bootstrap.prob_b_better,
                                 "delta_wer_low_points": c.bootstrap.delta_low,
                                 "delta_wer_high_points": c.bootstrap.delta_high,
                                 "resamples": c.bootstrap.resamples, "seed": c.bootstrap.seed},
            "mapsswe": {"z": c.mapsswe.statistic, "p_value": c.mapsswe.p_value},
            "sign_test": {"a_better": c.sign.a_better, "b_better": c.sign.b_better, "ties": c.sign.ties,
                          "p_value": c.sign.p_value},
        }
        for c in comps
    ]
