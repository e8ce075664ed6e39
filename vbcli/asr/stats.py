"""Is a WER difference real?  Bootstrap intervals and matched-pairs tests.

Inputs are per-utterance error counts ``errors[i] = S+D+I`` and reference
lengths ``n[i]``; the utterance is the unit that is resampled or paired.

* ``bootstrap_ci``: percentile bootstrap interval of the corpus WER,
  resampling utterances with replacement (Bisani & Ney 2004).
* ``paired_bootstrap``: the probability that system B is better than A
  (the share of paired resamples in which ``WER_B < WER_A``, as Kaldi's
  ``compute-wer-bootci``), with the interval of ``WER_B - WER_A``.
* ``mapsswe``: the matched-pairs sentence-segment word error test of
  Gillick & Cox (1989) as in NIST sclite, with each utterance as one
  segment: ``Z = mean(d) / (sd(d) / sqrt(n))``, ``d_i = errors_A - errors_B``,
  two-sided normal p-value.
* ``sign_test``: two-sided binomial sign test on the per-utterance error
  differences (ties dropped).

WERs are in percent.  All random draws use ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

BLOCK = 200  # resamples drawn at once (memory: BLOCK x utterances indices)


@dataclass(frozen=True)
class Interval:
    low: float
    high: float
    level: float
    resamples: int
    seed: int


@dataclass(frozen=True)
class PairedBootstrap:
    prob_b_better: float  # share of resamples with WER_B < WER_A
    delta_low: float  # interval of WER_B - WER_A (percentage points)
    delta_high: float
    resamples: int
    seed: int


@dataclass(frozen=True)
class MatchedPairs:
    test: str
    statistic: float
    p_value: float
    a_better: int  # utterances with fewer errors in A
    b_better: int
    ties: int


def _corpus_wer(errors: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``100 sum(errors)/sum(n)`` along the last axis.

    Where ``sum(n) = 0`` every error is an insertion and the WER is jiwer 4's ``100 I``.
    """
    e = errors.sum(axis=-1).astype(float)
    total = n.sum(axis=-1).astype(float)
    return 100.0 * np.where(total > 0, e / np.maximum(total, 1.0), e)


def _resample_indices(count: int, resamples: int, seed: int,
                      strata: Sequence[int] | None = None) -> Iterator[np.ndarray]:
    """Blocks of ``(k, count)`` bootstrap indices.  With ``strata`` (the sizes of consecutive groups of
    the ``count`` items, summing to ``count``) each group is resampled within itself, so every resample
    keeps each group's size; one stratum (the default) is the plain bootstrap, drawn identically."""
    sizes = [count] if strata is None else [int(s) for s in strata]
    if sum(sizes) != count or any(s < 0 for s in sizes):
        raise ValueError(f"strata sizes {sizes} do not add up to the {count} items")
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    rng = np.random.default_rng(seed)
    done = 0
    while done < resamples:
        k = min(BLOCK, resamples - done)
        yield np.concatenate([start + rng.integers(0, size, size=(k, size))
                              for start, size in zip(starts, sizes, strict=True) if size], axis=1)
        done += k


def bootstrap_wers(errors: np.ndarray, n: np.ndarray, resamples: int = 1000, seed: int = 0) -> np.ndarray:
    """Corpus WER (%) of ``resamples`` bootstrap resamples of the utterances."""
    errors = np.asarray(errors)
    n = np.asarray(n)
    if errors.size == 0:
        return np.zeros(0)
    return np.concatenate([_corpus_wer(errors[idx], n[idx]) for idx in _resample_indices(errors.size, resamples, seed)])


def bootstrap_ci(
    errors: np.ndarray, n: np.ndarray, level: float = 0.95, resamples: int = 1000, seed: int = 0
) -> Interval:
    """Percentile bootstrap interval of the corpus WER (%)."""
    wers = bootstrap_wers(errors, n, resamples, seed)
    if wers.size == 0:
        return Interval(float("nan"), float("nan"), level, resamples, seed)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(wers, [tail, 100.0 - tail])
    return Interval(float(low), float(high), level, resamples, seed)


def paired_bootstrap(
    errors_a: np.ndarray, errors_b: np.ndarray, n: np.ndarray, level: float = 0.95,
    resamples: int = 1000, seed: int = 0, strata: Sequence[int] | None = None,
) -> PairedBootstrap:
    """Paired bootstrap of two systems scored on the same utterances (same ``n``).

    ``strata``: the sizes of consecutive groups of utterances (e.g. the cells of a pooled test, one
    condition at one SNR each), resampled each within itself; None: one group."""
    ea, eb, n = np.asarray(errors_a), np.asarray(errors_b), np.asarray(n)
    if not ea.shape == eb.shape == n.shape:
        raise ValueError("paired bootstrap needs the same utterances for both systems")
    deltas = np.concatenate(
        [_corpus_wer(eb[idx], n[idx]) - _corpus_wer(ea[idx], n[idx]) for idx in _resample_indices(n.size, resamples, seed, strata)]
    )
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(deltas, [tail, 100.0 - tail])
    return PairedBootstrap(float(np.mean(deltas < 0)), float(low), float(high), resamples, seed)


def _wins(ea: np.ndarray, eb: np.ndarray) -> tuple[int, int, int]:
    return int(np.sum(ea < eb)), int(np.sum(eb < ea)), int(np.sum(ea == eb))


def mapsswe(errors_a: np.ndarray, errors_b: np.ndarray) -> MatchedPairs:
    """Matched-pairs (MAPSSWE) test with utterances as segments; two-sided p-value."""
    ea, eb = np.asarray(errors_a, float), np.asarray(errors_b, float)
    d = ea - eb
    a_better, b_better, ties = _wins(ea, eb)
    if d.size < 2:
        return MatchedPairs("mapsswe", 0.0, 1.0, a_better, b_better, ties)
    mean = float(d.mean())
    sd = float(d.std(ddof=1))
    if sd == 0.0:
        z = 0.0 if mean == 0.0 else float(np.sign(mean) * np.inf)
    else:
        z = float(mean / (sd / np.sqrt(d.size)))
    p = float(2.0 * stats.norm.sf(abs(z)))
    return MatchedPairs("mapsswe", z, p, a_better, b_better, ties)


def sign_test(errors_a: np.ndarray, errors_b: np.ndarray) -> MatchedPairs:
    """Two-sided sign test on per-utterance errors; statistic = utterances where B is better."""
    ea, eb = np.asarray(errors_a), np.asarray(errors_b)
    a_better, b_better, ties = _wins(ea, eb)
    trials = a_better + b_better
    p = 1.0 if trials == 0 else float(stats.binomtest(b_better, trials, 0.5).pvalue)
    return MatchedPairs("sign", float(b_better), p, a_better, b_better, ties)


MATCHED_PAIRS_TESTS = {"mapsswe": mapsswe, "sign": sign_test}
