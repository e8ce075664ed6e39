"""Audio file I/O with the one array convention: ``(channels, samples)``.

Block readers and writers keep memory flat in the recording's length.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf

from vbcli.errors import AudioFormatError, OutputWriteError
from vbcli.fsio import atomic_path, shown_path

SUBTYPES = {"int16": "PCM_16", "pcm16": "PCM_16", "PCM_16": "PCM_16", "float": "FLOAT", "FLOAT": "FLOAT",
            "PCM_24": "PCM_24", "PCM_32": "PCM_32", "DOUBLE": "DOUBLE"}


def soundfile_reason(exc: BaseException) -> str:
    """What libsndfile says went wrong, without the file object or path soundfile puts before it."""
    if isinstance(exc, sf.LibsndfileError):
        return exc.error_string
    text = str(exc)
    return text.split(": ", 1)[1] if text.startswith("Error opening ") and ": " in text else text


def unreadable(where: object, exc: BaseException) -> AudioFormatError:
    """The error for audio at ``where`` (a path, or the user's name for it) that soundfile cannot read."""
    return AudioFormatError(f"{shown_path(str(where))}: not a readable audio file: {soundfile_reason(exc)}")


def check_finite(block: np.ndarray, path: str | os.PathLike[str], start: int, sample_rate: int) -> None:
    """Refuse a ``(channels, n)`` block of the file ``path`` (from sample ``start``) with a NaN or an
    infinity in it: naming the first one's channel and sample, and what usually causes it."""
    bad = ~np.isfinite(block)
    if not bad.any():
        return
    ch, i = (int(v[0]) for v in np.nonzero(bad))
    first = start + i
    raise AudioFormatError(
        f"{shown_path(str(path))}: channel {ch + 1}, sample {first} ({first / sample_rate:.3f} s) is {block[ch, i]}: "
        f"the audio has non-finite samples ({int(bad.sum())} in samples {start}..{start + block.shape[1] - 1})",
        hint="float audio with NaN or infinities is damaged or was decoded with the wrong sample format "
             "(e.g. extract --audio-format f32le on 16-bit data); re-extract it and check the take with "
             "`vbeam validate`",
    )


def audio_info(path: str | os.PathLike[str]) -> sf._SoundFileInfo:
    try:
        return sf.info(str(path))
    except (RuntimeError, sf.LibsndfileError) as exc:
        raise unreadable(path, exc) from exc


def read_audio(
    path: str | os.PathLike[str], start: int = 0, stop: int | None = None, dtype: str = "float64"
) -> tuple[np.ndarray, int]:
    """Samples ``[start, stop)`` as ``(channels, samples)`` floats in [-1, 1), and the rate in Hz
    (``AudioFormatError`` for a NaN or an infinity in a float file: :func:`check_finite`)."""
    try:
        data, rate = sf.read(str(path), start=start, stop=stop, dtype=dtype, always_2d=True)
    except (RuntimeError, sf.LibsndfileError) as exc:
        raise unreadable(path, exc) from exc
    signal = np.ascontiguousarray(data.T)
    check_finite(signal, path, start, int(rate))
    return signal, int(rate)


def iter_blocks(
    path: str | os.PathLike[str], block: int, overlap: int = 0, dtype: str = "float64"
) -> Iterator[np.ndarray]:
    """Consecutive ``(channels, block)`` blocks (the last may be shorter), each ``overlap`` samples into the last.

    Read until the decoder returns no more: the file's stated length
    (``SoundFile.frames``) is only an estimate for some formats (MP3
    without a Xing header), and ``SoundFile.blocks`` trusts it, padding a
    long estimate with stale buffer contents.  (libsndfile itself stops
    at a short estimate: ``vbcli.bag.mp3.lead_frame`` makes it long.)
    """
    try:
        handle = sf.SoundFile(str(path))
    except (RuntimeError, sf.LibsndfileError) as exc:
        raise unreadable(path, exc) from exc
    with handle:
        buf = np.empty((block, handle.channels), dtype=dtype)
        kept = 0  # samples of the previous block at the start of buf
        position = 0  # of the first sample read next
        while True:
            try:
                got = len(handle.read(out=buf[kept:]))
            except (RuntimeError, sf.LibsndfileError) as exc:
                raise unreadable(path, exc) from exc
            if not got:
                return
            end = kept + got
            check_finite(buf[kept:end].T, path, position, handle.samplerate)
            position += got
            yield buf[:end].T.copy()  # a new array: buf is read into again
            kept = min(overlap, end)
            buf[:kept] = buf[end - kept:end]


def resample(signal: np.ndarray, rate: int, target: int) -> np.ndarray:
    """Polyphase resampling along the last axis from ``rate`` to ``target`` Hz (exact integer ratio)."""
    x = np.asarray(signal, dtype=np.float64)
    if int(rate) == int(target):
        return x
    g = math.gcd(int(rate), int(target))
    # imported here: scipy.signal takes 0.6 s to import, and most commands never resample
    from scipy.signal import resample_poly

    return resample_poly(x, int(target) // g, int(rate) // g, axis=-1)


def subtype_for(name: str) -> str:
    try:
        return SUBTYPES[name]
    except KeyError:
        raise AudioFormatError(
            f"unknown audio sample format {name!r}", hint=f"use one of {', '.join(sorted(set(SUBTYPES.values())))}"
        ) from None


class _OutputSoundFile(sf.SoundFile):
    """A SoundFile being written whose libsndfile errors name the output (not its temporary path)."""

    output = ""

    def _failed(self, exc: BaseException) -> OutputWriteError:
        return OutputWriteError(f"{shown_path(self.output)}: cannot write the audio: {soundfile_reason(exc)}",
                                hint="is the disk full, or a quota or file size limit reached? (df -h)")

    def write(self, data: Any) -> None:
        try:
            super().write(data)
        except (RuntimeError, sf.LibsndfileError) as exc:
            raise self._failed(exc) from exc

    def close(self) -> None:
        try:
            super().close()
        except (RuntimeError, sf.LibsndfileError) as exc:
            raise self._failed(exc) from exc


@contextlib.contextmanager
def audio_writer(
    path: str | os.PathLike[str], rate: int, channels: int, subtype: str = "PCM_16", overwrite: bool = False
) -> Iterator[sf.SoundFile]:
    """A SoundFile opened on a temporary path, renamed onto ``path`` when closed cleanly.

    Write ``(channels, n)`` blocks with ``handle.write(block.T)``.  A write that
    fails (a full disk) raises ``OutputWriteError`` naming ``path``.
    """
    final = Path(path)
    fmt = "FLAC" if final.suffix.lower() == ".flac" else "WAV"
    with atomic_path(final, overwrite) as tmp:
        try:
            handle = _OutputSoundFile(str(tmp), "w", samplerate=int(rate), channels=int(channels), subtype=subtype,
                                      format=fmt)
        except (RuntimeError, sf.LibsndfileError) as exc:
            raise OutputWriteError(f"{shown_path(str(final))}: cannot write the audio: {soundfile_reason(exc)}") \
                from exc
        handle.output = str(final)
        with handle:
            yield handle


def write_audio(
    path: str | os.PathLike[str], signal: np.ndarray, rate: int, subtype: str = "PCM_16", overwrite: bool = False
) -> None:
    """Write ``(channels, samples)`` (or 1-D mono) atomically."""
    sig = np.atleast_2d(np.asarray(signal))
    with audio_writer(path, rate, sig.shape[0], subtype, overwrite) as handle:
        handle.write(sig.T)
