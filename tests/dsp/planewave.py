"""Plane-wave test signals with exact fractional delays (independent of vbcli.dsp)."""

from __future__ import annotations

import numpy as np

from vbcli.geometry import KINECT, ArrayGeometry, planar_delays

FS = 16000


def bandlimited_noise(rng: np.random.Generator, n: int, fs: int = FS, lo: float = 100.0,
                      hi: float = 6000.0) -> np.ndarray:
    """Unit-variance noise with a flat spectrum in [lo, hi] Hz and nothing elsewhere."""
    spec = rng.standard_normal(n // 2 + 1) + 1j * rng.standard_normal(n // 2 + 1)
    f = np.fft.rfftfreq(n, 1 / fs)
    spec[(f < lo) | (f > hi)] = 0
    x = np.fft.irfft(spec, n)
    return x / np.std(x)


def delay_exact(s: np.ndarray, delays: np.ndarray) -> np.ndarray:
    """Rows ``s(n - d_c)`` for each delay ``d_c`` (samples), circular, exact for periodic band-limited ``s``."""
    n = len(s)
    k = np.fft.rfftfreq(n)  # cycles per sample
    spec = np.fft.rfft(s)
    return np.fft.irfft(spec[None, :] * np.exp(-2j * np.pi * k[None, :] * np.asarray(delays)[:, None]), n)


def plane_wave(s: np.ndarray, aoi_deg: float, geometry: ArrayGeometry = KINECT, fs: int = FS) -> np.ndarray:
    """``(C, N)``: the source ``s`` as heard at each microphone from a far-field AOI (reference = s)."""
    return delay_exact(s, planar_delays(geometry, aoi_deg) * fs)


def moving_plane_wave(s: np.ndarray, aoi_deg: np.ndarray, geometry: ArrayGeometry = KINECT,
                      fs: int = FS, half_taps: int = 160) -> np.ndarray:
    """Time-varying delays ``tau_c(n)`` (AOI per sample): Kaiser-windowed sinc interpolation.

    ``y_c(n) = s(n - tau_c(n))``; accurate to about -90 dB for ``s`` band-limited below 0.4 fs.
    """
    tau = planar_delays(geometry, aoi_deg) * fs  # (N, C)
    n = len(s)
    taps = np.arange(-half_taps, half_taps + 1)
    win = np.kaiser(2 * half_taps + 1, 10.0)
    padded = np.concatenate([np.zeros(half_taps + 16), s, np.zeros(half_taps + 16)])
    out = np.zeros((tau.shape[1], n))
    for c in range(tau.shape[1]):
        for a in range(0, n, 4096):
            idx = np.arange(a, min(n, a + 4096))
            t = idx - tau[idx, c]
            base = np.floor(t).astype(int)
            frac = t - base
            pos = base[:, None] + taps[None, :]
            kern = np.sinc(frac[:, None] - taps[None, :]) * win
            out[c, idx] = np.sum(padded[pos + half_taps + 16] * kern, axis=1)
    return out
