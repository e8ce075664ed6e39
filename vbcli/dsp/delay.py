"""Exact fractional delays in the frequency domain.

Sign convention (vbcli/geometry.py): a delay ``tau`` > 0 means the channel
hears the wave ``tau`` samples *after* the reference; aligning it means
advancing it by ``tau``: ``a(n) = x(n + tau)``, i.e. multiplying its
spectrum by ``exp(+j 2 pi f tau / fs)``.
"""

from __future__ import annotations

import numpy as np
import scipy.fft


def steering_phase(
    delays: np.ndarray, nfft: int, dtype: str = "complex64", gains: np.ndarray | None = None
) -> np.ndarray:
    """``g exp(+j 2 pi k tau / nfft)`` for ``delays`` (...) in samples -> (..., nfft // 2 + 1).

    ``gains`` (same shape as ``delays``, default 1) scale each row.

    Computed as ``z^(S q) z^r`` (``k = S q + r``, ``z = exp(j 2 pi tau / nfft)``)
    from two short tables of exact exponentials: one complex product per bin
    instead of a cosine and a sine, with no error build-up.
    """
    n_bins = nfft // 2 + 1
    step = 32
    d = np.asarray(delays, dtype=np.float64)[..., None]
    fine = np.exp((2j * np.pi / nfft) * d * np.arange(step))
    if gains is not None:
        fine *= np.asarray(gains, dtype=np.float64)[..., None]
    fine = fine.astype(dtype)
    coarse = np.exp((2j * np.pi * step / nfft) * d * np.arange(-(-n_bins // step))).astype(dtype)
    out = coarse[..., :, None] * fine[..., None, :]
    return out.reshape(*out.shape[:-2], -1)[..., :n_bins]


def shift(signal: np.ndarray, delays: np.ndarray | float, pad: int | None = None) -> np.ndarray:
    """Delay each row of ``signal`` (C, N) by ``delays`` (C,) samples (fractional, exact band-limited).

    ``y_c(n) = x_c(n - d_c)``; the signal is zero-padded by ``pad`` samples
    (default: enough for the largest delay plus 64) so nothing wraps around.
    Whole-signal FFT: for tests and short signals.
    """
    x = np.atleast_2d(np.asarray(signal, dtype=np.float64))
    d = np.broadcast_to(np.asarray(delays, dtype=np.float64), (x.shape[0],))
    extra = int(np.ceil(np.max(np.abs(d)))) + 64 if pad is None else pad
    n = x.shape[1]
    nfft = scipy.fft.next_fast_len(n + 2 * extra, real=True)
    buf = np.zeros((x.shape[0], nfft))
    buf[:, extra : extra + n] = x
    spec = scipy.fft.rfft(buf, axis=-1) * steering_phase(-d, nfft, "complex128")
    return scipy.fft.irfft(spec, n=nfft, axis=-1)[:, extra : extra + n]
