"""Objective quality of a beam against the clean reference: SI-SDR, PESQ, STOI.

* SI-SDR (Le Roux et al., ICASSP 2019), dB: the reference scaled by
  ``alpha = <s_hat, s> / <s, s>`` is the target, the rest is distortion;
  both signals are made zero-mean first.
* PESQ (ITU-T P.862.2 wideband, the ``pesq`` package), MOS-LQO, at 16 kHz
  (other rates are resampled).
* STOI (Taal et al. 2011, the ``pystoi`` package), 0..1.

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


def best_lag(estimate: np.ndarray, reference: np.ndarray, max_lag: int) -> float:
    """Lag ``L`` (samples, |L| <= max_lag) maximising ``sum_n e(n + L) r(n)``: the beam lags by ``L``.

    The integer peak of the cross-correlation is refined to a fraction of a
    sample by a parabola through it and its neighbours (beams aligned on
    another microphone, like BeamformIt's, are off by fractional delays).
    """
    import scipy.signal

    n = min(len(estimate), len(reference))
    corr = scipy.signal.correlate(estimate[:n], reference[:n], mode="full", method="fft")
    mid = n - 1
    lo, hi = max(0, mid - max_lag), min(len(corr), mid + max_lag + 1)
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
    est, lag = align(np.asarray(estimate, float), np.asarray(reference, float), int(max_lag_s * sample_rate))
    ref = np.asarray(reference, float)
    if segments:
        idx = np.concatenate([np.arange(max(a, 0), min(b, len(ref))) for a, b in segments])
        est, ref = est[idx], ref[idx]
    if len(ref) < sample_rate // 4:
        raise BeamformError(f"too little speech to score ({len(ref)} samples at {sample_rate} Hz)")
    sdr = si_sdr(est, ref)
    est16, ref16 = resample(est, sample_rate, PESQ_RATE), resample(ref, sample_rate, PESQ_RATE)
    try:
        mos = float(pesq_fn(PESQ_RATE, ref16, est16, "wb"))
    except Exception as exc:  # the pesq package raises its own error types
        raise BeamformError(f"PESQ failed: {exc}") from exc
    intel = float(stoi_fn(ref, est, sample_rate, extended=False))
    return Scores(sdr, mos, intel, lag)
