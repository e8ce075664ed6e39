"""MVDR beamforming in the STFT domain, steered by the AOI.

For each STFT frame ``t`` and bin ``f``: far-field steering vector
``d_c = exp(-j 2 pi f tau_c)`` from the AOI (``tau_c`` from
vbcli.geometry.planar_delays, positive = lags the reference), noise
covariance ``R`` updated recursively, ``R <- a R + (1 - a) x x^H``, only in
frames the voice-activity detector (vbcli.dsp.vad, on the energy of the
delay-and-sum beam toward the AOI, which lifts the target over off-axis
noise) marks as silent, diagonal loading ``R + delta tr(R)/C I``, and

    w = R^-1 d / (d^H R^-1 d),      y = w^H x

(distortionless toward the AOI at the reference microphone, so the output
is time-aligned with it).  Before any noise frame ``R`` is white and the
beamformer is delay-and-sum.  Refs: Capon (1969); Van Trees, *Optimum
Array Processing* (2002), ch. 6; Souden et al. (2010) for the recursive
estimate.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from vbcli.dsp.delay import steering_phase
from vbcli.dsp.ola import BatchFn, Framing, Reader, process
from vbcli.dsp.vad import EnergyVad, VadConfig


@dataclass(frozen=True)
class MvdrConfig:
    frame_len: int = 512  # samples (32 ms at 16 kHz), hop = frame_len / 2
    forget_s: float = 1.0  # time constant of the noise covariance (s)
    loading: float = 0.1  # diagonal loading, fraction of tr(R)/C
    vad: VadConfig = field(default_factory=VadConfig)


def mvdr(
    reader: Reader,
    delays_fn: Callable[[np.ndarray], np.ndarray],
    config: MvdrConfig | None = None,
    aligned: bool = False,
    noise_mask: list[np.ndarray] | None = None,
    progress: Callable[[float, float | None], None] | None = None,
) -> Iterator[np.ndarray]:
    """Stream the MVDR beam: ``(1, n)`` blocks, or ``(1 + C, n)`` with the aligned channels.

    ``delays_fn``: sample indices (B,) -> (B, C) arrival delays in samples.
    ``noise_mask``, when given, receives the per-frame "noise" decisions.
    """
    framing, fn = mvdr_fn(reader.channels, reader.sample_rate, delays_fn, config, aligned, noise_mask)
    return process(reader, framing, fn, batch=128, progress=progress)


def mvdr_fn(
    n_ch: int, sample_rate: int, delays_fn: Callable[[np.ndarray], np.ndarray], config: MvdrConfig | None = None,
    aligned: bool = False, noise_mask: list[np.ndarray] | None = None,
) -> tuple[Framing, BatchFn]:
    """The framing and the frame function of ``mvdr`` (for ``process`` or a ``FrameStream``): the noise
    covariance and the VAD are state carried from frame to frame, so frames must come in order."""
    cfg = config or MvdrConfig()
    hop = cfg.frame_len // 2
    framing = Framing(hop=hop, frame_len=cfg.frame_len, pad=0, analysis="sqrt-hann")
    nfft = framing.nfft
    frame_rate = sample_rate / hop
    alpha = float(np.exp(-1.0 / (cfg.forget_s * frame_rate)))
    vad = EnergyVad(frame_rate, cfg.vad)
    eye = np.eye(n_ch)
    state = {"R": np.broadcast_to(eye * 1e-10, (framing.n_bins, n_ch, n_ch)).astype(np.complex128)}

    def fn(spec: np.ndarray, frames: np.ndarray) -> np.ndarray:
        x = spec.transpose(1, 2, 0).astype(np.complex128)  # (B, F, C)
        d = steering_phase(-delays_fn(frames * hop), nfft, "complex128").transpose(0, 2, 1)  # (B, F, C)
        ds = np.sum(x * d.conj(), axis=-1) / n_ch  # delay-and-sum toward the AOI (B, F)
        speech = vad.update(np.mean(np.abs(ds) ** 2, axis=1))
        if noise_mask is not None:
            noise_mask.append(~speech)
        outer = x[:, :, :, None] * x[:, :, None, :].conj()  # (B, F, C, C)
        covs = np.empty_like(outer)
        r = state["R"]
        for b in range(x.shape[0]):
            if not speech[b]:
                r = alpha * r + (1 - alpha) * outer[b]
            covs[b] = r
        state["R"] = r
        trace = np.real(np.trace(covs, axis1=2, axis2=3))[..., None, None] / n_ch
        loaded = covs + cfg.loading * trace * eye + 1e-12 * eye
        rinv_d = np.linalg.solve(loaded, d[..., None])[..., 0]
        w = rinv_d / np.sum(d.conj() * rinv_d, axis=-1, keepdims=True)
        beam = np.sum(w.conj() * x, axis=-1)  # (B, F)
        out = beam[None]
        if aligned:
            out = np.concatenate([out, (x * d.conj()).transpose(2, 0, 1) / n_ch])
        return out

    return framing, fn
