import numpy as np

from tests.dsp.planewave import bandlimited_noise, delay_exact
from vbcli.dsp.delay import shift, steering_phase


def test_integer_shift_moves_samples():
    x = np.zeros((1, 64))
    x[0, 10] = 1.0
    y = shift(x, np.array([5.0]))
    assert np.argmax(y[0]) == 15 and y[0, 15] == np.max(y) and abs(y[0, 15] - 1) < 1e-12


def test_fractional_shift_matches_exact_delay_of_a_tone():
    n = np.arange(4000)
    f = 440 / 16000
    x = np.sin(2 * np.pi * f * n)
    y = shift(x[None], np.array([2.37]))[0]
    want = np.sin(2 * np.pi * f * (n - 2.37))
    assert np.max(np.abs(y[500:-500] - want[500:-500])) < 1e-3


def test_shift_agrees_with_the_test_synthesis():
    rng = np.random.default_rng(2)
    s = bandlimited_noise(rng, 8000)
    d = np.array([0.0, -3.3, 4.71])
    ours = shift(np.tile(s, (3, 1)), d)
    ref = delay_exact(s, d)
    assert np.max(np.abs(ours[:, 600:-600] - ref[:, 600:-600])) < 1e-2


def test_steering_phase_sign_advances_lagging_channels():
    ph = steering_phase(np.array([1.0]), 8, "complex128")
    assert np.allclose(ph[0], np.exp(2j * np.pi * np.arange(5) / 8))
