"""Audio to utterances: cut by reference segments, or find speech by energy.

``AudioSource`` is one channel of a WAV file (or of WAV bytes read from
stdin), read by sample ranges so that memory stays flat in the length of
the recording.  ``cut_by_segments`` turns Kaldi segments (seconds from
audio sample 0) into sample ranges widened by a collar and clipped to the
audio.  ``cut_by_energy`` is the fallback without segments: 10 ms frame
energies, a threshold between the noise floor and the speech level, gaps
and blips smoothed away, then the speech regions matched in order to the
references (closest regions merged, longest split at their quietest frame
until the counts agree), which is why its results are marked unreliable.
"""

from __future__ import annotations

import hashlib
import io
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from vbcli.asr.refs import Utterance
from vbcli.audio import check_finite, resample, unreadable
from vbcli.errors import AudioFormatError, ScoreError
from vbcli.fsio import sha256_file

DECODER_RATE_HZ = 16000
END_TOLERANCE_S = 0.005  # a segment may end this much after the last sample
HOP_S = 0.01


@dataclass(frozen=True)
class Cut:
    """An utterance's stretch of audio: samples ``[start, stop)``."""

    id: str
    start: int
    stop: int


class AudioSource:
    """One channel of a WAV file (``-``: WAV bytes from stdin), read by sample ranges."""

    def __init__(self, path: str | os.PathLike[str], channel: int | None = None) -> None:
        self.name = "<stdin>" if str(path) == "-" else str(path)
        self._data: bytes | None = None
        if str(path) == "-":
            self._data = sys.stdin.buffer.read()
            self.sha256 = hashlib.sha256(self._data).hexdigest()
        else:
            if not Path(path).is_file():
                raise AudioFormatError(f"{path}: audio file not found")
            self.sha256 = sha256_file(path)
        self._path = path
        with self._open() as f:
            self.rate = int(f.samplerate)
            self.samples = int(f.frames)
            self.channels = int(f.channels)
        if channel is None:
            if self.channels > 1:
                raise ScoreError(
                    f"{self.name}: has {self.channels} channels, one is scored at a time",
                    hint="choose one with --channel N (1-based)",
                )
            channel = 0
        if not 0 <= channel < self.channels:
            raise ScoreError(
                f"{self.name}: has {self.channels} channel(s), there is no channel {channel + 1}",
                hint=f"--channel takes 1 to {self.channels}",
            )
        self.channel = channel

    def _open(self) -> sf.SoundFile:
        try:
            if self._data is not None:
                return sf.SoundFile(io.BytesIO(self._data))
            return sf.SoundFile(str(self._path))
        except (RuntimeError, sf.LibsndfileError) as exc:
            raise unreadable(self.name, exc) from exc

    @property
    def duration_s(self) -> float:
        return self.samples / self.rate

    def read(self, start: int, stop: int) -> np.ndarray:
        """Samples ``[start, stop)`` of the channel as float64 in [-1, 1)."""
        with self._open() as f:
            f.seek(start)
            data = f.read(stop - start, dtype="float64", always_2d=True)
        signal = np.ascontiguousarray(data[:, self.channel])
        check_finite(signal[None], self.name, start, self.rate)
        return signal

    def blocks(self, block: int) -> Iterator[np.ndarray]:
        with self._open() as f:
            start = 0
            for chunk in f.blocks(blocksize=block, dtype="float64", always_2d=True):
                check_finite(chunk[:, self.channel][None], self.name, start, self.rate)
                start += len(chunk)
                yield chunk[:, self.channel]

    def pcm16(self, cut: Cut) -> np.ndarray:
        """The cut as 16 kHz mono int16, the decoders' input."""
        return to_pcm16(self.read(cut.start, cut.stop), self.rate)


def to_pcm16(signal: np.ndarray, rate: int) -> np.ndarray:
    """Float samples at ``rate`` Hz -> int16 at 16 kHz (polyphase resampling when needed)."""
    x = resample(signal, rate, DECODER_RATE_HZ)
    return np.clip(np.round(x * 32768.0), -32768, 32767).astype(np.int16)


def cut_by_segments(utts: Sequence[Utterance], rate: int, samples: int, collar_s: float, where: str = "") -> list[Cut]:
    """Sample ranges of timed utterances, widened by ``collar_s`` and clipped to the audio."""
    duration = samples / rate
    past = [u for u in utts if u.end_s is not None and u.end_s > duration + END_TOLERANCE_S]
    if past:
        shown = ", ".join(f"{u.id} ({u.end_s:.3f} s)" for u in past[:5])
        raise ScoreError(
            f"{where}: {len(past)} segment(s) end after the audio ({duration:.3f} s): {shown}"
            + (" ..." if len(past) > 5 else ""),
            hint="are these the references of this recording? segments are seconds from audio sample 0",
        )
    cuts = []
    for u in utts:
        if u.start_s is None or u.end_s is None:
            raise ScoreError(f"{where}: utterance {u.id} has no time span")
        start = max(0, int(round((u.start_s - collar_s) * rate)))
        stop = min(samples, int(round((u.end_s + collar_s) * rate)))
        cuts.append(Cut(u.id, start, stop))
    return cuts


def frame_energies_db(blocks: Iterator[np.ndarray], hop: int) -> np.ndarray:
    """Mean-square energy (dB re full scale) of consecutive ``hop``-sample frames."""
    out: list[np.ndarray] = []
    rest = np.zeros(0)
    for block in blocks:
        x = np.concatenate([rest, block])
        k = x.size // hop
        if k:
            frames = x[: k * hop].reshape(k, hop)
            out.append(10.0 * np.log10(np.mean(frames**2, axis=1) + 1e-10))
        rest = x[k * hop :]
    if rest.size:
        out.append(10.0 * np.log10(np.array([np.mean(rest**2) + 1e-10])))
    return np.concatenate(out) if out else np.zeros(0)


def speech_regions(
    energy_db: np.ndarray, min_speech: int = 25, min_silence: int = 30, margin_db: float = 6.0
) -> list[tuple[int, int]]:
    """Runs of speech frames ``[start, stop)``: above a threshold between floor and speech level.

    The threshold is ``floor + max(margin_db, 0.3 (level - floor))`` with the
    10th and 99th percentiles as floor and level; gaps shorter than
    ``min_silence`` frames are bridged and runs shorter than ``min_speech``
    frames dropped.
    """
    if energy_db.size == 0:
        return []
    floor, level = np.percentile(energy_db, [10, 99])
    active = energy_db > floor + max(margin_db, 0.3 * (level - floor))
    edges = np.diff(np.concatenate([[0], active.astype(np.int8), [0]]))
    runs = list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))
    merged: list[tuple[int, int]] = []
    for start, stop in runs:
        if merged and start - merged[-1][1] < min_silence:
            merged[-1] = (merged[-1][0], stop)
        else:
            merged.append((start, stop))
    return [(a, b) for a, b in merged if b - a >= min_speech]


def match_regions(regions: list[tuple[int, int]], energy_db: np.ndarray, count: int) -> list[tuple[int, int]]:
    """Merge the closest neighbours, or split the longest region at its quietest frame, to ``count`` regions."""
    out = sorted(regions)
    while len(out) > count:
        gaps = [out[i + 1][0] - out[i][1] for i in range(len(out) - 1)]
        i = int(np.argmin(gaps))
        out[i : i + 2] = [(out[i][0], out[i + 1][1])]
    while 0 < len(out) < count:
        i = int(np.argmax([b - a for a, b in out]))
        a, b = out[i]
        lo, hi = a + (b - a) // 10 + 1, b - (b - a) // 10 - 1
        if hi <= lo:
            break
        split = lo + int(np.argmin(energy_db[lo:hi]))
        out[i : i + 1] = [(a, split), (split, b)]
    return out


def cut_by_energy(source: AudioSource, utts: Sequence[Utterance], collar_s: float) -> list[Cut]:
    """Cuts for untimed references from an energy segmentation (less reliable)."""
    hop = max(1, int(round(HOP_S * source.rate)))
    energy = frame_energies_db(source.blocks(hop * 1000), hop)
    regions = match_regions(speech_regions(energy), energy, len(utts))
    if len(regions) != len(utts):
        raise ScoreError(
            f"{source.name}: found {len(regions)} speech region(s) for {len(utts)} reference utterance(s)",
            hint="give the references' segments (a Kaldi segments file or an STM file)",
        )
    collar = int(round(collar_s * source.rate))
    return [
        Cut(u.id, max(0, a * hop - collar), min(source.samples, b * hop + collar))
        for u, (a, b) in zip(utts, regions, strict=True)
    ]
