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


class BlockStream(Protocol):
    """A beam computed block by block (``FrameStream``, ``vbcli.dsp.beamformit_stream.BeamformItStream``):
    frame ``t`` is steered at sample ``t * hop + first_steer``."""

    fed: int  # input samples fed
    next_frame: int  # the first frame not processed yet
    emitted: int  # output samples returned
    first_steer: int

    def feed(self, block: np.ndarray) -> None: ...

    def run(self, limit: int | None = None) -> np.ndarray: ...

    def finish(self) -> np.ndarray: ...


def checked_block(block: np.ndarray, channels: int, finished: bool) -> np.ndarray:
    """``block`` as an array of ``(channels, n)`` samples, fed to a stream not finished (else ``ValueError``)."""
    if finished:
        raise ValueError("the stream is finished")
    block = np.asarray(block)
    if block.ndim != 2 or block.shape[0] != channels:
        raise ValueError(f"expected ({channels}, n) samples, got {block.shape}")
    return block


class FrameStream:
    """The frame engine fed block by block: frames -> ``fn`` -> overlap-add, with its state kept.

    ``feed`` appends ``(C, n)`` input samples; ``run`` processes every frame
    whose input is complete (up to ``limit`` frames: a steering that is not
    known yet holds them back) and returns the output samples that no later
    frame changes; ``finish`` processes the last frames (zeros after the
    input, as ``process`` reads them) and returns the rest, so the output has
    the input's length.  Frames are added into the output one at a time in
    frame order, so the output does not depend on how the input was cut into
    blocks (``process`` is this class fed from a ``Reader``).  Memory is
    bounded by ``batch`` frames and one block.
    """

    first_steer = 0  # frame t is centred (and steered) on sample t * hop

    def __init__(self, channels: int, framing: Framing, fn: BatchFn, batch: int = 256) -> None:
        self.channels = int(channels)
        self.framing = framing
        self.fn = fn
        self.batch = max(1, int(batch))
        self.hop, self.length = framing.hop, framing.frame_len
        self.half = self.length // 2
        self.ana, self.synth = framing.windows()
        self.origin0 = -self.half - framing.offset  # output position of frame 0's first FFT sample
        self._in = np.zeros((self.channels, self.half), dtype=framing.dtype)  # input from sample -half
        self._in_start = -self.half
        self._acc: np.ndarray | None = None  # output accumulator from sample self._acc_start
        self._acc_start = self.origin0
        self._frames_buf = np.zeros((self.channels, self.batch, framing.nfft), dtype=framing.dtype)
        self.fed = 0  # input samples fed
        self.next_frame = 0  # the first frame not processed yet
        self.emitted = 0  # output samples returned
        self.finished = False

    def feed(self, block: np.ndarray) -> None:
        """Append ``(C, n)`` input samples."""
        block = checked_block(block, self.channels, self.finished)
        if self.fed == 0 and self._in.dtype != block.dtype and block.dtype.kind == "f":
            self._in = self._in.astype(block.dtype)  # frames are windowed from the input's own precision
        self._in = np.concatenate([self._in, block.astype(self._in.dtype, copy=False)], axis=1)
        self.fed += block.shape[1]

    def complete_frames(self) -> int:
        """How many frames (from frame 0) have all their input."""
        return max(0, (self.fed + self.half - self.length) // self.hop + 1)

    def run(self, limit: int | None = None) -> np.ndarray:
        """Process the frames that have their input (below frame ``limit``); the output now final."""
        stop = self.complete_frames() if limit is None else min(limit, self.complete_frames())
        self._process(stop)
        return self._emit(min(self.fed, self.next_frame * self.hop + self.origin0))

    def finish(self) -> np.ndarray:
        """Process every remaining frame (zeros after the input); the rest of the output."""
        total = self.framing.n_frames(self.fed)
        need = (total - 1) * self.hop - self.half + self.length  # the last frame's end
        if need > self._in_start + self._in.shape[1]:
            extra = need - (self._in_start + self._in.shape[1])
            self._in = np.concatenate([self._in, np.zeros((self.channels, extra), self._in.dtype)], axis=1)
        self._process(total)
        self.finished = True
        return self._emit(self.fed)

    def _process(self, stop: int) -> None:
        hop, length, nfft, pad = self.hop, self.length, self.framing.nfft, self.framing.offset
        while self.next_frame < stop:
            t0 = self.next_frame
            t1 = min(stop, t0 + self.batch)
            b = t1 - t0
            a = t0 * hop - self.half - self._in_start
            chunk = self._in[:, a : a + (b - 1) * hop + length]
            segs = np.lib.stride_tricks.sliding_window_view(chunk, length, axis=1)[:, ::hop][:, :b]
            frames = self._frames_buf[:, :b]
            np.multiply(segs, self.ana, out=frames[:, :, pad : pad + length], casting="same_kind")
            spec = scipy.fft.rfft(frames, axis=-1, workers=1)
            out = scipy.fft.irfft(self.fn(spec, np.arange(t0, t1)), n=nfft, axis=-1, workers=1)
            if self.synth is not None:
                out *= self.synth
            first = t0 * hop + self.origin0
            end = (t1 - 1) * hop + self.origin0 + nfft
            if self._acc is None:
                self._acc = np.zeros((out.shape[0], 0), dtype=out.dtype)
                self._acc_start = first
            have = self._acc_start + self._acc.shape[1]
            if end > have:
                self._acc = np.concatenate([self._acc, np.zeros((out.shape[0], end - have), self._acc.dtype)], axis=1)
            for i in range(b):
                p = first + i * hop - self._acc_start
                self._acc[:, p : p + nfft] += out[:, i]
            self.next_frame = t1
            # input no later frame reads: drop it
            keep = t1 * hop - self.half - self._in_start
            if keep > 0:
                self._in = self._in[:, keep:]
                self._in_start += keep

    def _emit(self, upto: int) -> np.ndarray:
        k = 1 if self._acc is None else self._acc.shape[0]
        a = max(self.emitted, 0)
        if self._acc is None or upto <= a:
            return np.zeros((k, 0), dtype=np.float32 if self._acc is None else self._acc.dtype)
        lo, hi = a - self._acc_start, upto - self._acc_start
        block = self._acc[:, lo:hi].copy()
        self._acc = self._acc[:, hi:]
        self._acc_start = upto
        self.emitted = upto
        return block


def process(
    reader: Reader,
    framing: Framing,
    fn: BatchFn,
    batch: int = 256,
    progress: Callable[[float, float | None], None] | None = None,
) -> Iterator[np.ndarray]:
    """Run ``fn`` over every frame of ``reader``; yield ``(K, n)`` output blocks covering ``[0, N)``.

    The frames' windows overlap-add to unity, so an ``fn`` that passes one
    channel through returns the input unchanged.  ``FrameStream`` fed with
    the reader's samples, ``batch`` frames' worth at a time.
    """
    n = reader.n_samples
    stream = FrameStream(reader.channels, framing, fn, batch)
    step = batch * framing.hop
    for a in range(0, n, step):
        stream.feed(reader.read(a, min(n, a + step)))
        block = stream.run()
        if block.shape[1]:
            yield block
        if progress is not None:
            progress(stream.emitted, n)
    block = stream.finish()
    if block.shape[1]:
        yield block
    if progress is not None:
        progress(n, n)


def collect(blocks: Iterator[np.ndarray]) -> np.ndarray:
    """Concatenate streamed blocks (tests and short signals)."""
    parts = list(blocks)
    return np.concatenate(parts, axis=1) if parts else np.zeros((1, 0))
