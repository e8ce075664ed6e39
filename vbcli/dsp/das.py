"""Time-varying (weighted) delay-and-sum with exact fractional delays.

The steering (delays and weights per channel) is set once per analysis
window of ``hop`` samples (50 ms by default, as in the paper).  Window
``t`` is centred on sample ``t * hop``, where its steering is evaluated,
and covers ``[t hop - hop/2, t hop + hop/2)``.  Each frame of
``hop + crossfade`` samples is windowed (flat top, ``sin^2`` edges),
aligned in the frequency domain (exact fractional delays, zero-padded so
nothing wraps) and the frames overlap-add with complementary windows: at
each window boundary the output crossfades over ``crossfade`` samples from
one steering to the next, so a steering change makes neither a click nor
zipper noise, and a constant steering is exact.  ``crossfade = hop`` gives
Hann frames (the smoothest, twice the FFT work of ``hop / 4``).

``y(n) = sum_c w_c(n) x_c(n + tau_c(n))`` with ``tau_c`` the arrival delay
of channel ``c`` relative to the reference microphone in samples (positive
= lags, vbcli/geometry.py); the output is time-aligned with the reference
microphone.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from vbcli.dsp.delay import steering_phase
from vbcli.dsp.ola import BatchFn, Framing, Reader, process

SteeringFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``window start samples (B,) -> (delays (B, C) samples, weights (B, C))``."""


@dataclass(frozen=True)
class DasSteering:
    """The per-window steering that was applied (for the sidecar)."""

    start_sample: np.ndarray  # (T,) the sample where each window's steering holds exactly (t * hop)
    delays: np.ndarray  # (T, C) samples
    weights: np.ndarray  # (T, C)


def framing_for(hop: int, max_delay: float, crossfade: int | None = None) -> Framing:
    """Frames of ``hop + crossfade`` samples (default crossfade: ``hop``, i.e. Hann frames)."""
    xf = hop if crossfade is None else int(np.clip(crossfade, 1, hop))
    return Framing(hop=hop, frame_len=hop + xf, pad=int(np.ceil(max_delay)) + 16, analysis="taper")


def delay_and_sum(
    reader: Reader,
    hop: int,
    steering: SteeringFn,
    max_delay: float,
    crossfade: int | None = None,
    aligned: bool = False,
    record: list[DasSteering] | None = None,
    progress: Callable[[float, float | None], None] | None = None,
) -> Iterator[np.ndarray]:
    """Stream the beam: yields ``(1, n)`` blocks, or ``(1 + C, n)`` with ``aligned``.

    With ``aligned`` rows ``1..C`` are the time-aligned, weighted channels
    ``w_c x_c(n + tau_c)`` whose sum is row 0 (what a post-filter needs).
    ``max_delay`` bounds ``|tau|`` in samples (sets the zero padding);
    ``crossfade`` is the length in samples of the transition between two
    windows' steerings (1 .. hop; default hop: Hann crossfades).
    ``record``, when given, receives the steering of every window.
    """
    framing = framing_for(hop, max_delay, crossfade)
    fn = das_fn(hop, framing.nfft, steering, aligned, record)
    # with the aligned channels every block is C + 1 times larger: smaller batches keep memory low
    return process(reader, framing, fn, batch=64 if aligned else 256, progress=progress)


def das_fn(hop: int, nfft: int, steering: SteeringFn, aligned: bool = False,
           record: list[DasSteering] | None = None) -> BatchFn:
    """The frame function of ``delay_and_sum`` (for ``process`` or a ``FrameStream``)."""

    def fn(spec: np.ndarray, frames: np.ndarray) -> np.ndarray:
        delays, weights = steering(frames * hop)
        if record is not None:
            record.append(DasSteering(frames * hop, np.asarray(delays, float), np.asarray(weights, float)))
        # (C, B, F): weighted alignment of each channel
        phase = steering_phase(np.asarray(delays).T, nfft, gains=np.asarray(weights).T)
        chans = np.multiply(spec, phase, out=spec)  # spec is this batch's scratch
        beam = chans.sum(axis=0, keepdims=True)
        return np.concatenate([beam, chans]) if aligned else beam

    return fn


def merge_steering(parts: list[DasSteering]) -> DasSteering:
    return DasSteering(
        np.concatenate([p.start_sample for p in parts]),
        np.concatenate([p.delays for p in parts]),
        np.concatenate([p.weights for p in parts]),
    )
