"""GCC-PHAT with BeamformIt's N-best peak picking.

Lag convention: a lag ``d`` of an input channel against a reference means
``x_in[t + d] ~ x_ref[t]`` (positive: the input lags the reference).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft

#: Two maxima closer than this many lags are the same peak (the tool's masking of 5).
PEAK_MASK = 5
#: Delay and value stored when a correlation has no local maximum at all.
NO_MAX_DELAY = -1
NO_MAX_VALUE = 0.0001


def hamming(n: int) -> np.ndarray:
    """The tool's Hamming window ``0.54 - 0.46 cos(2 pi i / (n - 1))``, float32, shape ``(n,)``."""
    i = np.arange(n, dtype=np.float64)
    return (0.54 - 0.46 * np.cos(6.283185307 * i / max(n - 1, 1))).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _hamming_cached(n: int) -> np.ndarray:
    win = hamming(n)
    win.flags.writeable = False
    return win


def fft_size(window: int) -> int:
    """``2 * 2**ceil(log2(window))``: the tool's zero-padded FFT length."""
    return 2 * (1 << max(0, int(np.ceil(np.log2(window)))))


def spectra(frames: np.ndarray, nfft: int, normalise: bool = True) -> np.ndarray:
    """Hamming-windowed, zero-padded real spectra, magnitude-normalised unless told otherwise.

    Args:
        frames: ``(..., W)`` samples.
        nfft: FFT length (``fft_size(W)``).
        normalise: divide by ``|X|`` (bins with ``|X| = 0`` stay 0).

    Returns:
        ``(..., nfft // 2 + 1)`` complex64 spectra.
    """
    win = _hamming_cached(frames.shape[-1])
    padded = np.zeros(frames.shape[:-1] + (nfft,), dtype=np.float32)
    np.multiply(frames, win, out=padded[..., : frames.shape[-1]], casting="unsafe")
    spec = scipy.fft.rfft(padded, axis=-1, workers=1, overwrite_x=True)
    if normalise:
        _unit(spec)
    return spec


def _unit(spec: np.ndarray) -> None:
    mag = np.abs(spec)
    mag[mag == 0] = 1.0
    np.reciprocal(mag, out=mag)
    spec *= mag


def gcc_phat_lags(
    spec_in: np.ndarray, spec_ref: np.ndarray, nfft: int, margin: int, normalised: bool = True
) -> np.ndarray:
    """GCC-PHAT at lags ``-margin-1 .. margin-1`` (the tool's stored range).

    Args:
        spec_in, spec_ref: ``(..., nfft // 2 + 1)`` outputs of :func:`spectra`
            (already normalised, or raw with ``normalised=False``).
        nfft: FFT length.
        margin: the delay margin in samples.

    Returns:
        ``(..., 2 * margin + 1)`` float32; column ``j`` is lag ``j - margin - 1``:
        ``irfft(G / |G|)`` with ``G = X_in conj(X_ref)`` (``|G| = 0``: divided by 1)
        and the 1 / nfft scaling of the tool.
    """
    cross = spec_in * np.conj(spec_ref)
    if not normalised:
        _unit(cross)
    corr = scipy.fft.irfft(cross, n=nfft, axis=-1, workers=1)
    return np.concatenate([corr[..., nfft - margin - 1 :], corr[..., :margin]], axis=-1)


def nbest_peaks(xcorr: np.ndarray, margin: int, nbest: int) -> tuple[np.ndarray, np.ndarray]:
    """The tool's N-best maxima of GCC-PHAT rows.

    Candidates are strict local maxima at lags ``-margin .. margin-3``; the
    largest remaining one is taken unless it lies within ``PEAK_MASK - 1``
    lags of one already chosen; when maxima run out the remaining slots
    repeat slot 0; with no maximum at all every slot is ``(-1, 0.0001)``.

    Args:
        xcorr: ``(..., 2 * margin + 1)`` from :func:`gcc_phat_lags`.
        margin: delay margin in samples.
        nbest: number of slots.

    Returns:
        delays ``(..., nbest)`` int64 (samples) and values ``(..., nbest)`` float32.
    """
    lead = xcorr.shape[:-1]
    xc = xcorr.reshape(-1, xcorr.shape[-1])
    mid = xc[:, 1 : 2 * margin - 1]
    is_max = (mid > xc[:, : 2 * margin - 2]) & (mid > xc[:, 2 : 2 * margin])
    cand = np.where(is_max, mid, -np.inf)
    rows = np.arange(xc.shape[0])
    width = cand.shape[1]
    offsets = np.arange(-(PEAK_MASK - 1), PEAK_MASK)
    delays = np.empty((xc.shape[0], nbest), dtype=np.int64)
    values = np.empty((xc.shape[0], nbest), dtype=np.float32)
    none = ~is_max.any(axis=1)
    for slot in range(nbest):
        best = np.argmax(cand, axis=1)
        val = cand[rows, best]
        found = val > -1  # the tool's search starts from -1
        lag = best + 1 - margin - 1
        if slot == 0:
            delays[:, 0] = np.where(none, NO_MAX_DELAY, lag)
            values[:, 0] = np.where(none, NO_MAX_VALUE, val)
        else:
            delays[:, slot] = np.where(found, lag, delays[:, 0])
            values[:, slot] = np.where(found, val, values[:, 0])
        cols = np.clip(best[:, None] + offsets, 0, width - 1)
        hit = np.broadcast_to(found[:, None], cols.shape)
        cand[np.broadcast_to(rows[:, None], cols.shape)[hit], cols[hit]] = -np.inf
    return delays.reshape(lead + (nbest,)), values.reshape(lead + (nbest,))
