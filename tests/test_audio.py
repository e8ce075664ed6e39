from __future__ import annotations

import numpy as np

from vbcli.audio import resample


def test_resample_keeps_a_tone_and_the_duration() -> None:
    t = np.arange(48000) / 48000
    tone = np.sin(2 * np.pi * 1000 * t)
    out = resample(np.stack([tone, 0.5 * tone]), 48000, 16000)
    assert out.shape == (2, 16000)
    expected = np.sin(2 * np.pi * 1000 * np.arange(16000) / 16000)
    middle = slice(1000, 15000)
    assert np.max(np.abs(out[0, middle] - expected[middle])) < 1e-2
    assert np.allclose(out[1], 0.5 * out[0])


def test_resample_same_rate_is_identity() -> None:
    x = np.random.default_rng(0).standard_normal(100)
    assert np.array_equal(resample(x, 16000, 16000), x)
