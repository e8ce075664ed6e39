"""Audio messages (AudioData, AudioDataStamped, self-describing frames, HarkWave) -> ``audio.wav``.

Each chunk is placed on the sample clock (``vbcli.bag.audio``: gaps zero-filled, overlaps trimmed,
each recorded) and streamed into the take's audio; one topic per channel is one lane each.  MP3
packets are spooled, counted by their frame headers and decoded at the end.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf

from vbcli.audio import audio_writer, iter_blocks
from vbcli.bag.audio import (
    RATE_TOLERANCE,
    SAMPLE_FORMATS,
    Assembler,
    AudioFormat,
    SampleClock,
    check_finite,
    likely_rate,
    merge_lanes,
)
from vbcli.bag.mp3 import Edit, Mp3FrameCounter, codec_trim, prepare_stream, splice
from vbcli.bag.options import ExtractOptions
from vbcli.bag.raw import decoder
from vbcli.bag.sinks import LOG, Context, Finished, Sink, header_ns
from vbcli.bag.types import AUDIO_DATA_STAMPED, Raw
from vbcli.errors import AudioFormatError, BagError
from vbcli.take import AUDIO_FILE, AudioStream, Gap, file_ref

HARK_SCALE = 32768.0
RECEIVE_TOLERANCE_S = 0.05  # least stamp jitter ignored with receive times (transport delays)
MP3_TOLERANCE_FRAMES = 4  # least stamp jitter ignored for MP3 packets, in MPEG frames
MP3_SPOOL = ".audio.mp3.partial"


def audio_payload(msg: Any, msgtype: str) -> np.ndarray:
    """The chunk's bytes (``uint8``), or for HarkWave its ``(frames, channels)`` float32 samples."""
    if msgtype == AUDIO_DATA_STAMPED:
        return msg.audio.data
    if hasattr(msg, "src") and hasattr(msg, "nch"):
        if not len(msg.src):
            return np.zeros((0, int(msg.nch)), np.float32)
        # HARK carries 16-bit-scaled floats, channel by channel: scale to [-1, 1) (exact: a power of 2)
        return np.stack([np.asarray(v.wavedata, np.float32) for v in msg.src], axis=1) / np.float32(HARK_SCALE)
    return msg.data


class AudioSink(Sink):
    """The audio topics (one, or one per channel: ``lanes``) into the take's ``audio.wav``.

    ``base_ns``: the ROS time of sample 0; ``use_header``: chunks placed by their header stamps
    (else by receive times).  The pass feeds each topic's lane (``lanes[topic]``); ``finish``
    closes the audio and returns its stream (none when no message came).
    """

    def __init__(self, ctx: Context, fmt: AudioFormat, topics: list[str], msgtype: str, base_ns: int,
                 use_header: bool) -> None:
        self.ctx, self.fmt, self.topics, self.base_ns, self.use_header = ctx, fmt, topics, base_ns, use_header
        self.files = ctx.stack.enter_context(ExitStack())  # closed by finish (audio.wav renamed into place)
        take = ctx.take
        spool = block = None
        if fmt.coding == "mp3":
            spool = self.files.enter_context(open(take / MP3_SPOOL, "wb"))  # noqa: SIM115 (closed by finish)
        else:
            channels = len(topics) if len(topics) > 1 else fmt.channels
            block = _BlockSink(self.files.enter_context(audio_writer(take / AUDIO_FILE, fmt.rate, channels,
                                                                     fmt.subtype)), fmt.rate)
        self.block, self.spool = block, spool
        self.state = _AudioState(fmt, topics, msgtype, base_ns, ctx.opts, block, spool, use_header)
        src = ctx.src

        def fields(msg: Any) -> tuple[Any, ...]:
            return header_ns(msg) if use_header else 0, audio_payload(msg, msgtype)

        self.decode = decoder(src.typestore, src.fmt, msgtype, src.deserialize, fields)
        self.lanes = {t: _Lane(self, i) for i, t in enumerate(topics)}
        self.channels = self.state.channels

    def add(self, stamp_ns: int, raw: Raw) -> None:
        self.lanes[self.topics[0]].add(stamp_ns, raw)

    def finish(self) -> Finished:
        state, fmt, opts, take = self.state, self.fmt, self.ctx.opts, self.ctx.take
        out = Finished()
        if fmt.coding == "mp3":
            assert self.spool is not None
            self.spool.close()
            counter = state.counter
            trim = codec_trim(counter.tag, counter.frames, counter.rate or fmt.rate, opts.mp3_delay)
            gaps = trim.gaps(state.finish())
            channels, rate, samples = decode_mp3(take / MP3_SPOOL, take / AUDIO_FILE, fmt,
                                                 trim.edits(state.edits, state.encoded), state.encoded, counter)
            (take / MP3_SPOOL).unlink()
            out.notes.append("audio decoded from MP3: gaps found from the MPEG frame headers; " + trim.note
                             + (f"; the stream starts mid-frame: its first {counter.start} bytes skipped"
                                if counter.start else ""))
            subtype = "PCM_16"
        else:
            gaps = state.finish()
            assert self.block is not None
            self.block.flush()
            channels, rate = state.channels, state.fmt.rate
            samples, subtype = state.assembler.total, state.fmt.subtype
        self.files.close()  # audio.wav is renamed into place
        self.channels = channels
        if state.messages:
            out.streams["audio"] = AudioStream(
                file=file_ref(take, AUDIO_FILE), sample_rate_hz=rate, channels=channels, samples=samples,
                sample_format=subtype, start_ns=self.base_ns, gaps=tuple(gaps), made_by="extract",
            )
            out.notes.append(f"audio: {state.fmt.describe()} from {state.fmt.origin}; " + (
                f"chunk stamps mark the {opts.audio_stamp} sample" if opts.clock == "stamps" else
                "chunks placed by the sample count alone (--clock samples): the first stamp is sample 0, "
                "later stamps not used"))
        return out


class _Lane(Sink):
    """One audio topic of the sink (its channel, with one topic per channel)."""

    def __init__(self, audio: AudioSink, lane: int) -> None:
        self.audio, self.lane = audio, lane

    def add(self, stamp_ns: int, raw: Raw) -> None:
        stamp, payload = self.audio.decode(raw)
        self.audio.state.add(self.lane, stamp if self.audio.use_header else stamp_ns, payload)

    def finish(self) -> Finished:
        return Finished()


class _BlockSink:
    """Collects audio blocks and writes them about once a second (fewer, larger writes)."""

    def __init__(self, handle: sf.SoundFile, block: int) -> None:
        self.handle = handle
        self.block = block
        self.parts: list[np.ndarray] = []
        self.size = 0

    def __call__(self, data: np.ndarray) -> None:
        self.parts.append(data)
        self.size += len(data)
        if self.size >= self.block:
            self.flush()

    def flush(self) -> None:
        if self.parts:
            self.handle.write(np.concatenate(self.parts) if len(self.parts) > 1 else self.parts[0])
        self.parts = []
        self.size = 0


class _AudioState:
    """The audio side of the pass: lanes (topics), clocks and the writer."""

    def __init__(self, fmt: AudioFormat, topics: list[str], msgtype: str, base_ns: int, opts: ExtractOptions,
                 sink: Any, spool: Any, header: bool) -> None:
        self.fmt = fmt
        self.topics = topics
        self.lane_fmt = fmt
        if len(topics) > 1:
            if fmt.coding == "mp3":
                raise AudioFormatError("per-channel MP3 topics are not supported",
                                       hint="extract one channel topic at a time with --audio-topic")
            if fmt.channels not in (1, len(topics)):
                raise AudioFormatError(
                    f"{len(topics)} per-channel audio topics but the format says {fmt.channels} channels "
                    f"({fmt.origin})", hint="each per-channel topic must carry mono audio")
            self.lane_fmt = dataclasses.replace(fmt, channels=1)
        self.channels = len(topics) if len(topics) > 1 else fmt.channels
        tol = None if opts.gap_tolerance_ms is None else round(opts.gap_tolerance_ms * fmt.rate / 1000)
        floor = 0 if header else round(RECEIVE_TOLERANCE_S * fmt.rate)
        self.clocks = [SampleClock(fmt.rate, base_ns, tol, opts.audio_stamp, t, floor,
                                   channel=t if len(topics) > 1 else None, clock=opts.clock) for t in topics]
        dtype = np.dtype(SAMPLE_FORMATS[fmt.sample_format][0]).newbyteorder("=")
        self.assembler = Assembler(len(topics), dtype, sink)
        self.spool = spool
        self.messages = 0
        self.msgtype = msgtype
        self.last_stamp = [0] * len(topics)
        self.received = [0] * len(topics)  # messages per lane
        self.pending: list[tuple[int, np.ndarray] | None] = [None] * len(topics)  # one chunk held per lane
        # MP3: samples counted from the frame headers, gaps applied when decoding
        self.base_ns = base_ns
        self.header = header
        self.opts = opts
        self.counter = Mp3FrameCounter()
        self.mp3_clock: SampleClock | None = None
        self.encoded = 0
        self.edits: list[Edit] = []
        self.lags: deque[int] = deque(maxlen=16)

    def add(self, lane: int, stamp_ns: int, payload: np.ndarray) -> None:
        self.messages += 1
        if self.fmt.coding == "mp3":
            data = np.asarray(payload, dtype=np.uint8).tobytes()
            self.spool.write(data)
            n = self.counter.feed(data)
            if n:
                if self.mp3_clock is None:
                    rate = int(self.counter.rate or self.fmt.rate)
                    tol = None if self.opts.gap_tolerance_ms is None else round(self.opts.gap_tolerance_ms * rate / 1000)
                    # the encoder holds back up to a few frames: jitter below 4 frames is not a gap
                    floor = max(0 if self.header else round(RECEIVE_TOLERANCE_S * rate),
                                MP3_TOLERANCE_FRAMES * (1152 if rate >= 32000 else 576))
                    self.mp3_clock = SampleClock(rate, self.base_ns, tol, "first", self.topics[0], floor,
                                                 clock=self.opts.clock)
                    self.clocks = [self.mp3_clock]
                # the encoder's look-ahead makes the stamps run ahead of the counted samples by a
                # steady amount: measure it (median of recent offsets) and take it off
                lag = int(np.median(self.lags)) if self.lags else 0
                offset = self.mp3_clock.offset(stamp_ns, n)
                zeros, trim = self.mp3_clock.place(stamp_ns, n, bias=lag, quantum=self.counter.spf)
                if zeros or trim:  # lost or repeated whole frames: later offsets keep their steady lag
                    self.edits.append(Edit(self.encoded, zeros, trim))
                elif self.encoded:  # (the first packet's offset is 0 by definition: not a lag)
                    self.lags.append(offset)
                self.encoded += n
            return
        self.received[lane] += 1
        where = f"{self.topics[lane]} message {self.received[lane]} (stamp {stamp_ns} ns)"
        samples = payload if payload.ndim == 2 else self.lane_fmt.decode(payload, where)
        check_finite(samples, where, self.lane_fmt)
        pending = self.pending[lane]
        if pending is not None:  # placed now that the next chunk can confirm a gap or overlap
            self._place(lane, *pending, next_chunk=(stamp_ns, len(samples)))
        self.pending[lane] = (stamp_ns, samples)

    def _place(self, lane: int, stamp_ns: int, samples: np.ndarray, next_chunk: tuple[int, int] | None) -> None:
        clock = self.clocks[lane]
        confirm = None if next_chunk is None else clock.offset(*next_chunk) - len(samples)
        zeros, trim = clock.place(stamp_ns, len(samples), confirm=confirm)
        self.assembler.push(lane, zeros, samples[trim:])
        self.last_stamp[lane] = stamp_ns

    def finish(self) -> list[Gap]:
        gaps: set[Gap] = set()
        if self.fmt.coding != "mp3":
            for lane, pending in enumerate(self.pending):
                if pending is not None:
                    self._place(lane, *pending, next_chunk=None)
                    self.pending[lane] = None
            pads = self.assembler.finish()
            for lane, pad in enumerate(pads):
                if pad:
                    start = self.assembler.total - pad
                    gaps.add(Gap("gap", start, pad, self.last_stamp[lane], self.clocks[lane].channel))
        if self.fmt.coding != "mp3" or self.mp3_clock is not None:
            for clock in self.clocks:
                self._check_rate(clock)
                gaps.update(clock.gaps)
                if clock.trimmed > 0.1 * clock.received:
                    raise BagError(
                        f"{clock.where}: {clock.trimmed} of {clock.received} samples overlap earlier audio by "
                        "their stamps: the stamps do not advance with the samples",
                        hint="a recorder that stamps chunks in bursts (when it receives them): read the audio by "
                        "its sample count alone with --clock samples (the first stamp places sample 0), or let "
                        "the stamps scatter by the bursts' spread with --gap-tolerance MS; see also "
                        "--audio-stamp and --stamps receive",
                    )
        return merge_lanes(list(gaps), self.topics)

    def _check_rate(self, clock: SampleClock) -> None:
        """Refuse a rate the stamps disagree with (PCM); with --clock samples, warn of the drift instead."""
        stamps = clock.stamp_rate
        if clock.clock == "samples":
            overall = stamps.overall()
            if overall is not None and abs(overall - clock.rate) > RATE_TOLERANCE * overall:
                LOG.warning("%s: --clock samples: the audio lasts %.3f s at %d Hz, its stamps span %.3f s (they "
                            "imply %.0f Hz): frames and joints drift against it", clock.where,
                            stamps.total / clock.rate, clock.rate, stamps.span_s, overall)
            return
        if self.fmt.coding == "mp3":
            return  # the frame headers state the rate
        implied = stamps.disagrees(clock.rate)
        if implied is not None:
            raise BagError(
                f"{clock.where}: the stamps imply {implied:.0f} Hz ({stamps.describe()}), but the audio is read "
                f"at {clock.rate} Hz ({self.fmt.origin})",
                hint=f"give the recording's rate with --rate {likely_rate(implied)}; if the rate is right and "
                "the stamps are not, read the audio by its sample count alone with --clock samples",
            )


def decode_mp3(spool: Path, out: Path, fmt: AudioFormat, edits: list[Edit], encoded: int,
                counter: Mp3FrameCounter) -> tuple[int, int, int]:
    """Decode the concatenated MP3 packets into ``out`` (PCM_16) in blocks, splicing in the gaps."""
    if counter.first is None:
        raise AudioFormatError(f"the MP3 audio ({fmt.origin}) has no complete MPEG audio frame")
    # every frame decoded, none trimmed: the edits are at frame samples (after the lead frame)
    lead = prepare_stream(spool, counter.first, counter.header, counter.tag)
    try:
        info = sf.info(str(spool))
    except (RuntimeError, sf.LibsndfileError) as exc:
        raise AudioFormatError(f"the MP3 audio ({fmt.origin}) cannot be decoded: {exc}") from exc
    if fmt.origin.startswith("AudioInfo") and (info.samplerate != fmt.rate or info.channels != fmt.channels):
        LOG.warning("MP3 stream is %d ch at %d Hz, %s says %d ch at %d Hz: using the stream's", info.channels,
                    info.samplerate, fmt.origin, fmt.channels, fmt.rate)
    decoded = 0

    def frames() -> Iterator[np.ndarray]:
        """The decoder's samples after the lead frame, counted."""
        nonlocal decoded
        skip = lead
        for block in iter_blocks(spool, 1 << 16, dtype="int16"):
            cut = min(skip, block.shape[1])
            block = block.T[cut:]
            skip -= cut
            decoded += len(block)
            if len(block):
                yield block

    samples = 0
    with audio_writer(out, info.samplerate, info.channels, "PCM_16") as handle:
        for block in splice(frames(), edits):
            handle.write(block)
            samples += len(block)
    if abs(decoded - encoded) > counter.spf:
        LOG.warning("MP3: the decoder returned %d samples, the frame headers count %d: gap positions after "
                    "the difference may be off by up to %d samples", decoded, encoded, abs(decoded - encoded))
    return info.channels, info.samplerate, samples
