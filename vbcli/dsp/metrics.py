"""Objective quality of a beam against the clean reference: SI-SDR, PESQ, STOI.

* SI-SDR (Le Roux et al., ICASSP 2019), dB: the reference scaled by
  ``alpha = <s_hat, s> / <s, s>`` is the target, the rest is distortion;
  both signals are made zero-mean first.
* PESQ (ITU-T P.862.2 wideband, the ``pesq`` package), MOS-LQO, at 16 kHz
  (other rates are resampled).
* STOI (Taal et al. 2011, the ``pystoi`` package), 0..1.

PESQ and STOI are computed over blocks of about ``QUALITY_BLOCK_S`` (15 s) of the scored audio
and averaged weighted by the blocks' lengths (one block below 1.5 x that): PESQ was designed for
samples of a few seconds, and the ``pesq`` package's memory grows with the signal (about 0.5 GB for
the 3.5 min of speech of a 60-utterance take; per block it stays under 0.2 GB).

Beams may carry a constant delay (filters, frame alignment): ``align``
finds the lag within ``+-max_lag`` samples that maximises the
cross-correlation and shifts the beam onto the reference first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vbcli.audio import resample
from vbcli.errors import BeamformError

PESQ_RATE = 16000
QUALITY_BLOCK_S = 15.0


def quality_blocks(n: int, sample_rate: int) -> list[tuple[int, int]]:
    """``[a, b)`` ranges splitting ``n`` samples into equal blocks of about ``QUALITY_BLOCK_S``."""
    count = max(1, int(round(n / (QUALITY_BLOCK_S * sample_rate))))
    edges = np.linspace(0, n, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def si_sdr(estimate: np.ndarray, reference: np.ndarray) -> float:
    """Scale-invariant SDR in dB of 1-D ``estimate`` against ``reference`` (same length)."""
    est = np.asarray(estimate, dtype=float)
    ref = np.asarray(reference, dtype=float)
    if est.shape != ref.shape:
        raise BeamformError(f"SI-SDR: lengths differ ({est.shape} vs {ref.shape})")
    est = est - est.mean()
    ref = ref - ref.mean()
    energy = float(ref @ ref)
    if energy == 0.0:
        raise BeamformError("SI-SDR: the reference is silent")
    target = (est @ ref) / energy * ref
    noise = est - target
    return float(10 * np.log10(max(float(target @ target), 1e-30) / max(float(noise @ noise), 1e-30)))


LAG_BLOCK = 1 << 18  # samples of the reference per block of lag_correlation (16.4 s at 16 kHz)


def lag_correlation(estimate: np.ndarray, reference: np.ndarray, max_lag: int) -> np.ndarray:
    """``c[L + max_lag] = sum_n e(n + L) r(n)`` for ``|L| <= max_lag`` (``e`` zero outside its samples),
    summed over blocks of ``LAG_BLOCK`` reference samples: memory of one block, not of the signals.
    Each block is correlated by FFT (scipy's "auto" picks the direct sum for so few lags, 13x slower
    on a 2**18-sample block; the two agree to about 1e-15 of the peak)."""
    import scipy.signal

    e = np.concatenate([np.zeros(max_lag), np.asarray(estimate, float), np.zeros(max_lag)])
    r = np.asarray(reference, float)
    corr = np.zeros(2 * max_lag + 1)
    for a in range(0, len(r), LAG_BLOCK):
        b = min(a + LAG_BLOCK, len(r))
        corr += scipy.signal.correlate(e[a:b + 2 * max_lag], r[a:b], mode="valid", method="fft")
    return corr


def best_lag(estimate: np.ndarray, reference: np.ndarray, max_lag: int) -> float:
    """Lag ``L`` (samples, |L| <= max_lag) maximising ``sum_n e(n + L) r(n)``: the beam lags by ``L``.

    The integer peak of the cross-correlation is refined to a fraction of a
    sample by a parabola through it and its neighbours (beams aligned on
    another microphone, like BeamformIt's, are off by fractional delays).
    """
    n = min(len(estimate), len(reference))
    corr = lag_correlation(estimate[:n], reference[:n], max_lag)
    mid = max_lag
    lo, hi = max(0, mid - (n - 1)), min(len(corr), mid + n)
    k = int(np.argmax(corr[lo:hi]) + lo)
    frac = 0.0
    if lo < k < hi - 1:
        a, b, c = corr[k - 1], corr[k], corr[k + 1]
        den = a - 2 * b + c
        if den < 0:
            frac = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    return float(k - mid) if abs(frac) < 0.05 else k - mid + frac  # whole-sample lags stay exact


def align(estimate: np.ndarray, reference: np.ndarray, max_lag: int) -> tuple[np.ndarray, float]:
    """``estimate`` advanced by its best (fractional) lag, same length as ``reference``."""
    from vbcli.dsp.delay import shift

    lag = best_lag(estimate, reference, max_lag)
    n = len(reference)
    est = np.zeros(n)
    m = min(n, len(estimate))
    est[:m] = estimate[:m]
    if lag == int(lag):
        whole = int(lag)
        out = np.zeros(n)
        if whole >= 0:
            out[: n - whole] = est[whole:]
        else:
            out[-whole:] = est[: n + whole]
        return out, lag
    return shift(est[None], np.array([-lag]))[0], lag


SHIFT_MARGIN = 4096  # samples either side of a segment shifted on its own (align_segments)


def align_segments(estimate: np.ndarray, reference: np.ndarray, max_lag: int,
                   segments: list[tuple[int, int]]) -> tuple[np.ndarray, float]:
    """The samples of ``segments`` (clipped to the reference, concatenated) of ``estimate`` advanced by
    its best lag over the whole signals.  A fractional lag is applied to each segment with
    ``SHIFT_MARGIN`` samples of context either side (memory of one segment, not of the signal; the
    band-limited shift's tails beyond the margin, below 1e-4 of a sample's value, are dropped);
    whole-sample lags are exact."""
    from vbcli.dsp.delay import shift

    lag = best_lag(estimate, reference, max_lag)
    n = len(reference)
    est = np.zeros(n + 2 * SHIFT_MARGIN)
    m = min(n, len(estimate))
    est[SHIFT_MARGIN:SHIFT_MARGIN + m] = estimate[:m]
    whole = int(np.floor(lag))
    frac = lag - whole
    parts = []
    for a, b in segments:
        a, b = max(a, 0), min(b, n)
        if b <= a:
            continue
        if frac == 0.0:
            lo = SHIFT_MARGIN + a + whole
            parts.append(est[max(lo, 0):max(lo + b - a, 0)] if lo >= 0 else
                         np.concatenate([np.zeros(-lo), est[:lo + b - a]]))
            continue
        lo = a + whole  # est index (unpadded) of the segment's first sample, before the fraction
        piece = est[max(lo, 0):lo + b - a + 2 * SHIFT_MARGIN]
        if lo < 0:
            piece = np.concatenate([np.zeros(-lo), piece])
        parts.append(shift(piece[None], np.array([-frac]))[0][SHIFT_MARGIN:SHIFT_MARGIN + b - a])
    return (np.concatenate(parts) if parts else np.zeros(0)), lag


@dataclass(frozen=True)
class Scores:
    si_sdr_db: float
    pesq_mos: float
    stoi: float
    lag_samples: float


def score(
    estimate: np.ndarray,
    reference: np.ndarray,
    sample_rate: int,
    segments: list[tuple[int, int]] | None = None,
    max_lag_s: float = 0.01,
) -> Scores:
    """SI-SDR, PESQ and STOI of ``estimate`` vs ``reference`` (1-D, same rate).

    ``segments`` (sample ranges), when given, restrict the scores to the
    speech parts (concatenated).  The alignment lag is found on the whole
    signals.
    """
    from pesq import pesq as pesq_fn
    from pystoi import stoi as stoi_fn

    if min(len(estimate), len(reference)) < sample_rate // 4:
        raise BeamformError(f"too little audio to score ({min(len(estimate), len(reference))} samples at "
                            f"{sample_rate} Hz)")
    ref = np.asarray(reference, float)
    if segments:
        est, lag = align_segments(np.asarray(estimate, float), ref, int(max_lag_s * sample_rate), segments)
        ref = np.concatenate([ref[max(a, 0):min(b, len(ref))] for a, b in segments])
    else:
        est, lag = align(np.asarray(estimate, float), ref, int(max_lag_s * sample_rate))
    if len(ref) < sample_rate // 4:
        raise BeamformError(f"too little speech to score ({len(ref)} samples at {sample_rate} Hz)")
    sdr = si_sdr(est, ref)
    blocks = quality_blocks(len(ref), sample_rate)
    mos, intel = [], []
    for a, b in blocks:
        est16, ref16 = resample(est[a:b], sample_rate, PESQ_RATE), resample(ref[a:b], sample_rate, PESQ_RATE)
        try:
            mos.append(float(pesq_fn(PESQ_RATE, ref16, est16, "wb")))
        except Exception as exc:  # the pesq package raises its own error types
            raise BeamformError(f"PESQ failed on samples {a}-{b} of the scored audio: {exc}") from exc
        intel.append(float(stoi_fn(ref[a:b], est[a:b], sample_rate, extended=False)))
    if len(blocks) == 1:
        return Scores(sdr, mos[0], intel[0], lag)
    weights = [b - a for a, b in blocks]
    return Scores(sdr, float(np.average(mos, weights=weights)), float(np.average(intel, weights=weights)), lag)
