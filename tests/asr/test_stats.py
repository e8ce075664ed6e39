import numpy as np
import pytest
from scipy import stats as sps

from vbcli.asr.stats import bootstrap_ci, bootstrap_wers, mapsswe, paired_bootstrap, sign_test


def corpus(count: int, rate: float, seed: int):
    rng = np.random.default_rng(seed)
    n = rng.integers(4, 15, count)
    return rng.binomial(n, rate), n


def test_bootstrap_ci_contains_estimate_and_narrows():
    widths = []
    for count in (20, 80, 320):
        errors, n = corpus(count, 0.2, seed=count)
        wer = 100 * errors.sum() / n.sum()
        ci = bootstrap_ci(errors, n, resamples=1000, seed=1)
        assert ci.low < wer < ci.high
        widths.append(ci.high - ci.low)
    assert widths[0] > widths[1] > widths[2]
    # with 4x the utterances the width roughly halves (1/sqrt(n))
    assert 1.5 < widths[0] / widths[1] < 2.7


def test_bootstrap_is_seeded_and_matches_a_slow_loop():
    errors, n = corpus(30, 0.3, seed=5)
    fast = bootstrap_wers(errors, n, resamples=250, seed=7)
    rng = np.random.default_rng(7)
    slow = []
    for _block in range(2):  # blocks of 200 then 50, as drawn by the implementation
        k = 200 if _block == 0 else 50
        idx = rng.integers(0, errors.size, size=(k, errors.size))
        slow += [100 * errors[row].sum() / n[row].sum() for row in idx]
    np.testing.assert_allclose(fast, slow)
    assert bootstrap_ci(errors, n, seed=3) == bootstrap_ci(errors, n, seed=3)


def test_paired_bootstrap_uniformly_better():
    errors_a, n = corpus(60, 0.3, seed=2)
    errors_b = np.maximum(errors_a - 1, 0)
    errors_b[errors_a == 0] = 0
    result = paired_bootstrap(errors_a, errors_b, n, seed=0)
    assert result.prob_b_better > 0.999
    assert result.delta_high < 0
    reverse = paired_bootstrap(errors_b, errors_a, n, seed=0)
    assert reverse.prob_b_better < 0.001
    same = paired_bootstrap(errors_a, errors_a, n, seed=0)
    assert same.prob_b_better == 0.0  # ties never count as better (as Kaldi's compute-wer-bootci)


def test_mapsswe_on_crafted_differences():
    ea = np.array([3, 2, 4, 1, 5, 2, 3, 0])
    eb = np.array([1, 2, 2, 0, 3, 1, 2, 1])
    d = ea - eb
    z = d.mean() / (d.std(ddof=1) / np.sqrt(d.size))
    res = mapsswe(ea, eb)
    assert res.statistic == pytest.approx(z)
    assert res.p_value == pytest.approx(2 * sps.norm.sf(abs(z)))
    assert (res.a_better, res.b_better, res.ties) == (1, 6, 1)
    assert mapsswe(ea, ea).p_value == 1.0
    assert mapsswe(ea, ea - 1).p_value == 0.0  # every utterance one error better: z infinite


def test_sign_test_on_crafted_data():
    ea = np.array([3, 2, 4, 1, 5, 2, 3, 0, 2, 2])
    eb = np.array([1, 2, 2, 0, 3, 1, 2, 1, 1, 1])
    res = sign_test(ea, eb)
    # 8 utterances better in B, 1 in A, 1 tie: two-sided binomial p over 9 trials
    assert (res.b_better, res.a_better, res.ties) == (8, 1, 1)
    expected = sum(sps.binom.pmf(k, 9, 0.5) for k in (0, 1, 8, 9))
    assert res.p_value == pytest.approx(expected)
    assert sign_test(ea, ea).p_value == 1.0
