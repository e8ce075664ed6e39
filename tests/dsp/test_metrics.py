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


def test_pesq_and_stoi_of_long_audio_are_the_length_weighted_means_of_15_s_blocks():
    from pesq import pesq as pesq_fn
    from pystoi import stoi as stoi_fn

    from vbcli.dsp.metrics import quality_blocks

    fs = 16000
    rng = np.random.default_rng(21)
    n = int(47.3 * fs)  # three blocks of 15.77 s
    ref = speechlike(n, fs, rng)
    gain = np.repeat([0.001, 0.01, 0.05], n // 3 + 1)[:n]  # a different noise level in each third
    est = ref + gain * rng.standard_normal(n)
    blocks = quality_blocks(n, fs)
    assert blocks == [(0, 252267), (252267, 504533), (504533, n)]
    assert quality_blocks(int(22.4 * fs), fs) == [(0, int(22.4 * fs))]  # one block below 1.5 x 15 s
    got = score(est, ref, fs, max_lag_s=0.0)
    w = [b - a for a, b in blocks]
    want_pesq = np.average([pesq_fn(fs, ref[a:b], est[a:b], "wb") for a, b in blocks], weights=w)
    want_stoi = np.average([stoi_fn(ref[a:b], est[a:b], fs, extended=False) for a, b in blocks], weights=w)
    assert got.pesq_mos == pytest.approx(want_pesq, rel=1e-9)
    assert got.stoi == pytest.approx(want_stoi, rel=1e-9)
    # the blocks differ (the noise level changes), so a whole-signal score would not be their mean
    per_block = [pesq_fn(fs, ref[a:b], est[a:b], "wb") for a, b in blocks]
    assert max(per_block) - min(per_block) > 0.3


def test_lag_correlation_in_blocks_is_the_full_cross_correlation(monkeypatch):
    import scipy.signal

    from vbcli.dsp import metrics

    monkeypatch.setattr(metrics, "LAG_BLOCK", 1000)  # several blocks, a short last one
    rng = np.random.default_rng(3)
    e, r = rng.standard_normal(4321), rng.standard_normal(4321)
    full = scipy.signal.correlate(e, r, mode="full", method="direct")
    mid = len(r) - 1
    got = metrics.lag_correlation(e, r, 37)
    np.testing.assert_allclose(got, full[mid - 37:mid + 38], rtol=1e-10, atol=1e-9)
    late = np.concatenate([np.zeros(7), r[:-7]])
    assert metrics.best_lag(late, r, 20) == 7.0


def test_lag_correlation_of_a_long_signal_is_the_direct_sum():
    """The FFT per block against the direct sum over every lag (a slow, obvious reference)."""
    from vbcli.dsp import metrics

    rng = np.random.default_rng(11)
    r = rng.standard_normal(300_000)  # two blocks of LAG_BLOCK, the second short
    e = 0.5 * np.concatenate([np.zeros(5), r[:-5]]) + 0.1 * rng.standard_normal(r.size)
    got = metrics.lag_correlation(e, r, 8)
    want = [np.dot(e[lag:], r[:r.size - lag]) if lag >= 0 else np.dot(e[:lag], r[-lag:]) for lag in range(-8, 9)]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-6)
    assert int(np.argmax(got)) - 8 == 5


@pytest.mark.parametrize("lag", [7.0, -3.0, 2.37, -1.6])
def test_segment_alignment_is_the_whole_signal_alignment_on_the_segments(lag):
    from vbcli.dsp.delay import shift
    from vbcli.dsp.metrics import align, align_segments

    fs = 16000
    rng = np.random.default_rng(5)
    ref = speechlike(4 * fs, fs, rng)
    est = shift(ref[None], np.array([lag]))[0] + 1e-3 * rng.standard_normal(len(ref))  # est lags ref by lag
    segments = [(-20, 3000), (9000, 21000), (40000, 4 * fs + 50), (50, 50)]
    whole, lag_w = align(est, ref, 20)
    want = np.concatenate([whole[max(a, 0):min(b, len(ref))] for a, b in segments])
    got, lag_s = align_segments(est, ref, 20, segments)
    assert lag_s == lag_w and abs(lag_w - lag) < 0.05
    assert got.shape == want.shape
    if lag == int(lag):
        np.testing.assert_array_equal(got, want)
    else:
        assert np.max(np.abs(got - want)) < 1e-4 * np.max(np.abs(want))
