"""MP3 audio in bags (audio_capture's default): count samples per packet, decode, splice gaps.

AudioData packets of an MP3 stream do not say how many samples they hold,
so ``Mp3FrameCounter`` reads the MPEG audio frame headers (Layer III) and
counts the samples of the frames each packet completes.  That feeds the
same sample clock as PCM: a packet stamped late is a gap, one stamped early
an overlap.  The stream is decoded once at the end (libsndfile/mpg123), and
``splice`` applies the gaps (zeros) and overlaps (trims) at their decoded
sample positions: without a gapless (LAME/Xing) tag the decoder outputs
every frame's samples, so decoded sample ``i`` is frame sample ``i``.  The
codec's own delay (encoder + decoder, ~1100 samples for LAME) is not
removed: it shifts the MP3 audio late by that much, and the manifest says so.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

# Layer III bitrates in kbit/s by bitrate index: MPEG-1, and MPEG-2/2.5
BITRATES_V1 = (0, 32, 40, 48, 56, 64, 80, 96, 112, 128, 160, 192, 224, 256, 320)
BITRATES_V2 = (0, 8, 16, 24, 32, 40, 48, 56, 64, 80, 96, 112, 128, 144, 160)
# sample rates by version bits (3: MPEG-1, 2: MPEG-2, 0: MPEG-2.5) and rate index
RATES = {3: (44100, 48000, 32000), 2: (22050, 24000, 16000), 0: (11025, 12000, 8000)}


def frame_at(buf: bytes, pos: int) -> tuple[int, int, int, int] | None:
    """A Layer III frame header at ``pos``: (frame bytes, samples, rate Hz, channels), else None."""
    if pos + 4 > len(buf) or buf[pos] != 0xFF:
        return None
    b1, b2 = buf[pos + 1], buf[pos + 2]
    version, layer = (b1 >> 3) & 3, (b1 >> 1) & 3
    bri, sri, pad = b2 >> 4, (b2 >> 2) & 3, (b2 >> 1) & 1
    if (b1 & 0xE0) != 0xE0 or version == 1 or layer != 1 or bri in (0, 15) or sri == 3:
        return None
    rate = RATES[version][sri]
    kbps = (BITRATES_V1 if version == 3 else BITRATES_V2)[bri]
    size = (144000 if version == 3 else 72000) * kbps // rate + pad
    return size, (1152 if version == 3 else 576), rate, (1 if (buf[pos + 3] >> 6) == 3 else 2)


def is_mp3_start(data: bytes) -> bool:
    """``data`` starts with an ID3 tag or with two chained Layer III frames."""
    if data.startswith(b"ID3"):
        return True
    first = frame_at(data, 0)
    return first is not None and frame_at(data, first[0]) is not None


class Mp3FrameCounter:
    """Samples (per channel) of the MPEG Layer III frames completed by each fed packet."""

    def __init__(self) -> None:
        self._buf = b""
        self.rate: int | None = None
        self.channels: int | None = None
        self.frames = 0

    def feed(self, data: bytes) -> int:
        buf = self._buf + data
        pos = 0
        samples = 0
        while pos + 4 <= len(buf):
            if buf.startswith(b"ID3", pos):
                if pos + 10 > len(buf):
                    break
                size = (buf[pos + 6] << 21) | (buf[pos + 7] << 14) | (buf[pos + 8] << 7) | buf[pos + 9]
                if pos + 10 + size > len(buf):
                    break
                pos += 10 + size
                continue
            frame = frame_at(buf, pos)
            if frame is None:
                pos += 1  # not a Layer III frame header: resynchronise
                continue
            size, spf, self.rate, self.channels = frame
            if pos + size > len(buf):
                break
            samples += spf
            self.frames += 1
            pos += size
        self._buf = buf[pos:]
        return samples


@dataclass(frozen=True)
class Edit:
    """At decoded sample ``at``: insert ``zeros`` samples of silence, or drop ``trim`` samples."""

    at: int
    zeros: int = 0
    trim: int = 0


def splice(blocks: Iterable[np.ndarray], edits: list[Edit]) -> Iterator[np.ndarray]:
    """Apply ``edits`` (sorted by ``at``) to a stream of ``(frames, channels)`` blocks."""
    pending = list(edits)
    pos = 0  # decoded samples consumed
    drop = 0  # samples still to drop
    width, dtype = 1, np.dtype(np.int16)
    for block in blocks:
        width, dtype = block.shape[1], block.dtype
        start = 0
        n = len(block)
        while start < n:
            if drop:
                k = min(drop, n - start)
                drop -= k
                start += k
                pos += k
                continue
            if pending and pending[0].at <= pos:
                edit = pending.pop(0)
                if edit.zeros:
                    yield np.zeros((edit.zeros, block.shape[1]), block.dtype)
                drop = edit.trim
                continue
            stop = n if not pending else min(n, start + pending[0].at - pos)
            yield block[start:stop]
            pos += stop - start
            start = stop
    for edit in pending:  # edits at (or past) the end of the decoded audio: their zeros only
        if edit.zeros:
            yield np.zeros((edit.zeros, width), dtype)
