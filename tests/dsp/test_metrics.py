import numpy as np
import pytest

from vbcli.dsp.metrics import align, best_lag, score, si_sdr
from vbcli.errors import BeamformError


def test_si_sdr_of_reference_plus_orthogonal_noise():
    rng = np.random.default_rng(14)
    ref = rng.standard_normal(20000)
    noise = rng.standard_normal(20000)
    noise -= (noise @ ref) / (ref @ ref) * ref  # orthogonal to the reference
    noise *= np.sqrt(0.01 * (ref @ ref) / (noise @ noise))  # -20 dB
    assert si_sdr(ref + noise, ref) == pytest.approx(20.0, abs=0.01)
    assert si_sdr(3.0 * (ref + noise), ref) == pytest.approx(20.0, abs=0.01)  # scale invariant
    assert si_sdr(-0.5 * ref, ref) > 100


def test_si_sdr_refuses_bad_input():
    with pytest.raises(BeamformError):
        si_sdr(np.ones(3), np.ones(4))
    with pytest.raises(BeamformError):
        si_sdr(np.ones(4), np.zeros(4))


def test_best_lag_and_align_undo_a_delay():
    rng = np.random.default_rng(15)
    ref = rng.standard_normal(5000)
    late = np.concatenate([np.zeros(7), ref[:-7]])
    assert best_lag(late, ref, 20) == 7
    back, lag = align(late, ref, 20)
    assert lag == 7 and np.allclose(back[:-7], ref[:-7], atol=1e-9)


def test_align_finds_and_undoes_a_fractional_delay():
    from tests.dsp.planewave import bandlimited_noise, delay_exact

    rng = np.random.default_rng(19)
    ref = bandlimited_noise(rng, 16000, hi=4000)
    late = delay_exact(ref, np.array([3.3]))[0]
    assert best_lag(late, ref, 20) == pytest.approx(3.3, abs=0.1)
    back, _ = align(late, ref, 20)
    assert si_sdr(back[100:-100], ref[100:-100]) > 25


def speechlike(n, fs, rng):
    t = np.arange(n) / fs
    f0 = 140 + 30 * np.sin(2 * np.pi * 0.7 * t)
    phase = 2 * np.pi * np.cumsum(f0) / fs
    voiced = sum(np.sin(k * phase) / k for k in range(1, 25))
    env = np.clip(np.sin(2 * np.pi * 1.5 * t), 0, None) ** 2
    return 0.1 * voiced * env + 1e-4 * rng.standard_normal(n)


def test_scores_rank_clean_above_noisy():
    fs = 16000
    rng = np.random.default_rng(16)
    ref = speechlike(3 * fs, fs, rng)
    clean = score(np.concatenate([np.zeros(5), ref[:-5]]), ref, fs)
    noisy = score(ref + 0.05 * rng.standard_normal(len(ref)), ref, fs)
    assert clean.lag_samples == pytest.approx(5, abs=0.05)
    assert clean.pesq_mos > 4.0 and clean.stoi > 0.99 and clean.si_sdr_db > 30
    assert noisy.pesq_mos < clean.pesq_mos - 1 and noisy.stoi < clean.stoi and noisy.si_sdr_db < 10
    seg = score(ref, ref, fs, segments=[(0, fs), (2 * fs, 3 * fs)])
    assert seg.si_sdr_db > 100
