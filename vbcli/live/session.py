"""The live node's logic, without ROS: audio chunks, camera frames and joint states in; AOI rows, beam
blocks and head commands out (``Outputs``).

It is the offline pipeline run as the data comes:

* audio: each chunk is placed on the sample clock as ``vbeam extract`` places
  it (``vbcli.bag.audio.SampleClock``: sample 0 is the first chunk's first
  sample, a gap is zero-filled, an overlap trimmed, both logged and
  counted); the chunk's samples are scaled as a take's 16-bit audio is read;
* frames: the detector of ``vbeam track`` (``DETECTORS``), the bearings of
  its detections through the camera model (``CameraInfo``, else the Kinect
  defaults) and the causal tracker (``BearingTracker``, as ``vbeam track``
  without ``--smooth``): one AOI row per frame;
* the beam: the offline method on a ``SteeredStream`` (``vbcli.dsp.streaming``):
  a frame of the beam is computed when its audio is in and its steering is
  final, so replaying a recording gives the offline beam (``beamformit-aoi``:
  the offline one made with its live reference channel and gain, but for its
  last hops: ``vbcli.dsp.beamformit_stream``);
* ``servo``: the simulator's visual-servo set-point logic
  (``vbcli.vision.servo.HeadServo``: the pan at the frame's capture plus the
  bearing of the best detection, deadband, pan limits), sent as a head pan
  command (the robot's controller moves the head).

Not thread-safe: the ROS side calls it under one lock (``detect`` needs none).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from vbcli.bag.audio import AudioFormat, Clock, SampleClock, check_finite, format_from_info
from vbcli.dsp.aoi import LostPolicy
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.dsp.beamformit_stream import BeamformItStream
from vbcli.dsp.methods import BeamParams, stream_beam
from vbcli.dsp.streaming import AoiFeed, SteeredStream, aoi_delays
from vbcli.errors import AudioFormatError, UsageError
from vbcli.geometry import KINECT, ArrayGeometry, CameraIntrinsics
from vbcli.live.messages import AoiRow
from vbcli.vision.detection import Detection
from vbcli.vision.pipeline import CameraModels, bearings, build_detector, check_options
from vbcli.vision.servo import HeadServo, ServoParams
from vbcli.vision.tracker import BearingTracker, TrackerConfig

LOG = logging.getLogger("vbcli.live")

#: Receive times jitter: a chunk placed by one is a gap or overlap only beyond this (as extract).
RECEIVE_TOLERANCE_S = 0.05
HEAD_PAN_JOINT = "head_pan_joint"


@dataclass(frozen=True)
class LiveConfig:
    method: str = "ds-aoi"
    method_options: Mapping[str, Any] = field(default_factory=dict)
    detector: str = "sign"
    detector_options: Mapping[str, Any] = field(default_factory=dict)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    lost: LostPolicy = field(default_factory=LostPolicy)
    geometry: ArrayGeometry = KINECT
    audio_format: AudioFormat | None = None  # from the options: an AudioInfo must agree with it
    header_stamps: bool = False  # audio placed by header stamps (AudioDataStamped), else by receive times
    clock: str = "auto"  # stamps, samples, or auto: stamps for header stamps, samples for receive times
    max_wait_s: float = 0.0  # the beam waits at most this long for a final steering (then steers with what is known)
    servo: ServoParams | None = None
    joint: str = HEAD_PAN_JOINT


class Outputs(Protocol):
    def aoi(self, row: AoiRow) -> None: ...

    def beam(self, stamp_ns: int, samples: np.ndarray) -> None:
        """``samples``: float32 mono, the beam from ``stamp_ns`` (the ROS time of its first sample)."""
        ...

    def head(self, stamp_ns: int, position_rad: float, duration_s: float) -> None: ...


@dataclass
class Counters:
    audio_messages: int = 0
    samples_in: int = 0  # samples received (per channel)
    samples_out: int = 0  # beam samples published
    gaps: int = 0
    gap_samples: int = 0  # zeros written for missing audio
    overlaps: int = 0
    trimmed_samples: int = 0
    frames: int = 0
    frames_out_of_order: int = 0  # frames older than the one before (dropped: the tracker needs time order)
    frames_before_audio: int = 0
    forced_frames: int = 0  # beam frames steered before their AOI was final (--max-wait)
    head_commands: int = 0

    def describe(self, rate: int | None) -> str:
        secs = f" ({self.samples_in / rate:.3f} s)" if rate else ""
        return (f"{self.audio_messages} audio messages, {self.samples_in} samples in{secs}, {self.samples_out} "
                f"beam samples out; {self.gaps} gaps ({self.gap_samples} samples zero-filled), {self.overlaps} "
                f"overlaps ({self.trimmed_samples} samples trimmed); {self.frames} frames "
                f"({self.frames_out_of_order} out of order, dropped); {self.forced_frames} beam frames steered "
                f"before their AOI was final; {self.head_commands} head commands")


class LiveSession:
    """Feed ``audio_info``, ``audio``, ``camera_info``, ``frame`` and ``joints`` as messages arrive;
    ``close`` at the end."""

    def __init__(self, config: LiveConfig, outputs: Outputs) -> None:
        self.config = config
        self.outputs = outputs
        self.counters = Counters()
        self.entry = BEAMFORMERS.entry(config.method)
        self.method = self.entry.build(**dict(config.method_options))
        self.params = BeamParams(c=config.geometry.speed_of_sound_m_s, lost=config.lost)
        # refused now (not at the first audio) when the method cannot run block by block (plain beamformit)
        stream_beam(self.method, config.geometry, self.params, config.geometry.n_mics, 16000,
                    lambda s: np.zeros((len(s), config.geometry.n_mics)))
        self.detector = build_detector(config.detector, dict(config.detector_options))
        self.tracker = BearingTracker(config.tracker)
        self.models = CameraModels(None, "CameraInfo yet")
        self._intr: CameraIntrinsics | None = None
        self.fmt: AudioFormat | None = config.audio_format
        self._info_seen: dict[str, Any] | None = None
        self.clock: SampleClock | None = None
        self._pending: tuple[int, int] | None = None  # the last chunk's (stamp, samples): placed by the next
        self._trim = 0  # samples still to drop for a confirmed overlap
        self.time_base_ns: int | None = None
        self.feed: AoiFeed | None = None
        self.beam: SteeredStream | None = None
        self._early_rows: list[AoiRow] = []
        self._last_frame_ns: int | None = None
        self._pans: deque[tuple[int, float]] = deque(maxlen=256)
        self.servo = HeadServo(lambda image: [], config.servo) if config.servo is not None else None
        self._last_command: float | None = None

    # ----------------------------------------------------------------- audio

    @property
    def rate(self) -> int | None:
        return self.fmt.rate if self.fmt is not None and self.clock is not None else None

    def audio_info(self, msg: Any, topic: str) -> None:
        """An ``audio_common_msgs/AudioInfo``: the format must agree with the options and stay the same."""
        fmt = format_from_info(msg, topic)
        key = {"channels": fmt.channels, "rate": fmt.rate, "format": fmt.sample_format, "coding": fmt.coding}
        if fmt.coding != "wave":
            raise AudioFormatError(f"{topic}: the audio is {fmt.describe()}; vbeam live needs PCM (coding wave)",
                                   hint="run audio_capture with format:=wave")
        if self._info_seen is not None and key != self._info_seen:
            raise AudioFormatError(f"{topic}: the audio format changed while running: {self._info_seen} -> {key}",
                                   hint="restart vbeam live after changing the capture settings")
        given = self.config.audio_format
        if given is not None and self._info_seen is None:
            mine = (given.channels, given.rate, given.sample_format)
            theirs = (fmt.channels, fmt.rate, fmt.sample_format)
            if mine != theirs:
                raise AudioFormatError(
                    f"{topic}: the audio is {fmt.describe()}, the options say {given.describe()}",
                    hint="drop --channels/--rate/--audio-format to take the AudioInfo's, or fix the capture")
        if self.clock is not None and self.fmt is not None and self._info_seen is None and (
                (self.fmt.channels, self.fmt.rate, self.fmt.sample_format) !=
                (fmt.channels, fmt.rate, fmt.sample_format)):
            raise AudioFormatError(f"{topic}: the AudioInfo ({fmt.describe()}) came after audio read as "
                                   f"{self.fmt.describe()}", hint="give the format with --channels/--rate/--audio-format")
        self._info_seen = key
        if self.clock is None:
            self.fmt = fmt

    def _start_audio(self, first_sample_ns: int, where: str, header: bool) -> None:
        if self.fmt is None:
            g = self.config.geometry
            self.fmt = AudioFormat(g.n_mics, 16000, "S16LE", origin="the defaults (no AudioInfo, no --rate)")
            LOG.warning("%s: no AudioInfo and no --channels/--rate: reading the audio as %s", where,
                        self.fmt.describe())
        fmt = self.fmt
        if fmt.channels != self.config.geometry.n_mics:
            raise AudioFormatError(
                f"{where}: {fmt.channels} audio channels ({fmt.origin}) but geometry {self.config.geometry.name!r} "
                f"has {self.config.geometry.n_mics} microphones", hint="pass --geometry FILE with one microphone "
                "per channel")
        floor = 0 if header else round(RECEIVE_TOLERANCE_S * fmt.rate)
        self.time_base_ns = first_sample_ns
        self.clock = SampleClock(fmt.rate, first_sample_ns, None, "first", where, floor,
                                 clock=_clock(self.config.clock, header))
        self.feed = AoiFeed(first_sample_ns, fmt.rate, self.config.lost, source="the live AOI")
        delays = aoi_delays(self.feed, self.config.geometry, self.params.c) if self.entry.needs_aoi else None
        frames, hop = stream_beam(self.method, self.config.geometry, self.params, fmt.channels, fmt.rate, delays)
        self.beam = SteeredStream(frames, hop, self.feed if self.entry.needs_aoi else None,
                                  round(self.config.max_wait_s * fmt.rate))
        for row in self._early_rows:
            self.feed.add(row.stamp_ns, row.degrees, row.state)
        self._early_rows = []
        LOG.info("audio: %s, sample 0 at %d ns", fmt.describe(), first_sample_ns)

    def audio(self, stamp_ns: int, payload: np.ndarray | bytes, where: str, header: bool = True) -> None:
        """One chunk: ``stamp_ns`` is its header stamp (first sample; ``header``) or its receive time."""
        if self.clock is None:
            self._start_audio(stamp_ns, where, header)
        assert self.fmt is not None and self.clock is not None and self.beam is not None
        self.counters.audio_messages += 1
        samples = self.fmt.decode(payload, f"{where} message {self.counters.audio_messages}")
        check_finite(samples, where, self.fmt)
        c = self.counters
        zeros, trim = self._place(stamp_ns, len(samples))
        if zeros:
            c.gaps += 1
            c.gap_samples += zeros
            LOG.warning("%s: %d samples (%.1f ms) missing before message %d: zero-filled", where, zeros,
                        zeros * 1e3 / self.fmt.rate, c.audio_messages)
            self._push(np.zeros((self.fmt.channels, zeros), np.float32))
        if trim:
            c.overlaps += 1
            c.trimmed_samples += trim
            LOG.warning("%s: %d samples before message %d repeat audio already received: trimmed", where, trim,
                        c.audio_messages)
            self._trim += trim
        c.samples_in += len(samples)
        drop = min(self._trim, len(samples))
        self._trim -= drop
        self._push(to_float(samples[drop:], self.fmt).T)

    def _place(self, stamp_ns: int, n: int) -> tuple[int, int]:
        """(zeros, samples to trim) before the chunk now arriving: the previous chunk placed as ``extract``
        places it, confirmed by this one (a lone late or early stamp is jitter), its edit applied here,
        before this chunk, as its samples went out already."""
        assert self.clock is not None
        pending, self._pending = self._pending, (stamp_ns, n)
        if pending is None:
            return 0, 0
        return self.clock.place(*pending, confirm=self.clock.offset(stamp_ns, n) - pending[1])

    def _push(self, block: np.ndarray) -> None:
        assert self.beam is not None
        self._emit(self.beam.push(block))

    def _emit(self, out: np.ndarray) -> None:
        if out.size and self.fmt is not None and self.time_base_ns is not None:
            start = self.counters.samples_out
            self.outputs.beam(self.time_base_ns + round(start * 1e9 / self.fmt.rate), out.astype(np.float32))
            self.counters.samples_out += out.size

    def beam_choices(self) -> dict[str, Any]:
        """What the live beam chose that the offline method would choose from the whole recording
        (``beamformit-aoi``: its reference channel and gain, and the latency they cost); {} for the others."""
        stream = self.beam.stream if self.beam is not None else None
        return stream.choices() if isinstance(stream, BeamformItStream) else {}

    # ----------------------------------------------------------------- camera and joints

    def camera_info(self, intr: CameraIntrinsics, where: str) -> None:
        if intr != self._intr:  # a new calibration (CameraInfo repeats the same one with every frame)
            self._intr = intr
            self.models = CameraModels(intr, where)

    def detect(self, image_bgr: np.ndarray) -> list[Detection]:
        """The detector on one frame (no session state: may run outside the lock)."""
        return list(self.detector(image_bgr))

    def frame(self, stamp_ns: int, width: int, height: int, dets: list[Detection], where: str) -> AoiRow | None:
        """One frame's detections -> its AOI row (published, and steering the beam)."""
        if self._last_frame_ns is not None and stamp_ns < self._last_frame_ns:
            self.counters.frames_out_of_order += 1
            LOG.warning("%s: frame stamped %d ns is older than the frame before (%d ns): dropped", where,
                        stamp_ns, self._last_frame_ns)
            return None
        self._last_frame_ns = stamp_ns
        self.counters.frames += 1
        camera = self.models.for_frame(width, height, where)  # type: ignore[arg-type]
        aois, scores = bearings(dets, camera, self.config.geometry.camera)
        sample = self.tracker.step(stamp_ns, aois, scores)
        self.tracker.history.clear()  # kept for offline smoothing only: live, it would grow for ever
        row = AoiRow(stamp_ns, sample.aoi_deg, sample.confidence, sample.state)
        self.outputs.aoi(row)
        if not self.entry.needs_aoi:
            pass  # a fixed steering: the rows are published, not kept
        elif self.feed is None:
            self.counters.frames_before_audio += 1
            self._early_rows.append(row)
        else:
            self.feed.add(row.stamp_ns, row.degrees, row.state)
            assert self.beam is not None
            self._emit(self.beam.run())
        if self.servo is not None:
            self._servo(stamp_ns, dets, aois)
        return row

    def joints(self, stamp_ns: int, names: list[str], positions: Any) -> None:
        if self.config.joint in names:
            self._pans.append((stamp_ns, float(positions[list(names).index(self.config.joint)])))

    def pan_at(self, stamp_ns: int) -> float | None:
        """The head pan (rad) at ``stamp_ns``, interpolated between joint states (None: none yet)."""
        if not self._pans:
            return None
        t = np.array([p[0] for p in self._pans], dtype=np.int64)
        v = np.array([p[1] for p in self._pans])
        return float(np.interp(float(stamp_ns - t[0]), (t - t[0]).astype(float), v))

    def _servo(self, stamp_ns: int, dets: list[Detection], aois: np.ndarray) -> None:
        assert self.servo is not None
        pan = self.pan_at(stamp_ns)
        if pan is None:
            return  # no joint state yet: the pan at capture is unknown
        p = self.servo.params
        good = [i for i, d in enumerate(dets) if d.score >= p.min_score]
        bearing = float(aois[max(good, key=lambda i: dets[i].score)]) if good else None
        self.servo.state.pan_rad = pan
        self.servo.observe(stamp_ns * 1e-9, bearing, pan)
        target = self.servo.update_setpoint(stamp_ns * 1e-9)
        # a new set-point, or the head not there yet (a command lost or overridden): (re)send it
        if self._last_command is None or target != self._last_command or \
                abs(math.degrees(target - pan)) > p.deadband_deg:
            self._last_command = target
            self.counters.head_commands += 1
            self.outputs.head(stamp_ns, target, max(abs(target - pan) / p.vmax_rad_s, 0.1))

    # ----------------------------------------------------------------- the end

    def close(self) -> Counters:
        """The end of the input: the rest of the beam (the last angle held, as offline)."""
        if self.beam is not None:
            if self._pending is not None and self.clock is not None:  # the last chunk, as extract ends
                zeros, trim = self.clock.place(*self._pending)
                if zeros or trim:
                    LOG.warning("the last audio message's stamp is %d samples off its place: not applied (the "
                                "audio ends there)", zeros or -trim)
            self._emit(self.beam.finish())
            self.counters.forced_frames = self.beam.stats.forced_frames
        return self.counters


def to_float(samples: np.ndarray, fmt: AudioFormat) -> np.ndarray:
    """``(frames, channels)`` PCM -> float32 as a take's audio is read (16-bit: x / 32768, exact)."""
    if samples.dtype.kind == "f":
        return samples.astype(np.float32)
    scale = {2: 32768.0, 3: 2.0**31, 4: 2.0**31}[fmt.sample_bytes]  # 24-bit comes left-aligned in int32
    return samples.astype(np.float32) * np.float32(1.0 / scale)



def live_config(method: str, method_options: Mapping[str, Any], detector: str, detector_options: Mapping[str, Any],
                lost_after_s: float, lost: str, lost_timeout_s: float, audio_format: str | None, channels: int | None,
                rate: int | None, header_stamps: bool, clock: str, max_wait_s: float, servo: bool,
                geometry: ArrayGeometry = KINECT) -> LiveConfig:
    """The session's configuration from the command's options (a bad option: ``UsageError`` now)."""
    check_options(detector, dict(detector_options))
    entry = BEAMFORMERS.entry(method)
    own = {o.name: o for o in entry.options}
    flags = {option.name: option.cli for option, _ in BEAMFORMERS.options()}
    for name in method_options:
        if name not in own:
            raise UsageError(f"{flags.get(name, name)} does not apply to --method {method}",
                             hint="--angle is for ds (a fixed direction); --window-ms for ds and ds-aoi; "
                             "--reference, --output-gain, --fractional, --config and --kaldi for beamformit-aoi")
    entry.resolve(dict(method_options))
    fmt = None
    if audio_format or channels or rate:
        fmt = AudioFormat(channels or geometry.n_mics, rate or 16000, (audio_format or "S16LE").upper(),
                          origin="--audio-format/--channels/--rate")
    policy = LostPolicy("blend" if lost == "blend" else "hold", timeout_s=lost_timeout_s)
    return LiveConfig(method=method, method_options=dict(method_options), detector=detector,
                      detector_options=dict(detector_options), tracker=TrackerConfig(lost_after_s=lost_after_s),
                      lost=policy, geometry=geometry, audio_format=fmt, header_stamps=header_stamps,
                      clock=clock, max_wait_s=max_wait_s,
                      servo=ServoParams() if servo else None)


def _clock(clock: str, header: bool) -> Clock:
    """``auto``: header stamps place the chunks; receive times do not (live, they measure the network and the
    node's own delays, not the capture): the sample count does, the first receive time is sample 0."""
    if clock == "auto":
        return "stamps" if header else "samples"
    return "samples" if clock == "samples" else "stamps"
