"""A streaming energy voice-activity detector for one channel's STFT frames.

Frame energy ``e_t`` in dB is compared with a noise floor that follows the
energy down at once and rises slowly (``rise_db_s``), so it sits on the
pauses between words; a frame is speech when ``e_t > floor + threshold_db``
and stays speech for ``hangover_s`` after the last such frame (word tails).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VadConfig:
    threshold_db: float = 6.0
    rise_db_s: float = 3.0
    hangover_s: float = 0.25


class EnergyVad:
    """Feed frame energies in order with ``update``; get a speech mask back."""

    def __init__(self, frame_rate_hz: float, config: VadConfig | None = None) -> None:
        self.config = config or VadConfig()
        self.rise = self.config.rise_db_s / frame_rate_hz
        self.hang = int(round(self.config.hangover_s * frame_rate_hz))
        self.floor: float | None = None
        self.since_speech = self.hang + 1

    def update(self, energy: np.ndarray) -> np.ndarray:
        """``energy`` (B,) linear power per frame -> (B,) bool, True = target speech."""
        e_db = 10 * np.log10(np.maximum(np.asarray(energy, dtype=float), 1e-20))
        out = np.zeros(e_db.shape, dtype=bool)
        for i, e in enumerate(e_db):
            self.floor = e if self.floor is None else min(e, self.floor + self.rise)
            if e > self.floor + self.config.threshold_db:
                self.since_speech = 0
            else:
                self.since_speech += 1
            out[i] = self.since_speech <= self.hang
        return out
