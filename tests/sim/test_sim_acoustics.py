from __future__ import annotations

import numpy as np
import pytest

from vbcli.sim.acoustics import (
    MovingSourceAcoustics,
    SourceAcoustics,
    StreamingFIR,
    TimeVaryingEarly,
    anchor_weights,
    build_rirs,
    calibrated_absorption,
    decay_time_s,
    image_sources,
    lattice_images,
)

ROOM = (8.0, 6.0, 3.0)
SRC = (4.0, 3.7, 1.15)


def _mics(x: float = 4.0) -> np.ndarray:
    return np.array([[x + 0.113, 1.7, 1.3], [x - 0.113, 1.7, 1.3]])


def test_direct_path_arrival_and_amplitude() -> None:
    images = image_sources(ROOM, 0.3, SRC, max_order=0)
    mics = _mics()
    h = build_rirs(images, mics, 16000, 400)
    d = np.linalg.norm(mics - np.array(SRC), axis=1)
    for m in range(2):
        peak = int(np.argmax(h[m]))
        assert abs(peak - d[m] / 343 * 16000) < 0.6
        assert h[m].sum() == pytest.approx(1.0 / d[m], rel=0.02)  # sinc taps sum to the amplitude


def test_early_plus_late_is_the_full_response_at_an_anchor() -> None:
    mics = _mics()
    ac = SourceAcoustics(ROOM, 0.3, SRC, [mics], 16000, 512, early_s=0.03)
    full = build_rirs(image_sources(ROOM, 0.3, SRC), mics, 16000, ac.late_len)
    split = ac.late[0].copy()
    split[:, : ac.early_len] += ac.early_rirs(mics)
    assert np.max(np.abs(split - full)) < 1e-6 * np.max(np.abs(full))


def test_time_varying_convolution_with_a_constant_response_is_plain_convolution() -> None:
    rng = np.random.default_rng(1)
    block, le = 64, 50
    h = rng.standard_normal((3, le))
    nfft = 256
    spec = np.fft.rfft(h, nfft, axis=-1)
    tv = TimeVaryingEarly(3, le, block, nfft)
    x = rng.standard_normal(20 * block)
    xpad = np.concatenate([np.zeros(le + block), x, np.zeros(2 * block)])
    off = le + block  # index of x[0] in xpad
    out = np.zeros((3, len(x) + 2 * block))
    for b in range(1, 20):
        c = b * block
        seg = xpad[off + c - block - le + 1: off + c + block]
        out[:, c - block: c + block] += tv.block_output(seg, spec)
    ref = np.array([np.convolve(x, hh)[: len(x)] for hh in h])
    lo, hi = block, 19 * block  # fully covered by two windows
    assert np.allclose(out[:, lo:hi], ref[:, lo:hi], atol=1e-9)


def test_block_output_is_the_windowed_filtered_segment() -> None:
    block, le, nfft = 32, 8, 128
    h = np.zeros((1, le))
    h[0, 3] = 2.0  # a pure delay of 3 samples, gain 2
    tv = TimeVaryingEarly(1, le, block, nfft)
    x = np.arange(le + 2 * block - 1, dtype=float)
    y = tv.block_output(x, np.fft.rfft(h, nfft))
    expect = 2.0 * x[le - 1 - 3: le - 1 - 3 + 2 * block] * tv.window
    assert np.allclose(y[0], expect)
    # complementary windows: neighbours overlapping by one block sum to one
    assert np.allclose(tv.window[block:] + tv.window[:block], 1.0)


def test_streaming_fir_equals_numpy_convolution() -> None:
    rng = np.random.default_rng(2)
    f = rng.standard_normal((2, 300))
    x = rng.standard_normal(5 * 128)
    fir = StreamingFIR(f, 128)
    y = np.concatenate([fir.process(x[i:i + 128]) for i in range(0, len(x), 128)], axis=1)
    ref = np.array([np.convolve(x, ff)[: len(x)] for ff in f])
    assert np.allclose(y, ref, atol=1e-9)


def test_anchor_weights_are_power_complementary() -> None:
    dx = np.linspace(-1.5, 1.5, 101)
    w = anchor_weights(dx, np.array([-1.0, 0.0, 1.0]))
    assert np.allclose(np.sum(w**2, axis=0), 1.0)
    assert w[1, 50] == pytest.approx(1.0)
    assert w[0, 0] == pytest.approx(1.0) and w[2, -1] == pytest.approx(1.0)


def test_cache_returns_the_same_spectrum() -> None:
    mics = _mics()
    ac = SourceAcoustics(ROOM, 0.3, SRC, [mics], 16000, 512, early_s=0.03, cache_size=2)
    s1 = ac.early_spectrum((0, 0), lambda: mics)
    s2 = ac.early_spectrum((0, 0), lambda: mics + 1.0)  # cached: the function is not called again
    assert s1 is s2 and ac.hits == 1 and ac.misses == 1
    ac.early_spectrum((1, 0), lambda: mics + 0.01)
    ac.early_spectrum((2, 0), lambda: mics + 0.02)
    assert (0, 0) not in ac._cache  # least recently used dropped


def test_calibrated_absorption_gives_the_requested_decay() -> None:
    mic = (4.1, 1.7, 1.3)
    alpha = calibrated_absorption(ROOM, 0.3, SRC, mic)
    h = build_rirs(image_sources(ROOM, 0.3, SRC, absorption=alpha), np.array([mic]), 16000, 9600)[0]
    assert decay_time_s(h, 16000) == pytest.approx(0.3, rel=0.02)
    # inverse Sabine's absorption decays more slowly in the specular shoebox
    h_sab = build_rirs(image_sources(ROOM, 0.3, SRC), np.array([mic]), 16000, 9600)[0]
    assert decay_time_s(h_sab, 16000) > 0.33


def test_decay_time_of_an_exponential() -> None:
    fs = 16000
    t = np.arange(fs) / fs
    h = np.random.default_rng(0).standard_normal(fs) * 10 ** (-3 * t / 0.4)  # 60 dB in 0.4 s
    assert decay_time_s(h, fs) == pytest.approx(0.4, rel=0.03)


def test_lattice_images_are_pyroomacoustics_images() -> None:
    ref = image_sources(ROOM, 0.3, SRC, max_order=5, absorption=0.3)
    mine = lattice_images(ROOM, np.array(SRC), 5, 0.3)
    a = np.lexsort(np.round(mine.positions, 6))
    b = np.lexsort(np.round(ref.positions, 6))
    assert np.allclose(mine.positions[:, a], ref.positions[:, b])
    assert np.allclose(mine.damping[a], ref.damping[b])


def test_moving_source_early_plus_late_is_the_full_response_at_its_reference_pose() -> None:
    mics = _mics()
    robot = np.array([4.0, 1.55, 0.55])
    full = build_rirs(image_sources(ROOM, 0.3, tuple(robot), absorption=0.5), mics, 16000, 5600)
    ac = MovingSourceAcoustics(ROOM, 0.5, full, 16000, 512, early_s=0.03)
    early = ac.early_rirs_from(mics, robot)
    assert np.max(np.abs(early + ac.late[0][:, : ac.early_len] - full[:, : ac.early_len])) < 1e-4
