"""MP3 audio in bags (audio_capture's default): count samples per packet, decode, splice gaps.

AudioData packets of an MP3 stream do not say how many samples they hold,
so ``Mp3FrameCounter`` reads the MPEG audio frame headers (Layer III) and
counts the samples of the frames each packet completes.  That feeds the
same sample clock as PCM: a packet stamped late is a gap, one stamped early
an overlap.  The stream is decoded once at the end (libsndfile/mpg123), and
``splice`` applies the gaps (zeros) and overlaps (trims) at their decoded
sample positions: the decoder outputs every frame's samples (a Xing/Info
tag frame is blanked first, ``prepare_stream``, so that mpg123 does not apply
its own gapless trimming), so decoded sample ``i`` is frame sample ``i``.

The decoded length: without a Xing/Info frame count (a live stream, or a
tag blanked as above) libsndfile takes the stream's length from its byte
size and the *first* frame's bitrate, and stops there; for a VBR stream
that estimate is short or long by any amount.  ``prepare_stream`` therefore
opens the stream with one blank frame at the lowest bitrate (``lead_frame``:
silence, dropped after decoding), which makes the estimate an upper bound,
and the samples are read until the decoder has no more (``vbcli.audio.
iter_blocks``), so that the decoder's real output is what is counted.

The codec delay: decoded sample ``d`` is encoder input sample ``d - D``,
where ``D`` is the encoder's delay (LAME: 576 samples, its ``ENCDELAY``)
plus the decoder's (529 samples: the Layer III hybrid filterbank, mpg123's
``GAPLESS_DELAY``).  ``codec_trim`` drops the first ``D`` decoded samples
(plus the samples of a tag frame, which are not audio) so that the take's
first sample is the first encoded sample: ``D`` from the LAME tag's
``enc_delay`` when the stream starts with one (files), LAME's standard 1105
otherwise (a live audio_capture stream has no tag), or given.  Measured
with lameenc (LAME 3.100) and libsndfile 1.2.2/mpg123, impulses and
chirps, 8-48 kHz, mono and stereo, 32-128 kbit/s (also when LAME resamples):
1105 samples every time, at the stream's rate.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from vbcli.take import Gap

# Layer III bitrates in kbit/s by bitrate index: MPEG-1, and MPEG-2/2.5
BITRATES_V1 = (0, 32, 40, 48, 56, 64, 80, 96, 112, 128, 160, 192, 224, 256, 320)
BITRATES_V2 = (0, 8, 16, 24, 32, 40, 48, 56, 64, 80, 96, 112, 128, 144, 160)
# sample rates by version bits (3: MPEG-1, 2: MPEG-2, 0: MPEG-2.5) and rate index
RATES = {3: (44100, 48000, 32000), 2: (22050, 24000, 16000), 0: (11025, 12000, 8000)}
LAME_ENCODER_DELAY = 576  # samples LAME puts before the first input sample (its ENCDELAY)
DECODER_DELAY = 529  # samples of Layer III synthesis delay (IMDCT overlap + polyphase; mpg123's GAPLESS_DELAY)
STANDARD_DELAY = LAME_ENCODER_DELAY + DECODER_DELAY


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


@dataclass(frozen=True)
class InfoTag:
    """A Xing/Info frame opening the stream (it holds no audio) and its LAME extension.

    ``enc_delay``/``enc_padding`` (samples) are ``None`` without a LAME
    extension or when its CRC does not match (then they are not trusted).
    """

    offset: int  # byte offset of the "Xing"/"Info" marker in the stream
    samples: int  # the frame's samples (decoded as silence once blanked)
    marker: str  # "Xing" or "Info"
    encoder: str = ""  # e.g. "LAME3.100"
    frames: int | None = None  # audio frames the tag counts (not itself)
    enc_delay: int | None = None
    enc_padding: int | None = None


def crc16(data: bytes) -> int:
    """CRC-16/ARC (reflected polynomial 0xA001, initial 0), the LAME tag's checksum."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def info_tag(frame: bytes, offset: int = 0) -> InfoTag | None:
    """The Xing/Info tag in the complete Layer III ``frame`` (stream byte ``offset``), else None."""
    head = frame_at(frame, 0)
    if head is None or len(frame) < head[0]:
        return None
    mpeg1 = (frame[1] >> 3) & 3 == 3
    mono = frame[3] >> 6 == 3
    pos = 4 + (0 if frame[1] & 1 else 2) + ((17 if mono else 32) if mpeg1 else (9 if mono else 17))
    marker = frame[pos:pos + 4]
    if marker not in (b"Xing", b"Info") or pos + 8 > len(frame):
        return None
    flags = struct.unpack(">I", frame[pos + 4:pos + 8])[0]
    at = pos + 8
    frames = None
    if flags & 1:
        frames = struct.unpack(">I", frame[at:at + 4])[0]
    at += 4 * bool(flags & 1) + 4 * bool(flags & 2) + 100 * bool(flags & 4) + 4 * bool(flags & 8)
    tag = InfoTag(offset + pos, head[1], marker.decode(), frames=frames)
    lame = frame[at:at + 36]
    if len(lame) < 36 or not lame[:4].isalpha():
        return tag
    encoder = lame[:9].rstrip(b"\0 ").decode("ascii", "replace")
    if crc16(frame[:at + 34]) != struct.unpack(">H", lame[34:36])[0]:
        return InfoTag(tag.offset, tag.samples, tag.marker, encoder, frames)
    d = lame[21:24]
    return InfoTag(tag.offset, tag.samples, tag.marker, encoder, frames,
                   (d[0] << 4) | (d[1] >> 4), ((d[1] & 0xF) << 8) | d[2])


def prepare_stream(path: str | os.PathLike[str], first: int, header: bytes, tag: InfoTag | None) -> int:
    """Make the spooled stream ``path`` decodable frame by frame, in place; returns the lead samples.

    The bytes before the first frame at ``first`` (the tail of a frame
    whose head is not in the bag: recording began mid-stream; an ID3 tag)
    are cut, so the decoder finds the stream's format; a tag frame's marker
    is overwritten, so that the frame decodes as ``tag.samples`` of silence
    and the decoder applies no gapless trimming of its own; and the stream
    is opened with ``lead_frame(header)``, whose samples (returned) the
    caller drops from the decoded audio.
    """
    lead, samples = lead_frame(header)
    tmp = f"{os.fspath(path)}.cut"
    with open(path, "rb") as src, open(tmp, "wb") as dst:
        dst.write(lead)
        src.seek(first)
        shutil.copyfileobj(src, dst, 1 << 20)
    os.replace(tmp, path)
    if tag is not None:
        with open(path, "r+b") as handle:
            handle.seek(tag.offset - first + len(lead))
            handle.write(bytes(4))
    return samples


def is_mp3_start(data: bytes) -> bool:
    """``data`` (one packet) starts with an ID3 tag, two chained Layer III frames, or is one whole frame.

    audio_capture publishes one frame per message: a header whose frame
    ends exactly at the packet's end is as sure a sign as a second header.
    """
    if data.startswith(b"ID3"):
        return True
    first = frame_at(data, 0)
    return first is not None and (first[0] == len(data) or frame_at(data, first[0]) is not None)


def lead_frame(header: bytes) -> tuple[bytes, int]:
    """A silent Layer III frame at the lowest bitrate, of the stream whose frame header is ``header[:4]``,
    and its samples.

    Side information and main data all zero (no bit reservoir, no
    granules with energy): it decodes as one frame of silence.  At the
    lowest bitrate it is the smallest frame the stream can have, so a
    length estimated from the first frame's size is never short.
    """
    head = bytearray(header[:4])
    head[1] |= 1  # no CRC
    head[2] = (head[2] & 0x0C) | 0x10  # bitrate index 1, no padding, private bit clear
    got = frame_at(bytes(head), 0)
    if got is None:
        raise ValueError(f"not a Layer III frame header: {bytes(header[:4]).hex()}")
    return bytes(head) + bytes(got[0] - 4), got[1]


class Mp3FrameCounter:
    """Samples (per channel) of the MPEG Layer III frames completed by each fed packet."""

    def __init__(self) -> None:
        self._buf = b""
        self.rate: int | None = None
        self.channels: int | None = None
        self.frames = 0
        self.spf = 1  # samples per frame (1152 MPEG-1, 576 MPEG-2/2.5)
        self.tag: InfoTag | None = None  # a Xing/Info frame opening the stream
        self.start: int | None = None  # stream byte offset of the first frame (or ID3 tag): bytes before are cut
        self.first: int | None = None  # stream byte offset of the first frame
        self.header = b""  # the first frame's header (4 bytes)
        self._offset = 0  # stream byte offset of the buffer's start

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
                if self.start is None:
                    self.start = self._offset + pos
                pos += 10 + size
                continue
            frame = frame_at(buf, pos)
            if frame is None:
                pos += 1  # not a Layer III frame header: resynchronise
                continue
            size, spf, rate, channels = frame
            if pos + size > len(buf):
                break
            if not self.frames:  # the first frame (the stream may start mid-frame): the next header confirms it
                if pos + size + 4 > len(buf):
                    break
                if frame_at(buf, pos + size) is None:
                    pos += 1
                    continue
                self.start = self._offset + pos if self.start is None else self.start
                self.first = self._offset + pos
                self.header = buf[pos:pos + 4]
                self.tag = info_tag(buf[pos:pos + size], self._offset + pos)
            self.rate, self.channels = rate, channels
            samples += spf
            self.spf = spf
            self.frames += 1
            pos += size
        self._buf = buf[pos:]
        self._offset += pos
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


@dataclass(frozen=True)
class CodecTrim:
    """Decoded samples dropped so that sample 0 is the first encoded sample: ``start`` and ``end``."""

    start: int
    end: int
    note: str  # what was removed and why (for the manifest)

    def edits(self, edits: list[Edit], encoded: int) -> list[Edit]:
        """``edits`` (at decoded positions) with the trims added, sorted for ``splice``."""
        out = ([Edit(0, trim=self.start)] if self.start else []) + list(edits)
        if self.end:
            out.append(Edit(max(0, encoded - self.end), trim=self.end))
        return sorted(out, key=lambda e: e.at)

    def gaps(self, gaps: Iterable[Gap]) -> list[Gap]:
        """``gaps`` (positions before the trim) at their positions in the trimmed audio."""
        return [dataclasses.replace(g, start_sample=max(0, g.start_sample - self.start)) for g in gaps]


def codec_trim(tag: InfoTag | None, frames: int, rate: int, delay: int | None = None) -> CodecTrim:
    """What to drop from the decoded stream of ``frames`` Layer III frames (a tag frame included).

    ``delay`` is the codec delay (encoder + decoder, samples) when it is
    known from elsewhere (``--mp3-delay``); ``None``: the LAME tag's
    ``enc_delay`` + ``DECODER_DELAY`` when the stream has one, else
    ``STANDARD_DELAY``.  A tag frame's samples are dropped too, and (with
    ``delay`` None) when the tag's frame count matches the stream (nothing
    lost or cut), its end padding less the decoder delay, which shifts it.
    """
    skip = tag.samples if tag is not None else 0
    auto = delay is None
    whats = [f"the {tag.marker} tag frame ({tag.samples} samples, no audio)"] if tag is not None else []
    if delay is not None:
        whats.append(f"the codec delay {delay} given with --mp3-delay")
    elif tag is not None and tag.enc_delay is not None:
        delay = tag.enc_delay + DECODER_DELAY
        whats.append(f"the encoder delay {tag.enc_delay} stated by the stream's {tag.encoder} tag "
                     f"+ the decoder delay {DECODER_DELAY}")
    else:
        delay = STANDARD_DELAY
        why = (f"its {tag.encoder or tag.marker} tag fails its CRC" if tag is not None and tag.encoder
               else "the stream has no LAME tag stating it, as a live audio_capture stream")
        whats.append(f"LAME's standard encoder delay {LAME_ENCODER_DELAY} + the decoder delay {DECODER_DELAY} "
                     f"({why}; give --mp3-delay SAMPLES for another encoder)")
    start = skip + delay
    note = (f"MP3 codec delay: the first {start} decoded samples ({1000 * start / rate:.1f} ms) removed, "
            f"{' + '.join(whats)}, so that sample 0 is the first encoded sample")
    end = 0
    if auto and tag is not None and tag.enc_padding is not None and tag.frames == frames - 1:
        end = max(0, tag.enc_padding - DECODER_DELAY)
        note += (f"; the last {end} samples removed (the tag's encoder padding {tag.enc_padding} "
                 f"- the decoder delay {DECODER_DELAY})")
    return CodecTrim(start, end, note)
