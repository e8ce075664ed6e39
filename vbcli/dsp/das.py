"""Time-varying (weighted) delay-and-sum with exact fractional delays.

The steering (delays and weights per channel) is set once per analysis
window of ``hop`` samples (50 ms by default, as in the paper).  Window
``t`` is steered exactly at sample ``t * hop``; between ``t * hop`` and
``(t + 1) * hop`` the output crossfades from steering ``t`` to ``t + 1``:
each frame of ``2 hop`` samples is Hann-windowed, aligned in the frequency
domain (exact fractional delays, zero-padded so nothing wraps) and the
frames overlap-add with complementary windows, so a steering change makes
neither a click nor zipper noise, and a constant steering is exact.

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
from vbcli.dsp.ola import Framing, Reader, process

SteeringFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``window start samples (B,) -> (delays (B, C) samples, weights (B, C))``."""


@dataclass(frozen=True)
class DasSteering:
    """The per-window steering that was applied (for the sidecar)."""

    start_sample: np.ndarray  # (T,)
    delays: np.ndarray  # (T, C) samples
    weights: np.ndarray  # (T, C)


def framing_for(hop: int, max_delay: float) -> Framing:
    return Framing(hop=hop, frame_len=2 * hop, pad=int(np.ceil(max_delay)) + 16, analysis="hann")


def delay_and_sum(
    reader: Reader,
    hop: int,
    steering: SteeringFn,
    max_delay: float,
    aligned: bool = False,
    record: list[DasSteering] | None = None,
    progress: Callable[[float, float | None], None] | None = None,
) -> Iterator[np.ndarray]:
    """Stream the beam: yields ``(1, n)`` blocks, or ``(1 + C, n)`` with ``aligned``.

    With ``aligned`` rows ``1..C`` are the time-aligned, weighted channels
    ``w_c x_c(n + tau_c)`` whose sum is row 0 (what a post-filter needs).
    ``max_delay`` bounds ``|tau|`` in samples (sets the zero padding).
    ``record``, when given, receives the steering of every window.
    """
    framing = framing_for(hop, max_delay)
    nfft = framing.nfft

    def fn(spec: np.ndarray, frames: np.ndarray) -> np.ndarray:
        delays, weights = steering(frames * hop)
        if record is not None:
            record.append(DasSteering(frames * hop, np.asarray(delays, float), np.asarray(weights, float)))
        phase = steering_phase(delays, nfft)  # (B, C, F)
        phase *= np.asarray(weights, dtype=np.float32)[:, :, None]
        chans = spec * phase.transpose(1, 0, 2)  # (C, B, F)
        beam = chans.sum(axis=0, keepdims=True)
        return np.concatenate([beam, chans]) if aligned else beam

    return process(reader, framing, fn, progress=progress)


def merge_steering(parts: list[DasSteering]) -> DasSteering:
    return DasSteering(
        np.concatenate([p.start_sample for p in parts]),
        np.concatenate([p.delays for p in parts]),
        np.concatenate([p.weights for p in parts]),
    )
