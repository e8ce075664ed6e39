"""Streaming frame processing: analysis frames -> spectra -> overlap-add.

One engine serves every frequency-domain method (delay-and-sum, MVDR, the
post-filter).  Frame ``t`` (``t = 0 .. ceil(N / hop)``) is centred on sample
``t * hop`` and spans ``frame_len`` samples; it is zero-padded by at least
``pad`` samples on each side before its FFT (``nfft >= frame_len + 2 pad``)
so that shifts of up to ``pad`` samples do not wrap.  The processed spectra are
inverse-transformed, multiplied by the synthesis window and overlap-added.
Frames are handled ``batch`` at a time, so memory is flat in the length of
the recording; output comes out in order, sample-aligned with the input.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import scipy.fft
import soundfile as sf

from vbcli.audio import check_finite, unreadable


class Reader(Protocol):
    """Random access to ``(channels, samples)`` audio; zeros outside ``[0, n_samples)``."""

    n_samples: int
    channels: int
    sample_rate: int

    def read(self, start: int, stop: int) -> np.ndarray: ...


class ArrayReader:
    """A ``Reader`` over an in-memory ``(channels, samples)`` array."""

    def __init__(self, signal: np.ndarray, sample_rate: int) -> None:
        self.signal = np.atleast_2d(np.asarray(signal, dtype=np.float64))
        self.channels, self.n_samples = self.signal.shape
        self.sample_rate = int(sample_rate)

    def read(self, start: int, stop: int) -> np.ndarray:
        out = np.zeros((self.channels, stop - start))
        a, b = max(start, 0), min(stop, self.n_samples)
        if b > a:
            out[:, a - start : b - start] = self.signal[:, a:b]
        return out


class FileReader:
    """A ``Reader`` over an audio file, read on demand (use as a context manager).

    Samples come as ``dtype`` (float32 by default: exact for 16-bit audio,
    and what the frame engine computes in).  A float file's samples are
    checked as they are read: a NaN or an infinity raises ``AudioFormatError``
    (``check_finite``).
    """

    def __init__(self, path: str | Path, dtype: str = "float32") -> None:
        self.path = Path(path)
        self.dtype = dtype
        try:
            self._handle = sf.SoundFile(str(self.path))
        except (RuntimeError, sf.LibsndfileError) as exc:
            raise unreadable(self.path, exc) from exc
        self.n_samples = int(self._handle.frames)
        self.channels = int(self._handle.channels)
        self.sample_rate = int(self._handle.samplerate)
        self._pcm16 = self._handle.subtype == "PCM_16"
        self._float = self._handle.subtype in ("FLOAT", "DOUBLE")

    def read(self, start: int, stop: int) -> np.ndarray:
        out = np.zeros((self.channels, stop - start), dtype=self.dtype)
        a, b = max(start, 0), min(stop, self.n_samples)
        if b > a:
            self._handle.seek(a)
            if self._pcm16:  # libsndfile's own float scaling of 16-bit PCM, done faster here
                raw = self._handle.read(b - a, dtype="int16", always_2d=True)
                view = out[:, a - start : a - start + raw.shape[0]]
                view[...] = raw.T
                view *= 1.0 / 32768
            else:
                data = self._handle.read(b - a, dtype=self.dtype, always_2d=True)
                if self._float:
                    check_finite(data.T, self.path, a, self.sample_rate)
                out[:, a - start : a - start + data.shape[0]] = data.T
        return out

    def close(self) -> None:
        self._handle.close()

    def __enter__(self) -> FileReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def periodic_hann(n: int) -> np.ndarray:
    """Periodic Hann window: copies shifted by ``n / 2`` sum to exactly 1."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)


def taper_window(length: int, hop: int) -> np.ndarray:
    """Flat top with ``sin^2`` edges of ``length - hop`` samples: copies ``hop`` apart sum to 1.

    ``length == 2 hop`` gives the periodic Hann window.
    """
    xf = length - hop
    if not 0 < xf <= hop:
        raise ValueError(f"frame of {length} samples cannot overlap-add at hop {hop}")
    w = np.ones(length)
    rise = np.sin(np.pi * np.arange(xf) / (2 * xf)) ** 2
    w[:xf] = rise
    w[length - xf + 1 :] = rise[1:][::-1]
    return w


@dataclass(frozen=True)
class Framing:
    """Frame layout: ``frame_len`` samples every ``hop``, padded by at least ``pad`` each side.

    ``analysis``: ``"taper"`` (analysis window only: flat top, ``sin^2``
    crossfades of ``frame_len - hop`` samples) or ``"sqrt-hann"`` (square
    root of the periodic Hann window for analysis and synthesis,
    ``frame_len == 2 hop``).
    """

    hop: int
    frame_len: int
    pad: int = 0
    analysis: str = "taper"
    dtype: str = "float32"

    @property
    def nfft(self) -> int:
        return int(scipy.fft.next_fast_len(self.frame_len + 2 * self.pad, real=True))

    @property
    def offset(self) -> int:
        """Zeros before the frame inside the FFT buffer."""
        return (self.nfft - self.frame_len) // 2

    @property
    def n_bins(self) -> int:
        return self.nfft // 2 + 1

    def n_frames(self, n_samples: int) -> int:
        return -(-n_samples // self.hop) + 1

    def windows(self) -> tuple[np.ndarray, np.ndarray | None]:
        if self.analysis == "taper":
            return taper_window(self.frame_len, self.hop).astype(self.dtype), None
        root = np.sqrt(periodic_hann(self.frame_len))
        synth = np.zeros(self.nfft)
        synth[self.offset : self.offset + self.frame_len] = root
        return root.astype(self.dtype), synth.astype(self.dtype)


BatchFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``(spectra (C, B, F), frame indices (B,)) -> output spectra (K, B, F)``."""


def process(
    reader: Reader,
    framing: Framing,
    fn: BatchFn,
    batch: int = 256,
    progress: Callable[[float, float | None], None] | None = None,
) -> Iterator[np.ndarray]:
    """Run ``fn`` over every frame of ``reader``; yield ``(K, n)`` output blocks covering ``[0, N)``.

    The frames' windows overlap-add to unity, so an ``fn`` that passes one
    channel through returns the input unchanged.
    """
    n = reader.n_samples
    hop, length, pad, nfft = framing.hop, framing.frame_len, framing.offset, framing.nfft
    half = length // 2
    ana, synth = framing.windows()
    total = framing.n_frames(n)
    carry: np.ndarray | None = None
    emitted = 0  # next output sample index to emit
    origin0 = -half - pad  # output position of frame 0's first FFT sample
    frames_buf = np.zeros((reader.channels, batch, nfft), dtype=framing.dtype)  # padding stays zero
    for t0 in range(0, total, batch):
        t1 = min(total, t0 + batch)
        b = t1 - t0
        chunk = reader.read(t0 * hop - half, (t1 - 1) * hop + half)
        segs = np.lib.stride_tricks.sliding_window_view(chunk, length, axis=1)[:, ::hop][:, :b]
        frames = frames_buf[:, :b]
        np.multiply(segs, ana, out=frames[:, :, pad : pad + length], casting="same_kind")
        spec = scipy.fft.rfft(frames, axis=-1, workers=1)
        out_spec = fn(spec, np.arange(t0, t1))
        out = scipy.fft.irfft(out_spec, n=nfft, axis=-1, workers=1)
        if synth is not None:
            out *= synth
        k = out.shape[0]
        buf = np.zeros((k, (b - 1) * hop + nfft), dtype=out.dtype)
        for i in range(b):
            buf[:, i * hop : i * hop + nfft] += out[:, i]
        if carry is not None:
            buf[:, : carry.shape[1]] += carry
        start = t0 * hop + origin0
        final = b * hop
        carry = buf[:, final:]
        block_start, block = start, buf[:, :final]
        yield from _clip(block, block_start, emitted, n)
        emitted = max(emitted, min(n, block_start + final))
        if progress is not None:
            progress(min(n, emitted), n)
    if carry is not None:
        yield from _clip(carry, total * hop + origin0, emitted, n)


def _clip(block: np.ndarray, start: int, emitted: int, n: int) -> Iterator[np.ndarray]:
    a = max(start, emitted, 0)
    b = min(start + block.shape[1], n)
    if b > a:
        yield block[:, a - start : b - start]


def collect(blocks: Iterator[np.ndarray]) -> np.ndarray:
    """Concatenate streamed blocks (tests and short signals)."""
    parts = list(blocks)
    return np.concatenate(parts, axis=1) if parts else np.zeros((1, 0))
