"""Audio from bag messages: sample formats, the sample clock (gaps, overlaps) and assembly.

The sample clock rules: the take's audio is the concatenation of the chunks'
samples, and a chunk's stamp only decides whether samples are missing
before it (a *gap*, filled with zeros) or whether it repeats audio already
written (an *overlap*, trimmed).  Stamp jitter within the tolerance is
ignored, and a gap or overlap must be confirmed by the following chunk (a
lone late or early stamp is jitter), so the audio is never resampled or
spliced by jitter.  A stamp
earlier than the previous chunk's stamp is an error (``BagError``): it means
a clock jump or mixed-up recordings, which no trimming can repair.

The stamps are also checked against the rate (``StampRate``): the samples
per second of stamp time must agree with the stated rate within
``RATE_TOLERANCE``, else the rate is wrong (an AudioInfo or ``--rate`` of
48 kHz on 16 kHz data would zero-fill two thirds of the take).  A recorder
whose stamps do not follow its samples at all is read with ``trust =
"samples"`` (``--clock samples``): the samples in order, the first stamp
placing sample 0, no gaps or overlaps.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vbcli.bag.formats import MAX_RATE, SAMPLE_FORMATS
from vbcli.errors import AudioFormatError, AudioPayloadError, BagError
from vbcli.take import Gap

WAVE_CODINGS = ("wave", "wav", "pcm", "raw", "")
CODINGS = ("wave", "mp3")

StampAt = Literal["first", "end"]
Clock = Literal["stamps", "samples"]  # what places a chunk: its stamp (gaps, overlaps) or the sample count alone
MIN_RATE = 1000  # Hz: a rate the stamps imply below this is not a rate but stamps that do not follow the audio
RATE_TOLERANCE = 0.10  # the stamps may imply a rate this far (relative) from the stated one
RATE_WINDOW_NS = 1_000_000_000  # stamp time over which StampRate measures one local rate
COMMON_RATES = (8000, 11025, 12000, 16000, 22050, 24000, 32000, 44100, 48000, 88200, 96000, 176400, 192000)


@dataclass(frozen=True)
class AudioFormat:
    """What the bytes of an audio payload are: interleaved PCM or an MP3 stream."""

    channels: int
    rate: int  # Hz
    sample_format: str  # S16LE, S32LE, F32LE... (for mp3: the decoded format, S16LE)
    coding: Literal["wave", "mp3"] = "wave"
    origin: str = ""  # where the format came from: an AudioInfo topic or the options

    def __post_init__(self) -> None:
        if self.sample_format not in SAMPLE_FORMATS:
            raise AudioFormatError(
                f"unknown audio sample format {self.sample_format!r} ({self.origin or 'format'})",
                hint=f"supported: {', '.join(SAMPLE_FORMATS)}; or give --audio-format",
            )
        if self.channels < 1 or not 1 <= self.rate <= MAX_RATE:
            raise AudioFormatError(
                f"audio format from {self.origin or 'options'}: {self.channels} channels at {self.rate} Hz "
                f"is not usable (rates: 1 to {MAX_RATE} Hz)", hint="give --channels N --rate HZ",
            )

    @property
    def sample_bytes(self) -> int:
        return SAMPLE_FORMATS[self.sample_format][2]

    @property
    def frame_bytes(self) -> int:
        return self.sample_bytes * self.channels

    @property
    def subtype(self) -> str:
        return "PCM_16" if self.coding == "mp3" else SAMPLE_FORMATS[self.sample_format][1]

    def describe(self) -> str:
        if self.coding == "mp3":
            return f"MP3, {self.channels} ch, {self.rate} Hz"
        return f"{self.sample_format}, {self.channels} ch, {self.rate} Hz"

    def decode(self, payload: bytes | np.ndarray, where: str) -> np.ndarray:
        """Interleaved PCM bytes -> ``(frames, channels)`` samples (int16/int32/float), exact; a new array."""
        buf = np.asarray(payload, dtype=np.uint8) if not isinstance(payload, bytes) else np.frombuffer(payload, np.uint8)
        if buf.size % self.frame_bytes:
            raise AudioPayloadError(
                f"{where}: payload of {buf.size} bytes is not a whole number of frames of "
                f"{self.channels} channels x {self.sample_bytes} bytes ({self.describe()}, from {self.origin})",
                hint="the AudioInfo (or --channels/--audio-format) disagrees with the data; "
                "give the right --audio-format/--channels",
            )
        dtype, _, width = SAMPLE_FORMATS[self.sample_format]
        if width == 3:
            b = buf.reshape(-1, 3).astype(np.int32)
            samples = (b[:, 0] << 8) | (b[:, 1] << 16) | (b[:, 2] << 24)  # left-aligned in int32
        else:
            # a copy: the payload may view a memory-mapped bag, and samples outlive their message
            samples = buf.view(dtype).astype(np.dtype(dtype).newbyteorder("="))
        return samples.reshape(-1, self.channels)


def info_fields(msg: Any) -> dict[str, Any]:
    """An ``audio_common_msgs/AudioInfo`` message's fields, normalised (coding ``wave``/``mp3``/other)."""
    coding = str(msg.coding_format).strip().lower()
    coding = "wave" if coding in WAVE_CODINGS else coding
    return {"coding": coding, "channels": int(msg.channels), "rate": int(msg.sample_rate),
            "format": "S16LE" if coding == "mp3" else (str(msg.sample_format).strip().upper() or "S16LE"),
            "bitrate": int(getattr(msg, "bitrate", 0))}


def format_from_info(msg: Any, topic: str) -> AudioFormat:
    """An ``audio_common_msgs/AudioInfo`` message -> ``AudioFormat``."""
    info = info_fields(msg)
    if info["coding"] not in CODINGS:
        raise AudioFormatError(
            f"{topic}: AudioInfo coding_format {msg.coding_format!r} is not supported",
            hint="supported: wave (interleaved PCM) and mp3",
        )
    return AudioFormat(info["channels"], info["rate"], info["format"], info["coding"], origin=f"AudioInfo on {topic}")


# ODAS / audio_utils style format names -> ROS sample formats
FRAME_FORMATS = {"signed_16": "S16LE", "signed_24": "S24LE", "signed_32": "S32LE", "float": "F32LE",
                 "double": "F64LE", "s16": "S16LE", "s24": "S24LE", "s32": "S32LE", "f32": "F32LE", "f64": "F64LE"}


def format_from_frame(msg: Any, topic: str) -> AudioFormat:
    """A self-describing audio frame (``format, channel_count, sampling_frequency, data``) -> format."""
    name = str(msg.format).strip()
    fmt = FRAME_FORMATS.get(name.lower(), name.upper())
    return AudioFormat(int(msg.channel_count), int(msg.sampling_frequency), fmt,
                       origin=f"the {type(msg).__name__} messages on {topic}")


def check_finite(samples: np.ndarray, where: str, fmt: AudioFormat) -> None:
    """Float samples that are NaN or infinite are not audio: an error naming the message and the sample."""
    if samples.dtype.kind != "f":
        return
    bad = ~np.isfinite(samples)
    if bad.any():
        frame, channel = (int(i) for i in np.argwhere(bad)[0])
        raise AudioFormatError(
            f"{where}: sample {frame} of channel {channel + 1} is {samples[frame, channel]} "
            f"({int(bad.sum())} of {samples.size} samples not finite): the data is not {fmt.describe()} "
            f"audio ({fmt.origin})",
            hint="if the bytes are integer PCM, give their format with --audio-format (S16LE, S32LE, ...); "
            "if the recording is damaged there, leave that span out with --start/--end",
        )


@dataclass
class StampRate:
    """The sample rate a stream's stamps imply: samples per second of stamp time.

    Two estimates: over the whole stream (first to last stamp; not misled
    by jitter or by chunks stamped in bursts, but lowered by lost chunks),
    and the median of local rates over windows of ``RATE_WINDOW_NS`` of
    stamp time (not misled by a few lost chunks).  A stated rate is wrong
    when it disagrees with both.
    """

    first_ns: int | None = None
    last_ns: int = 0
    samples: int = 0  # before the last stamp
    total: int = 0  # all samples, the last chunk's too
    window_ns: int = 0
    window_samples: int = 0
    windows: list[float] = dataclasses.field(default_factory=list)

    def add(self, stamp_ns: int, n: int) -> None:
        if self.first_ns is None:
            self.first_ns = self.window_ns = stamp_ns
        elif stamp_ns - self.window_ns >= RATE_WINDOW_NS:
            self.windows.append(self.window_samples * 1e9 / (stamp_ns - self.window_ns))
            self.window_ns, self.window_samples = stamp_ns, 0
        self.last_ns = stamp_ns
        self.samples = self.total
        self.total += n
        self.window_samples += n

    @property
    def span_s(self) -> float:
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) / 1e9

    def overall(self) -> float | None:
        """Samples per second from the first stamp to the last, None when they span under a window."""
        if self.first_ns is None or self.last_ns - self.first_ns < RATE_WINDOW_NS:
            return None
        return self.samples / self.span_s

    def local(self) -> float | None:
        """The median rate over the windows, None before the first window closes."""
        return float(np.median(self.windows)) if self.windows else None

    def disagrees(self, rate: int) -> float | None:
        """The implied rate (the local median) when ``rate`` is wrong by both estimates, else None.

        An implied rate outside ``MIN_RATE``..``MAX_RATE`` is not a rate at
        all (stamps that do not follow the audio): None, left to the
        overlap check.
        """
        overall, local = self.overall(), self.local()
        if overall is None or local is None or not MIN_RATE <= local <= MAX_RATE:
            return None
        if all(abs(rate - r) > RATE_TOLERANCE * r for r in (overall, local)):
            return local
        return None

    def describe(self) -> str:
        """``39936 samples in 2.496 s of stamps``, and the median window's rate when it differs by over 1 %."""
        text = f"{self.samples} samples in {self.span_s:.3f} s of stamps"
        overall, local = self.overall(), self.local()
        if overall is not None and local is not None and abs(local - overall) > 0.01 * local:
            text += f", {local:.0f} Hz in the median second"
        return text


def likely_rate(implied: float) -> int:
    """The common rate within 1 % of ``implied``, else ``implied`` rounded to the Hz."""
    near = min(COMMON_RATES, key=lambda r: abs(r - implied))
    return near if abs(near - implied) <= 0.01 * near else round(implied)


class SampleClock:
    """Places chunks of one audio stream on its sample clock, finding gaps and overlaps.

    ``base_ns`` is the ROS time of sample 0.  For a chunk of ``n`` samples
    whose first sample is stamped ``t``, its expected position is
    ``p = round((t - base_ns) * rate / 1e9)``; with ``written`` samples out
    so far, ``p - written > tolerance`` is a gap (zeros), ``written - p >
    tolerance`` an overlap (the chunk's first samples are dropped).  The
    tolerance is half a chunk unless given, and at least ``min_tolerance``
    (receive times jitter more than header stamps).  With ``clock=
    "samples"`` the stamps after the first are not used to place chunks
    (no gaps, overlaps or backwards errors), only measured (``stamp_rate``).
    """

    def __init__(self, rate: int, base_ns: int, tolerance: int | None, stamp_at: StampAt, where: str,
                 min_tolerance: int = 0, channel: str | None = None, clock: Clock = "stamps") -> None:
        self.rate = rate
        self.clock = clock
        self.stamp_rate = StampRate()
        self.channel = channel  # recorded in its gaps: the lane of a per-channel topic, None for all channels
        self.min_tolerance = min_tolerance
        self.base_ns = base_ns
        self.tolerance = tolerance
        self.stamp_at = stamp_at
        self.where = where
        self.written = 0
        self.gaps: list[Gap] = []
        self._prev_stamp: int | None = None
        self.messages = 0
        self.received = 0  # samples in the chunks
        self.trimmed = 0

    def first_sample_ns(self, stamp_ns: int, n: int) -> int:
        return stamp_ns - round(n * 1e9 / self.rate) if self.stamp_at == "end" else stamp_ns

    def offset(self, stamp_ns: int, n: int) -> int:
        """Where the chunk's stamp puts it minus where the sample count puts it (samples)."""
        return round((self.first_sample_ns(stamp_ns, n) - self.base_ns) * self.rate / 1e9) - self.written

    def place(self, stamp_ns: int, n: int, bias: int = 0, confirm: int | None = None,
              quantum: int = 1) -> tuple[int, int]:
        """(zeros to write before the chunk, samples to drop from its start); updates the count.

        ``bias`` (samples) is a known steady lag of the stamps behind the
        samples (an encoder's look-ahead), taken off before comparing.
        ``confirm`` is the offset the *next* chunk would have if this one were
        written as it is (``offset(next) - n``): a gap or overlap is declared
        only when the next chunk confirms it, so one late or early stamp
        (jitter, a delayed packet) never splices the audio; a real drop moves
        every later stamp.  The smaller of the two offsets is used.
        ``quantum``: audio is lost or repeated in whole units of this many
        samples (MPEG frames): a gap or overlap is rounded to a multiple.
        """
        self.messages += 1
        self.stamp_rate.add(stamp_ns, n)
        if self.clock == "samples":
            self.received += n
            self.written += n
            return 0, 0
        if self._prev_stamp is not None and stamp_ns < self._prev_stamp:
            raise BagError(
                f"{self.where}: audio stamps go backwards at message {self.messages} "
                f"({self._prev_stamp} ns -> {stamp_ns} ns, {(stamp_ns - self._prev_stamp) / 1e6:.3f} ms)",
                hint="the recording's clock jumped or two recordings are mixed; cut the bag with "
                "--start/--end, use the bag receive times with --stamps receive, or read the audio by its "
                "sample count alone with --clock samples",
            )
        self._prev_stamp = stamp_ns
        tol = self.tolerance if self.tolerance is not None else max(1, n // 2, self.min_tolerance)
        delta = self.offset(stamp_ns, n) - bias
        if confirm is not None and abs(delta) > tol:
            later = confirm - bias
            if delta > tol and later > tol:
                delta = min(delta, later)
            elif delta < -tol and later < -tol:
                delta = max(delta, later)
            else:
                delta = 0  # a lone outlier stamp
        zeros = trim = 0
        if abs(delta) > tol and quantum > 1:
            delta = quantum * round(delta / quantum)
        if delta > tol:
            zeros = delta
            self.gaps.append(Gap("gap", self.written, delta, stamp_ns, self.channel))
        elif -delta > tol:
            trim = min(-delta, n)
            self.gaps.append(Gap("overlap", self.written, trim, stamp_ns, self.channel))
        self.received += n
        self.trimmed += trim
        self.written += zeros + n - trim
        return zeros, trim


class Assembler:
    """Collects per-channel sample streams and writes the frames all channels have.

    For one interleaved topic there is one "lane" of ``channels`` columns;
    for per-channel topics one lane per topic (mono).  ``sink`` receives
    ``(frames, channels)`` arrays in order.
    """

    def __init__(self, lanes: int, dtype: np.dtype[Any], sink: Callable[[np.ndarray], None]) -> None:
        self.lanes = lanes
        self.dtype = dtype
        self.sink = sink
        self.buffers: list[list[np.ndarray]] = [[] for _ in range(lanes)]
        self.lengths = [0] * lanes
        self.total = 0

    def push(self, lane: int, zeros: int, samples: np.ndarray) -> None:
        if zeros:
            self.buffers[lane].append(np.zeros((zeros, samples.shape[1]), dtype=self.dtype))
            self.lengths[lane] += zeros
        if len(samples):
            self.buffers[lane].append(samples)
            self.lengths[lane] += len(samples)
        self._flush(min(self.lengths))

    def _flush(self, n: int) -> None:
        if n <= 0:
            return
        parts = []
        for lane in range(self.lanes):
            data = np.concatenate(self.buffers[lane]) if len(self.buffers[lane]) > 1 else self.buffers[lane][0]
            parts.append(data[:n])
            rest = data[n:]
            self.buffers[lane] = [rest] if len(rest) else []
            self.lengths[lane] -= n
        self.sink(parts[0] if self.lanes == 1 else np.concatenate(parts, axis=1))
        self.total += n

    def finish(self) -> list[int]:
        """Pad the shorter lanes with zeros at the end; returns each lane's padding (samples)."""
        longest = max(self.lengths)
        pads = []
        for lane in range(self.lanes):
            pad = longest - self.lengths[lane]
            pads.append(pad)
            if pad:
                width = self.buffers[lane][0].shape[1] if self.buffers[lane] else 1
                self.buffers[lane].append(np.zeros((pad, width), dtype=self.dtype))
                self.lengths[lane] += pad
        self._flush(longest)
        return pads


def channel_number(topic: str) -> int | None:
    """The last number in a topic name: ``/audio/channel3`` -> 3."""
    digits = ""
    for ch in reversed(topic):
        if ch.isdigit():
            digits = ch + digits
        elif digits:
            break
    return int(digits) if digits else None


def samples_for(duration_ns: int, rate: int) -> int:
    return int(math.floor(duration_ns * rate / 1e9 + 1e-9))


def merge_lanes(gaps: list[Gap], lanes: Sequence[str]) -> list[Gap]:
    """Per-lane gaps -> the take's: one gap found at the same place in every lane is ``channel=None``.

    ``gaps`` carry their lane in ``channel`` (a name in ``lanes``); with a
    single lane (an interleaved topic) every gap is in all channels.
    """
    groups: dict[tuple[str, int, int], list[Gap]] = {}
    for g in gaps:
        groups.setdefault((g.kind, g.start_sample, g.length_samples), []).append(g)
    out = []
    for same in groups.values():
        if len(lanes) <= 1 or {g.channel for g in same} >= set(lanes):
            out.append(dataclasses.replace(same[0], stamp_ns=min(g.stamp_ns for g in same), channel=None))
        else:
            out.extend(same)
    return sorted(out, key=lambda g: (g.start_sample, g.kind, g.channel or ""))


def describe_gaps(gaps: Sequence[Gap], most: int = 5) -> str:
    """``2 gaps (512 samples zero-filled: ...), 0 overlaps (...)``, naming where each is and in which channel."""
    parts = []
    for kind, done in (("gap", "zero-filled"), ("overlap", "trimmed")):
        these = [g for g in gaps if g.kind == kind]
        where = ", ".join(f"{g.length_samples} at sample {g.start_sample} in {g.channel or 'all channels'}"
                          for g in these[:most])
        more = f", {len(these) - most} more" if len(these) > most else ""
        parts.append(f"{len(these)} {kind}s ({sum(g.length_samples for g in these)} samples {done}"
                     f"{': ' + where + more if these else ''})")
    return ", ".join(parts)
