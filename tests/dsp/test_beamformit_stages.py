"""BeamformIt stage by stage, on crafted inputs, against hand-computed values and slow loops written from
docs/beamformit.md."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from vbcli.dsp import beamformit as bf
from vbcli.dsp.gcc import fft_size, gcc_phat_lags, hamming, nbest_peaks, spectra

# --------------------------------------------------------------------------- slow references


def slow_nbest(row: np.ndarray, margin: int, nbest: int) -> tuple[list[int], list[float]]:
    """The tool's find_nbest_maximums, loop for loop."""
    max_values, max_pos = [], []
    for i in range(1, 2 * margin - 1):
        if row[i] > row[i - 1] and row[i] > row[i + 1]:
            max_values.append(float(row[i]))
            max_pos.append(i)
    if not max_values:
        max_values, max_pos = [0.0001], [margin]
    delays: list[int] = []
    values: list[float] = []
    while len(delays) < nbest:
        best, idx, here = -1.0, -1, -1
        for count, v in enumerate(max_values):
            if v > best:
                best, idx, here = v, max_pos[count], count
        if best == -1.0:
            delays.append(delays[0])
            values.append(values[0])
            continue
        max_values[here] = -1.0
        if any(idx - 5 < d + margin + 1 < idx + 5 for d in delays):
            continue
        delays.append(idx - margin - 1)
        values.append(best)
    return delays, values


def slow_gcc(x_in: np.ndarray, x_ref: np.ndarray, margin: int) -> np.ndarray:
    """GCC-PHAT in float64 as docs/beamformit.md describes it: lags -m-1 .. m-1."""
    w = len(x_in)
    nfft = fft_size(w)
    win = 0.54 - 0.46 * np.cos(2 * np.pi * np.arange(w) / (w - 1))
    a = np.fft.rfft(x_in * win, nfft)
    b = np.fft.rfft(x_ref * win, nfft)
    g = a * np.conj(b)
    mag = np.abs(g)
    mag[mag == 0] = 1
    r = np.fft.irfft(g / mag, nfft)
    return np.array([r[lag % nfft] for lag in range(-margin - 1, margin)])


def slow_viterbi(emis: np.ndarray, trans: np.ndarray, w: float) -> tuple[list[int], list[int]]:
    """The restricted decoder, scalar loops: entered from itself or the previous best only."""
    T, K = emis.shape
    score = list(emis[0])
    start = [0] * K
    R, F = [0], [0]
    for k in range(1, T):
        r = R[-1]
        new, new_start = [], []
        for j in range(K):
            stay = score[j] + w * trans[k - 1, j, j]
            move = score[r] + w * trans[k - 1, r, j]
            if stay >= move:
                new.append(stay + emis[k, j])
                new_start.append(start[j])
            else:
                new.append(move + emis[k, j])
                new_start.append(k)
        score, start = new, new_start
        best = max(range(K), key=lambda j: (score[j], -j))
        R.append(best)
        F.append(start[best])
    return R, F


def nbest_trans(d_prev: np.ndarray, d_cur: np.ndarray) -> np.ndarray:
    N = len(d_cur)
    delta = np.array([[abs(d_cur[j] - d_prev[i]) for j in range(N)] for i in range(N)], float)
    M = delta.max()
    return np.log10((M + 1 - delta) / (M + 2))


# --------------------------------------------------------------------------- GCC-PHAT N-best


def test_nbest_known_peaks_exclusion_and_repetition():
    m = 10  # lags -11 .. 9, columns 0 .. 20
    row = np.zeros(2 * m + 1)

    def put(lag: int, v: float) -> None:
        row[lag + m + 1] = v

    put(0, 0.9)
    put(3, 0.8)  # within 4 lags of 0: skipped
    put(5, 0.7)  # 5 lags away: kept
    put(-6, 0.4)
    d, v = nbest_peaks(row[None], m, 4)
    assert d[0].tolist() == [0, 5, -6, 0]  # only three usable maxima: slot 3 repeats slot 0
    assert v[0].tolist() == pytest.approx([0.9, 0.7, 0.4, 0.9])


def test_nbest_asymmetric_lag_range():
    m = 10  # stored lags -11 .. 9; candidates -10 .. 7
    row = np.zeros(2 * m + 1)
    row[0] = 5.0  # lag -11: stored, never a candidate
    row[2 * m - 1] = 4.0  # lag 8 = m-2: a local maximum by value, but outside the candidates
    row[2 * m - 3] = 0.5  # lag 6
    d, v = nbest_peaks(row[None], m, 2)
    assert d[0].tolist() == [6, 6]
    assert v[0].tolist() == pytest.approx([0.5, 0.5])
    row2 = np.zeros(2 * m + 1)
    row2[1] = 0.6  # lag -m: the first candidate
    row2[2 * m - 2] = 0.3  # lag m-3: the last candidate
    d2, _ = nbest_peaks(row2[None], m, 2)
    assert d2[0].tolist() == [-m, m - 3]


def test_nbest_no_maximum():
    d, v = nbest_peaks(np.linspace(0, 1, 21)[None], 10, 4)
    assert d[0].tolist() == [-1, -1, -1, -1]
    assert v[0].tolist() == pytest.approx([0.0001] * 4)


def test_nbest_matches_slow_loop_on_random_rows():
    rng = np.random.default_rng(3)
    m = 12
    rows = rng.uniform(-0.99, 1, (300, 2 * m + 1)).astype(np.float32)
    rows[::7] = np.round(rows[::7], 1)  # ties
    d, v = nbest_peaks(rows, m, 4)
    for i, row in enumerate(rows):
        sd, sv = slow_nbest(row, m, 4)
        assert d[i].tolist() == sd
        assert v[i].tolist() == pytest.approx(sv)


def test_gcc_phat_matches_float64_and_finds_integer_lags():
    rng = np.random.default_rng(1)
    W, m = 400, 20
    s = rng.standard_normal(W + 100)
    for lag in (-13, 0, 6, m - 3):
        x_ref = s[50 : 50 + W]
        x_in = s[50 - lag : 50 - lag + W]  # x_in[t + lag] = x_ref[t]
        nfft = fft_size(W)
        assert nfft == 1024
        got = gcc_phat_lags(spectra(x_in, nfft), spectra(x_ref, nfft), nfft, m)
        raw = gcc_phat_lags(spectra(x_in, nfft, False), spectra(x_ref, nfft, False), nfft, m, normalised=False)
        ref = slow_gcc(x_in, x_ref, m)
        assert np.max(np.abs(got - ref)) < 1e-5
        assert np.max(np.abs(raw - ref)) < 1e-5
        d, _ = nbest_peaks(got, m, 4)
        assert d[0] == lag


def test_hamming_and_fft_size():
    assert fft_size(8000) == 16384 and fft_size(800) == 2048 and fft_size(16000) == 32768
    h = hamming(5)
    assert h.tolist() == pytest.approx([0.08, 0.54, 1.0, 0.54, 0.08], abs=1e-6)


# --------------------------------------------------------------------------- reference and scale


def test_reference_is_the_channel_that_correlates_best():
    rng = np.random.default_rng(5)
    fs, n = 8000, 8000 * 6
    s = rng.standard_normal(n)
    x = np.stack([s + 1.5 * rng.standard_normal(n), s, s + 1.5 * rng.standard_normal(n)])
    scores = bf.reference_scores(bf._ArraySource(x, fs), 30)
    assert bf.choose_reference(scores) == 1
    assert scores[1] > scores[0] and scores[1] > scores[2]


def test_reference_scores_match_slow_loop():
    rng = np.random.default_rng(6)
    fs, n = 2000, 2000 * 12  # 1 s pieces of 2000 samples, FFT 2 * 2048
    s = rng.standard_normal(n)
    x = np.stack([s, np.roll(s, 3) + rng.standard_normal(n), rng.standard_normal(n)])
    scores = bf.reference_scores(bf._ArraySource(x, fs), 30)
    margin = 30 * fs // 1000
    scroll = n // 202
    pair = np.zeros((3, 3))
    for a, b in itertools.combinations(range(3), 2):
        total = 0.0
        for k in range(1, 201):
            if k * scroll + 2048 < n:
                xc = slow_gcc(x[a, k * scroll : k * scroll + fs], x[b, k * scroll : k * scroll + fs], margin)
                total += sum(slow_nbest(xc, margin, 2)[1])
        pair[a, b] = pair[b, a] = total / 400
    assert scores == pytest.approx(pair.sum(axis=1) / 3, abs=1e-5)


def test_identical_channels_tie_to_the_lowest_index():
    rng = np.random.default_rng(8)
    x = np.tile(rng.standard_normal(8000 * 3), (3, 1))
    scores = bf.reference_scores(bf._ArraySource(x, 8000), 30)
    assert scores[0] == scores[1] == scores[2] > 0
    assert bf.choose_reference(scores) == 0


def test_reference_ties_and_zero_scores():
    assert bf.choose_reference(np.array([0.2, 0.5, 0.5])) == 1
    assert bf.choose_reference(np.zeros(3)) == 0
    assert bf.choose_reference(np.array([-0.1, -0.2])) == 0


def test_output_scale_segments_and_median():
    fs = 100
    n = 3500  # 35 s: 3 segments of 10 s at hop 1166, plus the tool's short extra one at 3498
    x = np.zeros((2, n))
    for start, peak in zip((0, 1166, 2332, 3498), (0.2, 0.8, 0.4, 0.9), strict=True):
        x[0, start + 1] = peak
        x[1, start + 1] = -peak / 2
    # channel 0 maxima [0.2, 0.8, 0.4, 0.9] -> sorted[3 // 2] = 0.4; channel 1 -> 0.2
    assert bf.output_gain(bf._ArraySource(x, fs)) == pytest.approx(0.3 * 2 / (0.4 + 0.2), rel=1e-6)
    short = np.zeros((2, 500))
    short[0, 10], short[1, 400] = 0.5, -0.25  # < 10 s: one segment, the whole file
    assert bf.output_gain(bf._ArraySource(short, fs)) == pytest.approx(0.6 / 0.75, rel=1e-6)
    long = np.zeros((1, 100 * 1000))  # 1000 s: capped at 10 segments at hop 10000
    long[0, np.arange(10) * 10000 + 3] = np.arange(1, 11) / 20
    assert bf.output_gain(bf._ArraySource(long, fs)) == pytest.approx(0.3 / (6 / 20), rel=1e-6)


# --------------------------------------------------------------------------- noise threshold


def test_noise_threshold_percentile_replacement_and_frame0():
    T, C, N, m = 10, 3, 4, 7
    rng = np.random.default_rng(2)
    delays = rng.integers(-5, 5, (T, C, N))
    delays[:, 0] = 0
    values = rng.uniform(0.3, 0.6, (T, C, N)).astype(np.float32)
    values[:, 0] = [1, 0, 0, 0]
    values[0, 1, 0] = 0.05  # frame 0 noise on channel 1
    values[4, 2, 0] = 0.06  # frame 4 noise on channel 2
    values[5, 2, 0] = 0.07  # and frame 5
    thr = bf.noise_threshold_value(values, 10)
    sums = sorted(float(values[k, 1, 0]) + float(values[k, 2, 0]) for k in range(T))
    assert thr == pytest.approx(sums[1] / 2)
    d, v, noise = bf.apply_noise_threshold(delays, values, 0.1, m)
    assert noise.sum() == 3 and noise[0, 1] and noise[4, 2] and noise[5, 2]
    assert d[0, 1].tolist() == [0, m, m, m] and v[0, 1].tolist() == [1, 0, 0, 0]
    assert d[4, 2].tolist() == delays[3, 2].tolist() and d[5, 2].tolist() == delays[3, 2].tolist()
    assert v[4, 2].tolist() == values[4, 2].tolist()  # values kept
    assert d[1, 1].tolist() == delays[1, 1].tolist()
    untouched = ~noise
    assert np.array_equal(d[untouched], delays[untouched])
    # a noise run from frame 0 carries frame 0's replacement forward
    values[1, 1, 0] = 0.01
    d2, _, _ = bf.apply_noise_threshold(delays, values, 0.1, m)
    assert d2[1, 1].tolist() == [0, m, m, m]


# --------------------------------------------------------------------------- Viterbi


def test_restricted_viterbi_hand_lattice():
    # 3 states; frame 0 best is state 0.  Entering state 2 is cheap from state 1 only,
    # which a full Viterbi would use; the tool may enter 2 only from itself or from 0.
    emis = np.array([[0.0, -1.0, -5.0], [-3.0, -3.0, 0.0]])
    trans = np.full((1, 3, 3), -10.0)
    trans[0, 1, 2] = 0.0
    trans[0, 0, 0] = trans[0, 1, 1] = trans[0, 2, 2] = 0.0
    R, F = bf.restricted_viterbi(emis[:, None], trans[:, None], 1.0)
    # s1 = [0 - 3, max(-1 + 0, 0 - 10) - 3, max(-5 + 0, 0 - 10) + 0] = [-3, -4, -5]
    assert R[:, 0].tolist() == [0, 0]
    assert F[:, 0].tolist() == [0, 0]
    full_best_into_2 = max(emis[0, i] + trans[0, i, 2] for i in range(3)) + emis[1, 2]
    assert full_best_into_2 == -1.0  # a full Viterbi would end in state 2 (-1 > -3)


def test_restricted_viterbi_ties_go_to_the_self_loop_and_first_best():
    emis = np.array([[0.0, 0.0], [0.0, 0.0]])
    trans = np.zeros((1, 2, 2))
    R, F = bf.restricted_viterbi(emis[:, None], trans[:, None], 25.0)
    assert R[:, 0].tolist() == [0, 0] and F[:, 0].tolist() == [0, 0]


def test_restricted_viterbi_matches_slow_loop():
    rng = np.random.default_rng(9)
    T, G, K = 40, 3, 4
    emis = np.log10(rng.uniform(0.01, 1, (T, G, K)))
    trans = np.log10(rng.uniform(0.05, 1, (T - 1, G, K, K)))
    R, F = bf.restricted_viterbi(emis, trans, 2.0)
    for g in range(G):
        sr, sf = slow_viterbi(emis[:, g], trans[:, g], 2.0)
        assert R[:, g].tolist() == sr and F[:, g].tolist() == sf


def test_backtrace_segments_and_unreached_frame0():
    R = np.array([[0], [1], [1], [2]])
    F = np.array([[0], [1], [1], [3]])
    path = bf.backtrace(R, F, np.array([[7], [7], [7], [7]]))
    assert path[:, 0].tolist() == [7, 1, 1, 2]  # from = 1 stops the loop: frame 0 keeps its value
    F0 = np.array([[0], [0], [0], [3]])
    assert bf.backtrace(R, F0, np.full((4, 1), 7))[:, 0].tolist() == [1, 1, 1, 2]


def test_nbest_viterbi_hand_lattice():
    # one channel, 3 frames, 2 slots: slot 0 jumps 0 -> 9 -> 0, slot 1 stays at 1.
    delays = np.array([[[0, 1]], [[9, 1]], [[0, 1]]])
    values = np.array([[[0.5, 0.5]], [[0.6, 0.4]], [[0.5, 0.5]]], dtype=np.float32)
    first, second = bf.viterbi_nbest(delays, values, 25.0)
    # the steady slot 1 wins: a jump of 8-9 costs 25*log10(1/11) per step
    assert first[:, 0].tolist() == [1, 1, 1]
    assert second[:, 0].tolist() == [0, 0, 0]
    d, v = bf.reorder_nbest(delays, values, first, second)
    assert d[1, 0].tolist() == [1, 9] and v[1, 0].tolist() == pytest.approx([0.4, 0.6])


def _slow_pass1(delays, values, w):
    """Pass 1 as docs/beamformit.md describes it, channel by channel, with slow loops."""
    T, C, N = delays.shape

    def emission(vals):
        out = np.zeros((T, N))
        for k in range(T):
            tot = sum(float(x) for x in vals[k])
            for i in range(N):
                out[k, i] = math.log10(vals[k, i] / tot) if vals[k, i] > 0 else -1000.0
        return out

    first = np.zeros((T, C), int)
    second = np.zeros((T, C), int)
    for c in range(C):
        trans = np.array([nbest_trans(delays[k - 1, c], delays[k, c]) for k in range(1, T)])
        R, F = slow_viterbi(emission(values[:, c]), trans, w)
        first[:, c] = bf.backtrace(np.array(R)[:, None], np.array(F)[:, None], np.zeros((T, 1), int))[:, 0]
        z = values[:, c].copy()
        for k in range(T):
            z[k, first[k, c]] = 0
        R, F = slow_viterbi(emission(z), trans, w)
        second[:, c] = bf.backtrace(np.array(R)[:, None], np.array(F)[:, None], first[:, c : c + 1])[:, 0]
    return first, second


def _slow_pass2(delays, values, w):
    """Pass 2 as docs/beamformit.md describes it: 2**C states, channel 0 the MSB, transition sum leaving the
    last channel out."""
    T, C, N = delays.shape
    K = 1 << C
    combo = [[(s >> (C - 1 - c)) & 1 for c in range(C)] for s in range(K)]
    emis = np.zeros((T, K))
    for k in range(T):
        for s in range(K):
            emis[k, s] = sum(math.log10(values[k, c, combo[s][c]]) for c in range(C) if values[k, c, combo[s][c]] > 0)
    trans = np.zeros((T - 1, K, K))
    for k in range(1, T):
        M = max(abs(delays[k, c, j] - delays[k - 1, c, i]) for c in range(C - 1) for i in range(N) for j in range(N))
        for s1 in range(K):
            for s2 in range(K):
                trans[k - 1, s1, s2] = sum(
                    math.log10((M + 1 - abs(delays[k, c, combo[s2][c]] - delays[k - 1, c, combo[s1][c]])) / (M + 2))
                    for c in range(C - 1)
                )
    R, F = slow_viterbi(emis, trans, w)
    state = bf.backtrace(np.array(R)[:, None], np.array(F)[:, None], np.full((T, 1), 0))[:, 0]
    return np.array([combo[s] for s in state])


@pytest.mark.parametrize("chunk", [7, 256])
def test_two_pass_viterbi_matches_slow_spec_loops(monkeypatch, chunk):
    monkeypatch.setattr(bf, "VITERBI_CHUNK", chunk)  # transitions are built chunk by chunk
    rng = np.random.default_rng(11)
    T, C, N = 30, 4, 4
    truth = np.array([0, 3, -2, 5])
    delays = rng.integers(-8, 9, (T, C, N))
    values = rng.uniform(0.05, 0.3, (T, C, N)).astype(np.float32)
    for k in range(T):  # the true delay sits in a random slot, usually with the best value
        for c in range(1, C):
            slot = rng.integers(0, N)
            delays[k, c, slot] = truth[c]
            values[k, c, slot] = rng.uniform(0.2, 0.5)
    delays[:, 0] = 0
    values[:, 0] = [1, 0, 0, 0]
    first, second = bf.viterbi_nbest(delays, values, 25.0)
    sf, ss = _slow_pass1(delays, values, 25.0)
    assert np.array_equal(first, sf) and np.array_equal(second, ss)
    d, v = bf.reorder_nbest(delays, values, first, second)
    slot = bf.viterbi_joint(d, v, 25.0)
    assert np.array_equal(slot, _slow_pass2(d, v, 25.0))
    d1, _, d2, _ = bf.select_delays(delays, values, bf.BeamformItConfig())
    assert np.array_equal(d1, np.take_along_axis(d, slot[..., None], 2)[..., 0])
    assert np.array_equal(d2, np.take_along_axis(d, 1 - slot[..., None], 2)[..., 0])
    assert np.mean(d1 == truth) > 0.9  # the smoothing recovers the steady delays


def test_joint_viterbi_blocks_for_many_channels():
    assert bf._blocks(4) == [(0, 4)]
    assert bf._blocks(5) == [(0, 5)]
    assert bf._blocks(8) == [(0, 4), (4, 4)]
    assert bf._blocks(12) == [(0, 4), (4, 4), (8, 4)]
    assert bf._combinations(3)[5].tolist() == [1, 0, 1]


def test_joint_viterbi_leaves_the_last_channel_out_of_the_transition():
    # two channels: reference 0 and channel 1.  Channel 1 jumps 0 -> 20 -> 0 in slot 1, which
    # a transition over channel 1 would punish; the tool sums transitions over channel 0 only
    # (a constant here), so the emissions alone decide.
    delays = np.zeros((3, 2, 4), int)
    delays[:, 1, 0] = 2
    delays[:, 1, 1] = [0, 20, 0]
    values = np.zeros((3, 2, 4), np.float32)
    values[:, 0, 0] = 1
    values[:, 1, :2] = [[0.5, 0.4], [0.3, 0.6], [0.5, 0.4]]
    slot = bf.viterbi_joint(delays, values, 25.0)
    assert slot[:, 1].tolist() == [0, 1, 0]
    assert slot[:, 0].tolist() == [0, 0, 0]
    # the same lattice with the channels swapped (channel 1 first) is smoothed by the transition
    swapped = bf.viterbi_joint(delays[:, ::-1], values[:, ::-1], 25.0)
    assert swapped[:, 0].tolist() == [0, 0, 0]


def test_joint_viterbi_blocks_keep_the_tool_write_back():
    rng = np.random.default_rng(12)
    T, C, N = 25, 7, 4
    delays = rng.integers(-6, 7, (T, C, N))
    values = rng.uniform(0.05, 0.5, (T, C, N)).astype(np.float32)
    delays[:, 0], values[:, 0] = 0, [1, 0, 0, 0]
    slot = bf.viterbi_joint(delays, values, 25.0)
    assert set(np.unique(slot)) <= {0, 1}
    # blocks (0..2) then (3..6): decoding the second block writes the first block's
    # last-frame slots back over every frame the backtrace reaches (all but maybe frame 0)
    assert np.all(slot[1:, :3] == slot[-1, :3])


def test_no_acoustic_modelling_keeps_slot0():
    delays = np.arange(2 * 2 * 4).reshape(2, 2, 4)
    values = np.ones((2, 2, 4), np.float32)
    d1, _, d2, _ = bf.select_delays(delays, values, bf.BeamformItConfig(do_acoustic_modelling=0))
    assert np.array_equal(d1, delays[..., 0]) and np.array_equal(d2, delays[..., 1])


# --------------------------------------------------------------------------- weights


def test_local_weights_by_hand():
    energy = np.array([[2.0, 1.0, 4.0]])
    cross = np.array([[[2.0, 1.0, -1.0], [1.0, 1.0, 2.0], [-1.0, 2.0, 4.0]]])
    loc, ratio = bf.local_weights(energy, cross, reference=0)
    # L01 = 1/(2*1) = .5, L02 = max(0, -1/8) = 0, L12 = 2/4 = .5: v = [.5, 1, .5]
    assert loc[0].tolist() == pytest.approx([0.25, 0.5, 0.25])
    assert ratio[0].tolist() == pytest.approx([0.5 / 1.5, 1 / 1.5, 0.5 / 1.5])
    flat, _ = bf.local_weights(np.ones((1, 4)), -np.ones((1, 4, 4)), reference=0)
    assert flat[0].tolist() == pytest.approx([0.25] * 4)


def test_weight_smoothing_noise_freeze_and_bad_frames():
    cfg = bf.BeamformItConfig(do_avoid_bad_frames=1, bad_frames_ratio=10)
    state = bf.Weights(3, 0, cfg)
    local = np.array([[0.5, 0.45, 0.05], [0.2, 0.4, 0.4]])
    ratio = np.array([[0.5 / 0.5, 0.45 / 0.5, 0.01], [1.0, 1.0, 1.0]])
    noise = np.array([[False, False, False], [False, True, False]])
    w = state.step(local, ratio, noise)
    g1 = 0.95 / 3 + 0.05 * local[0]
    e1 = g1.copy()
    e1[2] = 0  # 0.01 < 1 / (10 * 2)
    assert w[0].tolist() == pytest.approx((e1 / e1.sum()).tolist())
    g2 = 0.95 * g1 + 0.05 * local[1]
    g2[1] = g1[1]  # noise frame: channel 1 frozen
    assert w[1].tolist() == pytest.approx((g2 / g2.sum()).tolist())
    fixed = bf.Weights(3, 0, bf.BeamformItConfig(do_adapt_weights=0)).step(local, ratio, noise)
    assert fixed.ravel().tolist() == pytest.approx([1 / 3] * 6)


# --------------------------------------------------------------------------- overlap-add


def test_triangles_sum_to_one():
    S = 50
    tri = bf.ramp_units(np.array(2 * S), S, 2 * S)
    assert tri[0] == 0 and tri[S] == S and tri[-1] == 1
    assert np.all(tri[S:] + tri[:S] == S)
    longer = bf.ramp_units(np.array([3 * S]), S, 3 * S + 5)[0]
    assert longer[:S].tolist() == list(range(S)) and np.all(longer[S : 2 * S + 1] == S)
    assert longer[3 * S - 1] == 1 and np.all(longer[3 * S :] == 0)
