"""Zelinski / McCowan multichannel Wiener post-filter.

Given the time-aligned channels ``a_i`` of a beamformer and its output
``y``, estimate per STFT bin the speech PSD as the mean cross-spectrum of
the channel pairs and the input PSD as the mean auto-spectrum, with
recursive averaging over frames:

    H = (2 / (C (C - 1))) sum_{i<j} Re Phi_ij  /  ((1 / C) sum_i Phi_ii),

clipped to ``[floor, 1]``, and output ``H y``.  It assumes a diffuse or
spatially white noise field (uncorrelated between microphones).
Refs: Zelinski, ICASSP 1988; McCowan & Bourlard, IEEE TSAP 11(6), 2003
(who replace the zero-coherence model by a diffuse one; this is the
Zelinski form, which the close-spaced Kinect array favours less at low
frequencies).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vbcli.dsp.ola import Framing, process


@dataclass(frozen=True)
class PostfilterConfig:
    frame_len: int = 512
    smooth_s: float = 0.05  # time constant of the spectral averages (s)
    floor: float = 0.1  # gain floor (-20 dB)


class StreamReader:
    """A ``Reader`` over a stream of in-order ``(K, n)`` blocks (reads must move forward)."""

    def __init__(self, blocks: Iterator[np.ndarray], n_samples: int, channels: int, sample_rate: int) -> None:
        self._blocks = blocks
        self.n_samples, self.channels, self.sample_rate = n_samples, channels, sample_rate
        self._buf = np.zeros((channels, 0))
        self._start = 0

    def read(self, start: int, stop: int) -> np.ndarray:
        want = min(stop, self.n_samples)
        while self._start + self._buf.shape[1] < want:
            block = next(self._blocks)
            self._buf = np.concatenate([self._buf, block], axis=1) if self._buf.size else block
        keep = max(0, start - self._start)
        self._buf = self._buf[:, keep:]
        self._start += keep
        out = np.zeros((self.channels, stop - start), dtype=self._buf.dtype)
        a, b = max(start, self._start), min(stop, self._start + self._buf.shape[1])
        if b > a:
            out[:, a - start : b - start] = self._buf[:, a - self._start : b - self._start]
        return out


def postfilter(
    blocks: Iterator[np.ndarray],
    n_samples: int,
    sample_rate: int,
    channels: int,
    config: PostfilterConfig | None = None,
    gains: list[np.ndarray] | None = None,
) -> Iterator[np.ndarray]:
    """``(1 + C, n)`` blocks (beam, aligned channels) -> ``(1, n)`` post-filtered beam blocks."""
    cfg = config or PostfilterConfig()
    hop = cfg.frame_len // 2
    framing = Framing(hop=hop, frame_len=cfg.frame_len, pad=0, analysis="sqrt-hann")
    alpha = float(np.exp(-1.0 / (cfg.smooth_s * sample_rate / hop)))
    reader = StreamReader(blocks, n_samples, 1 + channels, sample_rate)
    state: dict[str, np.ndarray | None] = {"zi": None}

    def fn(spec: np.ndarray, frames: np.ndarray) -> np.ndarray:
        y, a = spec[0], spec[1:]
        auto = np.sum(np.abs(a) ** 2, axis=0)  # (B, F)
        cross = 0.5 * (np.abs(np.sum(a, axis=0)) ** 2 - auto)
        both = np.stack([auto, cross]).astype(np.float64)  # (2, B, F)
        prev = state["zi"]
        acc = both[:, 0, :].copy() if prev is None else prev
        sm = np.empty_like(both)
        for i in range(both.shape[1]):
            acc = alpha * acc + (1 - alpha) * both[:, i, :]
            sm[:, i, :] = acc
        state["zi"] = acc
        h = (2.0 / (channels - 1)) * sm[1] / np.maximum(sm[0], 1e-20)
        h = np.clip(h, cfg.floor, 1.0)
        if gains is not None:
            gains.append(h.astype(np.float32))
        return (h * y)[None]

    return process(reader, framing, fn, batch=128)
