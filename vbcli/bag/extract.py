"""Bags (and plain recordings) -> takes: the library behind ``vbeam extract``.

One pass over the bag: every needed connection is read at once in time
order and each message is handled as it arrives: audio chunks are placed on
the sample clock (``vbcli.bag.audio``) and streamed into ``audio.wav``,
frames are written as they come, joints and the base pose are streamed into
their CSV tables.  Memory stays flat in the bag's size.  Only the first
AudioInfo message, and the first audio message of each audio topic (for the
time base), are looked up before the pass.

Timing (docs/format.md): ``time_base_ns`` is the ROS time of audio sample 0;
audio follows its sample clock (gaps -> zeros, overlaps -> trimmed, each
recorded in the manifest); frames, joints and poses keep their own stamps,
so audio and video are never shifted against each other.
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import logging
import math
import os
import re
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import soundfile as sf

from vbcli.audio import audio_writer, iter_blocks
from vbcli.bag.audio import (
    RATE_TOLERANCE,
    SAMPLE_FORMATS,
    Assembler,
    AudioFormat,
    Clock,
    SampleClock,
    StampAt,
    channel_number,
    check_finite,
    describe_gaps,
    format_from_frame,
    format_from_info,
    info_fields,
    likely_rate,
    merge_lanes,
)
from vbcli.bag.frames import FrameWriter
from vbcli.bag.mp3 import (
    Edit,
    Mp3FrameCounter,
    codec_trim,
    is_mp3_start,
    prepare_stream,
    splice,
)
from vbcli.bag.raw import Decoder, decoder
from vbcli.bag.sidecar import Window, find_references, has_truth, import_references, import_truth
from vbcli.bag.source import BagSource, Stop, conn_key, open_bag
from vbcli.bag.types import (
    AUDIO_DATA,
    AUDIO_DATA_STAMPED,
    AUDIO_INFO,
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    JOINT_STATE,
    TF_MESSAGE,
    Raw,
)
from vbcli.errors import AudioFormatError, BagError, GeometryError, UsageError
from vbcli.fsio import fingerprint_file, sha256_file, write_text
from vbcli.geometry import (
    KINECT,
    ArrayGeometry,
    CameraIntrinsics,
    load_geometry,
    parse_channel_order,
)
from vbcli.progress import Progress
from vbcli.take import (
    AUDIO_FILE,
    BASE_POSE_FILE,
    CAMERA_FILE,
    FRAMES_DIR,
    FRAMES_INDEX,
    JOINTS_FILE,
    TABLES,
    AudioStream,
    CameraStream,
    FramesStream,
    Gap,
    Manifest,
    Source,
    SourceFile,
    TableStream,
    create_take,
    file_ref,
    new_manifest,
    provenance,
    truth_dir_for,
    write_manifest,
)

LOG = logging.getLogger("vbcli.bag")

AUDIO_TYPES = (AUDIO_DATA_STAMPED, AUDIO_DATA)
IMAGE_TYPES = (COMPRESSED_IMAGE, IMAGE)
HEAD_JOINTS = ("head_pan_joint", "head_tilt_joint")
# JointState does not say which joints slide; these PR2 joints do (metres), all others are radians.
PRISMATIC_JOINTS = frozenset({"torso_lift_joint", "l_gripper_joint", "r_gripper_joint"})
ODOM_FRAMES = ("odom", "odom_combined")
BASE_FRAMES = ("base_link", "base_footprint")
NONE = "none"  # a topic option set to this skips the stream
MAX_FRAME_WORKERS = 4  # more do not help: reading the bag is then the limit
RECOVERED = {  # what --list says of a bag read by a recovery scan
    "ros1": "index missing: chunks read by scanning",
    "ros2-mcap": "summary missing: records read by scanning",
    "ros2-sqlite3": "no metadata.yaml, a left-over write-ahead log or a damaged database: rows read by scanning",
}
HARK_RATE = 16000  # HarkWave does not carry its rate: HARK's default unless --rate
HARK_SCALE = 32768.0
RECEIVE_TOLERANCE_S = 0.05
MP3_TOLERANCE_FRAMES = 4  # least stamp jitter ignored for MP3 packets, in MPEG frames  # least stamp jitter ignored with receive times (transport delays)


@dataclass(frozen=True)
class ExtractOptions:
    """What to take from the bag and how; ``None`` topics are auto-detected."""

    audio_topic: str | None = None  # a topic, or a glob matching one topic per channel
    audio_info_topic: str | None = None
    image_topic: str | None = None
    camera_info_topic: str | None = None
    joint_topic: str | None = None
    tf_topic: str | None = None
    joints: str | None = None  # comma list, "all", or None (head joints when present)
    start_s: float | None = None  # seconds from the bag's start
    end_s: float | None = None
    audio_format: str | None = None  # S16LE, S32LE, F32LE..., or mp3
    channels: int | None = None
    rate: int | None = None
    mp3_delay: int | None = None  # MP3 codec delay to remove (samples); None: the LAME tag's or LAME's standard
    audio_stamp: StampAt = "first"  # which sample a chunk's stamp marks
    stamps: Literal["auto", "header", "receive"] = "auto"
    clock: Clock = "stamps"  # what places the audio chunks: their stamps, or (samples) the sample count alone
    gap_tolerance_ms: float | None = None  # default: half a chunk
    every: int = 1
    max_fps: float | None = None
    geometry: str | None = None  # preset name or file; default kinect for 4 channels
    channel_order: str | None = None
    refs: Path | None = None
    truth: Path | None = None
    allow_truncated: bool = False
    source_hash: Literal["fingerprint", "full"] = "fingerprint"  # how the bag files are identified

    def parameters(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(self).items()}


@dataclass
class Result:
    """What extraction produced (for the command's summary)."""

    path: Path
    manifest: Manifest
    stopped: Stop | None = None
    warnings: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- listing


def list_bag(paths: Sequence[str | os.PathLike[str]]) -> dict[str, Any]:
    """Topics, types, message counts, duration (s) and mean rates (Hz) of a bag."""
    with open_bag(paths) as src:
        duration = src.duration_s
        return {
            "bag": [str(p) for p in paths],
            "format": src.fmt + (f" ({RECOVERED.get(src.fmt, 'read by scanning')})" if src.recovered else ""),
            "start_ns": src.start_ns,
            "duration_s": round(duration, 3),
            "messages": sum(t.count for t in src.topics()),
            "topics": [t.to_dict(duration) for t in src.topics()],
            "stopped": src.stopped.describe(src.start_ns) if src.stopped else None,
        }


def format_listing(info: dict[str, Any]) -> str:
    lines = [f"bag       {', '.join(info['bag'])} ({info['format']})",
             f"duration  {info['duration_s']:.3f} s, {info['messages']} messages, start {info['start_ns']} ns"]
    width = max([len(t["topic"]) for t in info["topics"]] + [5])
    twidth = max([len(t["type"]) for t in info["topics"]] + [4])
    lines.append(f"{'topic':<{width}}  {'type':<{twidth}}  {'count':>8}  {'rate':>10}")
    for t in info["topics"]:
        rate = f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] is not None else "-"
        lines.append(f"{t['topic']:<{width}}  {t['type']:<{twidth}}  {t['count']:>8}  {rate:>10}")
    if info.get("stopped"):
        lines.append(f"warning   {info['stopped']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- topic choice


def _topic_table(src: BagSource) -> str:
    return "\n".join(f"  {t.topic}  [{t.msgtype}, {t.count} messages]" for t in src.topics())


def _norm(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def _conns_by_topic(src: BagSource) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for conn in src.connections:
        out.setdefault(conn.topic, []).append(conn)
    return out


def _pick(src: BagSource, option: str | None, types: Sequence[str], role: str, flag: str,
          prefer: Sequence[str] = (), required: bool = False) -> str | None:
    """The topic for ``role``: the option's, the only candidate, a preferred one, or an error."""
    topics = _conns_by_topic(src)
    if option == NONE:
        return None
    if option is not None:
        name = _norm(option)
        if name not in topics:
            raise BagError(f"{src.name}: topic {name} is not in the bag; it has:\n{_topic_table(src)}",
                           hint=f"choose one of the topics above with {flag}")
        msgtype = topics[name][0].msgtype
        if msgtype not in types:
            raise BagError(f"{src.name}: topic {name} carries {msgtype}, not {' or '.join(types)}",
                           hint=f"choose a {role} topic with {flag}")
        return name
    cands = sorted(t for t, conns in topics.items() if conns[0].msgtype in types)
    if not cands:
        if required:
            raise BagError(f"{src.name}: no {role} topic ({' or '.join(types)}) in the bag; it has:\n"
                           f"{_topic_table(src)}", hint=f"name the topic with {flag}")
        return None
    if len(cands) == 1:
        return cands[0]
    for p in prefer:
        if p in cands:
            return p
    raise UsageError(
        f"{src.name}: {len(cands)} {role} topics, cannot choose: {', '.join(cands)}",
        hint=f"name one with {flag} TOPIC (or {flag} none to skip)",
    )


def _pick_audio(src: BagSource, option: str | None) -> list[str]:
    """One interleaved audio topic, or several per-channel topics in channel order."""
    topics = _conns_by_topic(src)
    audio = sorted(t for t, c in topics.items() if _is_audio(src, c[0].msgtype))
    if option == NONE:
        return []
    if option is not None and any(ch in option for ch in "*?["):
        pattern = _norm(option)
        chosen = [t for t in audio if fnmatch.fnmatchcase(t, pattern)]
        if not chosen:
            raise BagError(f"{src.name}: no audio topic matches {pattern}; the bag has:\n{_topic_table(src)}",
                           hint="give --audio-topic a topic or a glob such as 'audio/channel*'")
        return _channel_sorted(chosen, src)
    if option is not None:
        types = AUDIO_TYPES + tuple({c.msgtype for c in src.connections if _is_audio(src, c.msgtype)})
        return [t for t in [_pick(src, option, types, "audio", "--audio-topic")] if t]
    if not audio:
        return []
    if len(audio) == 1:
        return audio
    # Per-channel topics: all candidates ``<prefix><n>`` with one prefix.
    prefixes = {re.sub(r"\d+$", "", t) for t in audio}
    if len(prefixes) == 1 and all(channel_number(t) is not None and re.search(r"\d+$", t) for t in audio):
        LOG.info("audio: %d per-channel topics %s*", len(audio), prefixes.pop())
        return _channel_sorted(audio, src)
    # audio_capture publishes the same audio as AudioData and AudioDataStamped: take the stamped one.
    stamped = [t for t in audio if topics[t][0].msgtype == AUDIO_DATA_STAMPED]
    if len(stamped) == 1 and len(audio) == 2:
        return stamped
    raise UsageError(
        f"{src.name}: {len(audio)} audio topics, cannot choose: {', '.join(audio)}",
        hint="name one with --audio-topic TOPIC, or a glob for one topic per channel "
        "(--audio-topic 'audio/channel*')",
    )


def _channel_sorted(topics: list[str], src: BagSource) -> list[str]:
    if len(topics) == 1:
        return topics
    numbers = {t: channel_number(t) for t in topics}
    unnumbered = [t for t, n in numbers.items() if n is None]
    if unnumbered:
        raise BagError(f"{src.name}: per-channel audio topics need a channel number in the name: "
                       f"{', '.join(unnumbered)}")
    if len(set(numbers.values())) != len(topics):
        raise BagError(f"{src.name}: per-channel audio topics repeat a channel number: {', '.join(topics)}")
    return sorted(topics, key=lambda t: numbers[t])  # type: ignore[arg-type,return-value]


def _pick_info(src: BagSource, option: str | None, audio: list[str]) -> str | None:
    topics = _conns_by_topic(src)
    if option is not None:
        return _pick(src, option, (AUDIO_INFO,), "AudioInfo", "--audio-info-topic")
    cands = sorted(t for t, c in topics.items() if c[0].msgtype == AUDIO_INFO)
    if len(cands) <= 1 or not audio:
        return cands[0] if cands else None
    # The AudioInfo in the audio topic's namespace (audio_capture: /audio/audio + /audio/audio_info).
    ref = audio[0]
    best = sorted(cands, key=lambda t: -len(os.path.commonprefix([t, ref])))
    if len(os.path.commonprefix([best[0], ref])) > len(os.path.commonprefix([best[1], ref])):
        return best[0]
    raise UsageError(f"{src.name}: {len(cands)} AudioInfo topics, cannot choose: {', '.join(cands)}",
                     hint="name one with --audio-info-topic TOPIC")


def _image_preference(src: BagSource) -> list[str]:
    """``X`` and ``X/compressed`` are the same frames: prefer the compressed (as recorded)."""
    topics = _conns_by_topic(src)
    imgs = [t for t, c in topics.items() if c[0].msgtype in IMAGE_TYPES]
    pairs = [t for t in imgs if t.endswith("/compressed") and t.removesuffix("/compressed") in imgs]
    if len(pairs) == 1 and len(imgs) == 2:
        return pairs
    return []


# --------------------------------------------------------------------------- helpers


def _stamp(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _first(src: BagSource, conn: Any, start: int | None, stop: int | None) -> tuple[int, Raw] | None:
    gen = src.messages([conn], start=start, stop=stop)
    try:
        for _c, t, raw in gen:
            return t, raw
    finally:
        gen.close()
    return None


def _fields(src: BagSource, msgtype: str) -> set[str]:
    fielddefs = src.typestore.fielddefs.get(msgtype)
    return {name for name, _ in fielddefs[1]} if fielddefs else set()


def _is_audio(src: BagSource, msgtype: str) -> bool:
    """AudioData(Stamped), a frame that states its own format (ODAS AudioFrame), or HARK's HarkWave."""
    if msgtype in AUDIO_TYPES:
        return True
    names = _fields(src, msgtype)
    return ({"data", "format", "channel_count", "sampling_frequency"} <= names) or _is_hark(names)


def _is_hark(names: set[str]) -> bool:
    return {"nch", "length", "src"} <= names


def _audio_payload(msg: Any, msgtype: str) -> np.ndarray:
    """The chunk's bytes (``uint8``), or for HarkWave its ``(frames, channels)`` float32 samples."""
    if msgtype == AUDIO_DATA_STAMPED:
        return msg.audio.data
    if hasattr(msg, "src") and hasattr(msg, "nch"):
        if not len(msg.src):
            return np.zeros((0, int(msg.nch)), np.float32)
        # HARK carries 16-bit-scaled floats, channel by channel: scale to [-1, 1) (exact: a power of 2)
        return np.stack([np.asarray(v.wavedata, np.float32) for v in msg.src], axis=1) / np.float32(HARK_SCALE)
    return msg.data


def _looks_like_mp3(src: BagSource, conn: Any, msgtype: str) -> bool:
    """The first packet starts an MP3 stream (which states its own rate and channels)."""
    got = _first(src, conn, None, None)
    if got is None:
        return False
    payload = _audio_payload(src.deserialize(got[1], msgtype), msgtype)
    return payload.ndim == 1 and is_mp3_start(np.asarray(payload, np.uint8).tobytes())


def _chunk_frames(payload: np.ndarray, fmt: AudioFormat, lane_channels: int) -> int:
    return payload.shape[0] if payload.ndim == 2 else len(payload) // (fmt.sample_bytes * lane_channels)


def resolve_geometry(spec: str | None, channel_order: str | None, channels: int) -> ArrayGeometry:
    """The array geometry for ``channels`` audio channels (``--geometry``, ``--channel-order``)."""
    if spec is not None:
        geo = load_geometry(spec)
    elif channels in (0, KINECT.n_mics):
        geo = KINECT
    else:
        LOG.warning("no --geometry for %d-channel audio: microphone positions recorded as unknown", channels)
        geo = ArrayGeometry(
            name="unknown", mics_m=((0.0, 0.0, 0.0),) * channels,
            channel_names=tuple(f"ch{i + 1}" for i in range(channels)),
            note="microphone positions unknown: extract with --geometry FILE to beamform",
        )
    if channels and geo.n_mics != channels:
        raise GeometryError(
            f"the audio has {channels} channels, geometry {geo.name!r} has {geo.n_mics} microphones",
            hint="give --geometry FILE describing this array (docs/format.md)",
        )
    if channel_order:
        geo = geo.reordered(parse_channel_order(channel_order, geo.n_mics))
    return geo


def source_files(paths: Sequence[Path], full_hash: bool) -> list[SourceFile]:
    """The input files (a ROS 2 bag directory: its files), each fingerprinted, and hashed in full if asked."""
    out = []
    for p in paths:
        files = sorted(x for x in p.iterdir() if x.is_file()) if p.is_dir() else [p]
        for f in files:
            out.append(SourceFile(str(f), sha256_file(f, 1 << 22) if full_hash else None, f.stat().st_size,
                                  fingerprint_file(f)))
    return out


def _provenance(params: dict[str, Any], files: list[SourceFile]) -> Any:
    entry = provenance("extract", params)
    return dataclasses.replace(entry, inputs={f.path: f.identity for f in files})


class _Table:
    """A CSV table streamed row by row (the take is in a temporary directory until complete)."""

    def __init__(self, path: Path, table: str, extra: Sequence[str], where: str) -> None:
        self.path = path
        self.table = table
        self.columns = TABLES[table].header_for(extra)
        self.where = where
        self._handle = open(path, "w", encoding="utf-8", newline="")  # noqa: SIM115 (closed by close())
        self._csv = csv.writer(self._handle, lineterminator="\n")
        self._csv.writerow(self.columns)
        self.rows = 0
        self.dropped = 0
        self._last: int | None = None

    def add(self, stamp_ns: int, values: Sequence[float]) -> None:
        if self._last is not None and stamp_ns < self._last:
            self.dropped += 1
            if self.dropped == 1:
                LOG.warning("%s: stamp %d ns goes backwards (previous %d ns); dropping such rows",
                            self.where, stamp_ns, self._last)
            return
        self._last = stamp_ns
        self._csv.writerow([str(int(stamp_ns))] + ["nan" if v != v else repr(float(v)) for v in values])
        self.rows += 1

    def close(self) -> None:
        self._handle.close()

    def stream(self, root: Path) -> TableStream:
        return TableStream(file_ref(root, self.path.name), self.table, self.rows, tuple(self.columns), "extract")


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def camera_info_intrinsics(msg: Any) -> dict[str, Any]:
    """A ``sensor_msgs/CameraInfo`` (ROS 1 or 2 field names) -> camera.json's fields."""
    k = getattr(msg, "k", None)
    if k is None:
        k = msg.K
    d = getattr(msg, "d", None)
    if d is None:
        d = msg.D
    intr = CameraIntrinsics(
        width=int(msg.width), height=int(msg.height), fx=float(k[0]), fy=float(k[4]), cx=float(k[2]),
        cy=float(k[5]), distortion_model=str(msg.distortion_model) or "plumb_bob",
        distortion=tuple(float(v) for v in d),
    )
    return {**intr.to_dict(), "frame_id": str(msg.header.frame_id)}


# --------------------------------------------------------------------------- the audio format


def _info_in_effect(src: BagSource, topic: str, start: int | None) -> Any:
    """The AudioInfo that describes the audio from ``start`` on: the last one before it, else the first."""
    conns = _conns_by_topic(src)[topic]
    last = None
    if start is not None:
        for _c, _t, raw in src.messages(conns, stop=start + 1):
            last = raw
    if last is None:
        got = _first(src, conns[0], None, None)
        last = got[1] if got is not None else None
    return src.deserialize(last, AUDIO_INFO) if last is not None else None


class _InfoWatch:
    """The AudioInfo messages of the pass: a changed format is refused (one take, one format), others noted."""

    def __init__(self, topic: str, msg: Any, bag_start_ns: int) -> None:
        self.topic = topic
        self.current = info_fields(msg)
        self.bag_start_ns = bag_start_ns
        self.notes: list[str] = []

    @staticmethod
    def describe(key: dict[str, Any]) -> str:
        return (f"{key['coding']}{', ' + key['format'] if key['coding'] != 'mp3' else ''}, {key['channels']} ch, "
                f"{key['rate']} Hz")

    def see(self, t: int, msg: Any) -> None:
        new = info_fields(msg)
        if new == self.current:
            return
        at = (t - self.bag_start_ns) / 1e9
        if any(new[k] != self.current[k] for k in ("coding", "channels", "rate", "format")):
            raise AudioFormatError(
                f"{self.topic}: the AudioInfo changes at {t} ns ({at:.3f} s into the bag) from "
                f"{self.describe(self.current)} to {self.describe(new)}: one take's audio has one format",
                hint=f"extract the parts before and after the change into separate takes (--end {at:.3f} and "
                f"--start {at:.3f})",
            )
        self.notes.append(f"{self.topic}: AudioInfo bitrate {self.current['bitrate']} -> {new['bitrate']} bit/s "
                          f"at {t} ns")
        self.current = new


def _audio_format(src: BagSource, opts: ExtractOptions, info_topic: str | None, audio: list[str],
                  info_msg: Any) -> AudioFormat:
    conns = _conns_by_topic(src)
    base: AudioFormat | None = None
    audio_type = conns[audio[0]][0].msgtype
    if _is_hark(_fields(src, audio_type)):
        first = _first(src, conns[audio[0]][0], None, None)
        if first is not None:
            msg = src.deserialize(first[1], audio_type)
            base = AudioFormat(int(msg.nch), opts.rate or HARK_RATE, "F32LE",
                               origin=f"HarkWave on {audio[0]} ({'--rate' if opts.rate else 'HARK default rate'}, "
                               f"samples scaled by 1/{HARK_SCALE:g})")
            return base
    elif audio_type not in AUDIO_TYPES:  # a self-describing frame (ODAS AudioFrame...)
        first = _first(src, conns[audio[0]][0], None, None)
        if first is not None:
            base = format_from_frame(src.deserialize(first[1], audio_type), audio[0])
    elif info_topic is not None and info_msg is not None:
        base = format_from_info(info_msg, info_topic)
    given = {"audio_format": opts.audio_format, "channels": opts.channels, "rate": opts.rate}
    if base is None and opts.audio_format is None and _looks_like_mp3(src, conns[audio[0]][0], audio_type):
        LOG.info("%s: no AudioInfo, the payload is an MP3 stream", audio[0])
        return AudioFormat(1, opts.rate or 1, "S16LE", "mp3", origin=f"the MP3 frame headers on {audio[0]}")
    if base is None:
        coding = "mp3" if (opts.audio_format or "").lower() == "mp3" else "wave"
        missing = [f"--{k.replace('_', '-')}" for k, v in given.items() if v is None]
        channels = opts.channels if opts.channels is not None else (len(audio) if len(audio) > 1 else None)
        if coding == "mp3":
            # an MP3 stream states its own rate and channels
            return AudioFormat(channels or 1, opts.rate or 1, "S16LE", "mp3", origin="--audio-format mp3")
        if channels is not None and "--channels" in missing:
            missing.remove("--channels")
        if missing:
            raise UsageError(
                f"{src.name}: audio topic {audio[0]} has no AudioInfo in the bag, so its sample format is unknown",
                hint=f"give {' '.join(missing)} (e.g. --audio-format S16LE --channels 4 --rate 16000; "
                f"formats: {', '.join(SAMPLE_FORMATS)} or mp3)",
            )
        return AudioFormat(int(channels or 1), int(opts.rate or 0), str(opts.audio_format).upper(),
                           origin="--audio-format/--channels/--rate")
    fmt = base
    if opts.audio_format is not None:
        if opts.audio_format.lower() == "mp3":
            fmt = dataclasses.replace(fmt, coding="mp3", sample_format="S16LE")
        else:
            fmt = dataclasses.replace(fmt, coding="wave", sample_format=opts.audio_format.upper())
    if opts.channels is not None:
        fmt = dataclasses.replace(fmt, channels=opts.channels)
    if opts.rate is not None:
        fmt = dataclasses.replace(fmt, rate=opts.rate)
    if fmt != base:
        fmt = dataclasses.replace(fmt, origin=f"{base.origin} overridden by the options")
        LOG.warning("audio format from the options (%s) replaces %s (%s)", fmt.describe(), base.origin,
                    base.describe())
    return fmt


# --------------------------------------------------------------------------- extraction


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


def extract_bag(
    bags: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    opts: ExtractOptions = ExtractOptions(),
    overwrite: bool = False,
    progress: Progress | None = None,
    argv_params: dict[str, Any] | None = None,
    jobs: int = 0,
) -> Result:
    """Extract one recording (one ROS 2 bag or ROS 1 bag files) into the take ``out``.

    ``jobs``: processes that hash and write the frames (0: one per core, at most ``MAX_FRAME_WORKERS``);
    the take does not depend on it.
    """
    paths = [Path(b) for b in bags]
    with ExitStack() as stack:
        src = stack.enter_context(open_bag(paths))
        if not src.connections or not any(t.count for t in src.topics()):
            raise BagError(f"{src.name}: the bag is empty (no messages)"
                           + (f"; {src.stopped.describe()}" if src.stopped else ""))
        conns = _conns_by_topic(src)
        audio = _pick_audio(src, opts.audio_topic)
        info_topic = _pick_info(src, opts.audio_info_topic, audio) if audio else None
        image = _pick(src, opts.image_topic, IMAGE_TYPES, "image", "--image-topic", prefer=_image_preference(src))
        # the CameraInfo beside the image: /cam/rgb/image_raw[/compressed] -> /cam/rgb/camera_info
        caminfo_prefer = [image.removesuffix("/compressed").rsplit("/", 1)[0] + "/camera_info"] if image else []
        caminfo = _pick(src, opts.camera_info_topic, (CAMERA_INFO,), "camera info", "--camera-info-topic",
                        prefer=caminfo_prefer)
        joint = _pick(src, opts.joint_topic, (JOINT_STATE,), "joint state", "--joint-topic",
                      prefer=["/joint_states"])
        tf = _pick(src, opts.tf_topic, (TF_MESSAGE,), "tf", "--tf-topic", prefer=["/tf"])
        if not audio and opts.audio_topic != NONE:
            LOG.warning("%s: no audio topic (AudioData/AudioDataStamped): the take has no audio", src.name)

        start = src.start_ns + round(opts.start_s * 1e9) if opts.start_s is not None else None
        stop = src.start_ns + round(opts.end_s * 1e9) if opts.end_s is not None else None
        if start is not None and stop is not None and stop <= start:
            raise UsageError(f"--end {opts.end_s} s is not after --start {opts.start_s} s")

        audio_type = conns[audio[0]][0].msgtype if audio else ""
        for t in audio:
            if conns[t][0].msgtype != audio_type:
                raise BagError(f"{src.name}: per-channel audio topics mix {audio_type} and {conns[t][0].msgtype}")
        has_header = bool(audio) and "header" in _fields(src, audio_type)
        use_header = opts.stamps != "receive" and has_header
        if opts.stamps == "header" and audio and not has_header:
            raise UsageError(f"{audio[0]}: {audio_type} has no header stamp", hint="use --stamps receive or auto")
        frame_header = opts.stamps != "receive"

        info_msg = (_info_in_effect(src, info_topic, start)
                    if info_topic is not None and audio_type in AUDIO_TYPES else None)
        fmt = _audio_format(src, opts, info_topic, audio, info_msg) if audio else None
        if opts.mp3_delay is not None and fmt is not None and fmt.coding != "mp3":
            LOG.warning("--mp3-delay is for MP3 audio; %s carries %s: ignored", audio[0], fmt.describe())
        if opts.clock == "samples" and opts.gap_tolerance_ms is not None:
            LOG.warning("--gap-tolerance has no effect with --clock samples (no gaps are looked for): ignored")
        if fmt is None or fmt.coding != "mp3":  # check --geometry/--channel-order before the long pass
            resolve_geometry(opts.geometry, opts.channel_order,
                             0 if fmt is None else (len(audio) if len(audio) > 1 else fmt.channels))
        early_notes: list[str] = []
        if use_header and opts.stamps == "auto":
            got = _first(src, conns[audio[0]][0], start, stop)
            if got is not None and _stamp(src.deserialize(got[1], audio_type)) == 0:
                use_header = False
                LOG.warning("%s: the audio header stamps are zero: using the bag receive times", audio[0])
                early_notes.append("audio header stamps are zero: receive times used")

        def first_sample_ns(got: tuple[int, Raw]) -> int:
            """ROS time of the first sample of an audio message (receive time, raw bytes)."""
            t, raw = got
            msg = src.deserialize(raw, audio_type)
            stamp = _stamp(msg) if use_header else t
            if opts.audio_stamp == "end" and fmt is not None and fmt.coding != "mp3":
                lane_channels = 1 if len(audio) > 1 else fmt.channels
                n = _chunk_frames(_audio_payload(msg, audio_type), fmt, lane_channels)
                stamp -= round(n * 1e9 / fmt.rate)
            return stamp

        # Time base: the earliest first sample over the audio topics in the window;
        # origin: the first sample of the whole bag (references and truth are relative to it).
        base_ns: int | None = None
        origin_ns: int | None = None
        if audio and fmt is not None:
            firsts = [first_sample_ns(got) for t in audio
                      if (got := _first(src, conns[t][0], start, stop)) is not None]
            base_ns = min(firsts) if firsts else None
            whole = _first(src, conns[audio[0]][0], None, None) if start is not None else None
            origin_ns = first_sample_ns(whole) if whole is not None else base_ns

        # --source-hash full: the bag is hashed in a thread while the pass reads it (hashlib releases the GIL)
        hasher = stack.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix="vbeam-hash"))
        files_future = hasher.submit(source_files, paths, opts.source_hash == "full")
        params = opts.parameters() | (argv_params or {})
        take = stack.enter_context(create_take(out, overwrite))
        result = _run_pass(src, take, opts, fmt, audio, audio_type, info_topic, info_msg, image, caminfo, joint, tf,
                           start, stop, base_ns, use_header, frame_header, progress,
                           jobs or min(MAX_FRAME_WORKERS, os.cpu_count() or 1))
        geometry = resolve_geometry(opts.geometry, opts.channel_order, result["channels"])
        streams: dict[str, Any] = result["streams"]
        if not any(streams.values()):
            span = ""
            if start is not None or stop is not None:
                span = f" between {opts.start_s or 0:g} s and {opts.end_s if opts.end_s is not None else src.duration_s:g} s"
            raise BagError(f"{src.name}: nothing to extract{span} (no audio, frames, camera info, joints or tf)",
                           hint=f"the bag lasts {src.duration_s:.3f} s; see vbeam extract --list {src.paths[0]}")
        if audio and streams.get("audio") is None:
            LOG.warning("%s: no audio messages in the extracted span: the take has no audio", audio[0])
        time_base = base_ns if base_ns is not None and streams.get("audio") else result["first_ns"]
        if streams.get("audio") is not None:  # per-channel gaps: topic -> the channel's name
            names = dict(zip(audio, geometry.channel_names, strict=True)) if len(audio) > 1 else {}
            gaps = tuple(dataclasses.replace(g, channel=names.get(g.channel, g.channel)) if g.channel else g
                         for g in streams["audio"].gaps)
            streams["audio"] = dataclasses.replace(streams["audio"], channel_names=geometry.channel_names, gaps=gaps)
            if gaps:
                LOG.warning("audio: %s", describe_gaps(gaps))
        # references and ground truth
        refs_src = opts.refs
        truth_src = opts.truth
        auto = truth_dir_for(paths[0])
        if refs_src is None and truth_src is None and auto.is_dir():
            LOG.info("references and truth from %s", auto)
            refs_src = auto if find_references(auto) else None
            truth_src = auto if has_truth(auto) else None
        audio_stream = streams.get("audio")
        if (refs_src or truth_src) and audio_stream is not None and origin_ns is not None:
            window = Window((time_base - origin_ns) / 1e9, audio_stream.duration_s, time_base,
                            audio_stream.sample_rate_hz)
            if refs_src:
                streams["references"] = import_references(Path(refs_src), take, window)
            if truth_src:
                streams["truth"] = import_truth(Path(truth_src), take, window)
        elif refs_src or truth_src:
            LOG.warning("references/truth need the audio to align with; left out")
        files = files_future.result()
        notes = early_notes + list(result["notes"])
        if src.stopped:
            notes.append("truncated: " + src.stopped.describe(src.start_ns))
        topics = {k: v for k, v in (("audio", ",".join(audio)), ("audio_info", info_topic), ("image", image),
                                    ("camera_info", caminfo), ("joints", joint), ("tf", tf)) if v}
        if len(audio) > 1:
            topics.update({name: t for name, t in zip(geometry.channel_names, audio, strict=True)})
            notes.append("channel order: " + ", ".join(f"{n}={t}" for n, t in
                                                        zip(geometry.channel_names, audio, strict=True)))
        source = Source(kind="rosbag", files=tuple(files), topics=topics,
                        stamps=("header" if use_header else "receive") if audio else
                        ("header" if frame_header else "receive"), notes="; ".join(notes))
        manifest = new_manifest(geometry, source, time_base or 0).with_streams(**streams)
        manifest = manifest.with_provenance(_provenance(params, files))
        write_manifest(take, manifest)
    final = Result(Path(out), manifest, src.stopped)
    if src.stopped and not opts.allow_truncated:
        raise BagError(
            f"the bag is truncated or corrupt: {src.stopped.describe(src.start_ns)}; the readable part was "
            f"extracted into {out}",
            hint="pass --allow-truncated to accept the readable part (exit status 0)",
        )
    return final


def _decoders(src: BagSource, roles: dict[tuple[int, int], str], audio_type: str,
              use_header: bool) -> dict[tuple[int, int], Decoder]:
    """Connection id -> ``raw -> tuple`` for the bulk roles (vbcli.bag.raw: fast where the layout is standard).

    audio: ``(stamp_ns, payload)``; image: ``(stamp_ns, format, data)`` for
    CompressedImage, ``(stamp_ns, height, width, encoding, is_bigendian, step, data)`` for Image;
    joint: ``(stamp_ns, names, positions)``.
    """
    slow: dict[str, Callable[[Any], tuple[Any, ...]]] = {
        "audio": lambda msg: (_stamp(msg) if use_header else 0, _audio_payload(msg, audio_type)),
        "joint": lambda msg: (_stamp(msg), msg.name, msg.position),
    }
    out: dict[tuple[int, int], Decoder] = {}
    for conn in src.connections:
        role = roles.get(conn_key(conn))
        if role == "image":
            fn: Callable[[Any], tuple[Any, ...]] = (
                (lambda msg: (_stamp(msg), str(msg.format), msg.data)) if conn.msgtype == COMPRESSED_IMAGE
                else (lambda msg: (_stamp(msg), int(msg.height), int(msg.width), str(msg.encoding),
                                   int(msg.is_bigendian), int(msg.step), msg.data)))
        elif role in slow:
            fn = slow[role]
        else:
            continue
        out[conn_key(conn)] = decoder(src.typestore, src.fmt, conn.msgtype, src.deserialize, fn)
    return out


def _run_pass(src: BagSource, take: Path, opts: ExtractOptions, fmt: AudioFormat | None, audio: list[str],
              audio_type: str, info_topic: str | None, info_msg: Any, image: str | None, caminfo: str | None,
              joint: str | None, tf: str | None, start: int | None, stop: int | None, base_ns: int | None,
              use_header: bool, frame_header: bool, progress: Progress | None, jobs: int) -> dict[str, Any]:
    conns = _conns_by_topic(src)
    lanes = {conn_key(c): i for i, t in enumerate(audio) for c in conns[t]}
    roles: dict[tuple[int, int], str] = {conn_key(c): "audio" for t in audio for c in conns[t]}
    watch = _InfoWatch(info_topic, info_msg, src.start_ns) if info_topic and info_msg is not None else None
    for role, topic in (("image", image), ("caminfo", caminfo), ("joint", joint), ("tf", tf),
                        ("audioinfo", info_topic if watch else None)):
        if topic:
            roles.update({conn_key(c): role for c in conns[topic]})
    wanted = [c for c in src.connections if conn_key(c) in roles]
    notes: list[str] = []
    streams: dict[str, Any] = {}
    with ExitStack() as stack:
        audio_state: _AudioState | None = None
        handle: sf.SoundFile | None = None
        spool = None
        if fmt is not None and audio and base_ns is not None:
            if fmt.coding == "mp3":
                spool = stack.enter_context(open(take / ".audio.mp3.partial", "wb"))
                sink = None
            else:
                channels = len(audio) if len(audio) > 1 else fmt.channels
                handle = stack.enter_context(audio_writer(take / AUDIO_FILE, fmt.rate, channels, fmt.subtype))
                sink = _BlockSink(handle, fmt.rate)
            audio_state = _AudioState(fmt, audio, audio_type, base_ns, opts, sink, spool, use_header)
        frames = stack.enter_context(FrameWriter(take, image, opts.every, opts.max_fps, jobs)) if image else None
        camera: dict[str, Any] | None = None
        joints_table: _Table | None = None
        joint_names: list[str] = []
        last_names: list[str] | None = None
        picks: list[int] = []
        pose_table: _Table | None = None
        pose_pair: tuple[str, str] | None = None
        first_ns: int | None = None
        t0 = start if start is not None else src.start_ns
        total = ((stop if stop is not None else src.end_ns) - t0) / 1e9
        decode = _decoders(src, roles, audio_type, use_header)
        for conn, t, raw in src.messages(wanted, start=start, stop=stop):
            key = conn_key(conn)
            role = roles[key]
            if role == "audio":
                if audio_state is not None:
                    stamp, payload = decode[key](raw)
                    audio_state.add(lanes[key], stamp if use_header else t, payload)
            elif role == "image" and frames is not None:
                stamp, *content = decode[key](raw)
                stamp = stamp if frame_header else t
                if frames.wants(stamp):
                    if conn.msgtype == COMPRESSED_IMAGE:
                        frames.add_compressed(stamp, content[1], content[0], src.locate(content[1]))
                    else:
                        height, width, encoding, bigendian, step, data = content
                        frames.add_raw(stamp, height, width, encoding, bigendian, step, data, src.locate(data))
                    first_ns = stamp if first_ns is None else first_ns
            elif role == "audioinfo" and watch is not None:
                watch.see(t, src.deserialize(raw, AUDIO_INFO))
            elif role == "caminfo":
                if camera is None:
                    camera = camera_info_intrinsics(src.deserialize(raw, CAMERA_INFO))
            elif role == "joint":
                stamp, names, pos = decode[key](raw)
                if joints_table is None:
                    joint_names = _choose_joints(opts.joints, [str(n) for n in names], joint or "")
                    joints_table = _Table(take / JOINTS_FILE, "joints", [_joint_column(n) for n in joint_names],
                                          joint or "")
                    stack.callback(joints_table.close)
                if names != last_names:  # the name -> position index changes rarely: cache it
                    last_names = list(names)
                    index = {n: i for i, n in enumerate(last_names)}
                    picks = [index.get(n, -1) for n in joint_names]
                values = [float(pos[i]) if 0 <= i < len(pos) else math.nan for i in picks]
                joints_table.add(stamp if frame_header else t, values)
            elif role == "tf":
                msg = src.deserialize(raw, TF_MESSAGE)
                for tr in msg.transforms:
                    parent = str(tr.header.frame_id).lstrip("/")
                    child = str(tr.child_frame_id).lstrip("/")
                    if pose_pair is None and parent in ODOM_FRAMES and child in BASE_FRAMES:
                        pose_pair = (parent, child)
                        pose_table = _Table(take / BASE_POSE_FILE, "base_pose", [], f"{tf} {parent}->{child}")
                        stack.callback(pose_table.close)
                    if pose_table is not None and (parent, child) == pose_pair:
                        tt = tr.transform
                        pose_table.add(_stamp(tr) if frame_header else t,
                                       [float(tt.translation.x), float(tt.translation.y), _yaw(tt.rotation)])
            if progress is not None:
                progress(max(0.0, (t - t0) / 1e9), total)
        # --- audio
        channels = 0
        if audio_state is not None:
            if fmt is not None and fmt.coding == "mp3":
                assert spool is not None
                spool.close()
                counter = audio_state.counter
                trim = codec_trim(counter.tag, counter.frames, counter.rate or fmt.rate, opts.mp3_delay)
                gaps = trim.gaps(audio_state.finish())
                channels, rate, samples = _decode_mp3(take / ".audio.mp3.partial", take / AUDIO_FILE, fmt,
                                                      trim.edits(audio_state.edits, audio_state.encoded),
                                                      audio_state.encoded, counter)
                (take / ".audio.mp3.partial").unlink()
                notes.append("audio decoded from MP3: gaps found from the MPEG frame headers; " + trim.note
                             + (f"; the stream starts mid-frame: its first {counter.start} bytes skipped"
                                if counter.start else ""))
                subtype = "PCM_16"
            else:
                gaps = audio_state.finish()
                assert isinstance(sink, _BlockSink)
                sink.flush()
                channels, rate = audio_state.channels, audio_state.fmt.rate
                samples, subtype = audio_state.assembler.total, audio_state.fmt.subtype
            stack.pop_all().close()  # close writers: audio.wav is renamed into place
            if audio_state.messages:
                streams["audio"] = AudioStream(
                    file=file_ref(take, AUDIO_FILE), sample_rate_hz=rate, channels=channels, samples=samples,
                    sample_format=subtype, start_ns=base_ns or 0, gaps=tuple(gaps), made_by="extract",
                )
                notes.append(f"audio: {audio_state.fmt.describe()} from {audio_state.fmt.origin}; " + (
                    f"chunk stamps mark the {opts.audio_stamp} sample" if opts.clock == "stamps" else
                    "chunks placed by the sample count alone (--clock samples): the first stamp is sample 0, "
                    "later stamps not used"))
        else:
            stack.pop_all().close()
    if frames is not None:
        frames.close()
        if frames.count:
            streams["frames"] = FramesStream(
                index=file_ref(take, FRAMES_INDEX), directory=FRAMES_DIR, count=frames.count,
                width=frames.width, height=frames.height, encoding=frames.encoding, made_by="extract",
            )
            notes.append(f"frames: {frames.count} of {frames.received} from {image} ({frames.ros_encoding})")
            if frames.dropped:
                notes.append(f"frames: {frames.dropped} dropped (stamp not increasing)")
        else:
            LOG.warning("%s: no frames in the extracted span", image)
    if camera is not None:
        write_text(take / CAMERA_FILE, _json(camera))
        streams["camera"] = CameraStream(file_ref(take, CAMERA_FILE), made_by="extract")
    if joints_table is not None:
        joints_table.close()
        streams["joints"] = joints_table.stream(take)
    if pose_table is not None:
        pose_table.close()
        streams["base_pose"] = pose_table.stream(take)
    elif tf:
        LOG.info("%s: no odom -> base_link transform; no base pose", tf)
    notes.extend(watch.notes if watch is not None else ())
    return {"streams": streams, "channels": channels, "notes": notes, "first_ns": first_ns or 0}


def _json(data: dict[str, Any]) -> str:
    import json

    return json.dumps(data, indent=2) + "\n"


def _joint_column(name: str) -> str:
    return f"{name}_m" if name in PRISMATIC_JOINTS else f"{name}_rad"


def _choose_joints(option: str | None, names: list[str], topic: str) -> list[str]:
    if option is None:
        head = [n for n in HEAD_JOINTS if n in names]
        return head or names
    if option.strip().lower() == "all":
        return names
    wanted = [n.strip() for n in option.split(",") if n.strip()]
    missing = [n for n in wanted if n not in names]
    if missing:
        raise BagError(f"{topic}: joints {', '.join(missing)} are not in the JointState messages; they have: "
                       f"{', '.join(names)}", hint="choose from them with --joints NAME,NAME or --joints all")
    return wanted


def _decode_mp3(spool: Path, out: Path, fmt: AudioFormat, edits: list[Edit], encoded: int,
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
