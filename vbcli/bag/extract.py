"""Bags (and plain recordings) -> takes: the library behind ``vbeam extract``.

One pass over the bag (``vbcli.bag.feed``): every needed connection is read at once in time
order and each message goes to its topic's sink (``vbcli.bag.sinks``, one per message role:
audio, frames, camera info, joints, tf; the role table is ``vbcli.bag.roles``) as it arrives:
audio chunks are placed on the sample clock (``vbcli.bag.audio``) and streamed into
``audio.wav``, frames are written as they come, joints and the base pose are streamed into their
CSV tables.  Memory stays flat in the bag's size.  Only the first AudioInfo message, and the
first audio message of each audio topic (for the time base), are looked up before the pass.

Timing (docs/format.md): ``time_base_ns`` is the ROS time of audio sample 0;
audio follows its sample clock (gaps -> zeros, overlaps -> trimmed, each
recorded in the manifest); frames, joints and poses keep their own stamps,
so audio and video are never shifted against each other.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vbcli.bag.audio import (
    SAMPLE_FORMATS,
    AudioFormat,
    describe_gaps,
    format_from_frame,
    format_from_info,
)
from vbcli.bag.base import BagSource, Stop
from vbcli.bag.feed import describe_skipped, feed
from vbcli.bag.mp3 import is_mp3_start
from vbcli.bag.options import NONE, ExtractOptions
from vbcli.bag.roles import ROLES, Topics, select_topics
from vbcli.bag.sidecar import Window, find_references, has_truth, import_references, import_truth
from vbcli.bag.sinks import Context, Finished, Sink, header_ns
from vbcli.bag.sinks.audio import HARK_SCALE, AudioSink, audio_payload
from vbcli.bag.sinks.audioinfo import AudioInfoSink
from vbcli.bag.source import open_bag
from vbcli.bag.topics import AUDIO_TYPES, conns_by_topic, fields, is_hark
from vbcli.bag.types import AUDIO_INFO, Raw
from vbcli.errors import BagError, GeometryError, UsageError
from vbcli.fsio import fingerprint_file, sha256_file
from vbcli.geometry import KINECT, NO_ARRAY, ArrayGeometry, load_geometry, parse_channel_order
from vbcli.progress import Progress
from vbcli.take import (
    Manifest,
    Skipped,
    Source,
    SourceFile,
    Streams,
    create_take,
    new_manifest,
    provenance,
    to_dict,
    truth_dir_for,
    write_manifest,
)

__all__ = ["NONE", "ExtractOptions", "Result", "describe_skipped", "extract_bag", "format_listing", "list_bag",
           "resolve_geometry", "source_files"]

LOG = logging.getLogger("vbcli.bag")

MAX_FRAME_WORKERS = 4  # more do not help: reading the bag is then the limit
RECOVERED = {  # what --list says of a bag read by a recovery scan
    "ros1": "index missing: chunks read by scanning",
    "ros2-mcap": "summary missing: records read by scanning",
    "ros2-sqlite3": "no metadata.yaml, a left-over write-ahead log or a damaged database: rows read by scanning",
}
HARK_RATE = 16000  # HarkWave does not carry its rate: HARK's default unless --rate


@dataclass
class Result:
    """What extraction produced (for the command's summary)."""

    path: Path
    manifest: Manifest
    stopped: Stop | None = None
    warnings: list[str] = field(default_factory=list)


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


def _first(src: BagSource, conn: Any, start: int | None, stop: int | None) -> tuple[int, Raw] | None:
    gen = src.messages([conn], start=start, stop=stop)
    try:
        for _c, t, raw in gen:
            return t, raw
    finally:
        gen.close()
    return None


def _looks_like_mp3(src: BagSource, conn: Any, msgtype: str) -> bool:
    """The first packet starts an MP3 stream (which states its own rate and channels)."""
    got = _first(src, conn, None, None)
    if got is None:
        return False
    payload = audio_payload(src.deserialize(got[1], msgtype), msgtype)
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


def _info_in_effect(src: BagSource, topic: str, start: int | None) -> Any:
    """The AudioInfo that describes the audio from ``start`` on: the last one before it, else the first."""
    conns = conns_by_topic(src)[topic]
    last = None
    if start is not None:
        for _c, _t, raw in src.messages(conns, stop=start + 1):
            last = raw
    if last is None:
        got = _first(src, conns[0], None, None)
        last = got[1] if got is not None else None
    return src.deserialize(last, AUDIO_INFO) if last is not None else None


def _audio_format(src: BagSource, opts: ExtractOptions, info_topic: str | None, audio: list[str],
                  info_msg: Any) -> AudioFormat:
    conns = conns_by_topic(src)
    base: AudioFormat | None = None
    audio_type = conns[audio[0]][0].msgtype
    if is_hark(fields(src, audio_type)):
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


@dataclass
class AudioPlan:
    """How the audio is read: its type, format and stamps, and where its samples start."""

    msgtype: str = ""
    fmt: AudioFormat | None = None
    use_header: bool = False  # chunks placed by their header stamps (else receive times)
    base_ns: int | None = None  # ROS time of sample 0: the earliest first sample in the window
    origin_ns: int | None = None  # the first sample of the whole bag (references and truth are relative to it)
    info_msg: Any = None  # the AudioInfo in effect
    notes: list[str] = field(default_factory=list)


@dataclass
class Made:
    """What the pass made: the streams, the audio's channel count, notes, the first stamp, what it left out."""

    streams: dict[str, Any]
    channels: int
    notes: list[str]
    first_ns: int
    skipped: tuple[Skipped, ...]


def extract_bag(
    bags: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    opts: ExtractOptions = ExtractOptions(),  # noqa: B008 (frozen: one shared default is safe)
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
            raise BagError(f"{src.name}: no message could be read; {src.stopped.describe()}" if src.stopped
                           else f"{src.name}: the bag is empty (no messages)")
        topics = select_topics(src, opts)
        if not topics.audio and opts.audio_topic != NONE:
            LOG.warning("%s: no audio topic (AudioData/AudioDataStamped): the take has no audio", src.name)
        start = src.start_ns + round(opts.start_s * 1e9) if opts.start_s is not None else None
        stop = src.start_ns + round(opts.end_s * 1e9) if opts.end_s is not None else None
        if start is not None and stop is not None and stop <= start:
            raise UsageError(f"--end {opts.end_s} s is not after --start {opts.start_s} s")
        plan = _plan_audio(src, opts, topics, start, stop)
        # --source-hash full: the bag is hashed in a thread while the pass reads it (hashlib releases the GIL)
        hasher = stack.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix="vbeam-hash"))
        files_future = hasher.submit(source_files, paths, opts.source_hash == "full")
        take = stack.enter_context(create_take(out, overwrite))
        ctx = Context(src, take, opts, opts.stamps != "receive", jobs or min(MAX_FRAME_WORKERS, os.cpu_count() or 1),
                      stack)
        made = _run_pass(ctx, topics, plan, start, stop, progress)
        manifest = _manifest(ctx, paths, topics, plan, made, files_future, opts.parameters() | (argv_params or {}),
                             (start, stop))
        write_manifest(take, manifest)
    final = Result(Path(out), manifest, src.stopped)
    damage = ([src.stopped.describe(src.start_ns)] if src.stopped else []) + (
        [describe_skipped(manifest.source.skipped)] if manifest.source.skipped else [])
    if damage and not opts.allow_truncated:
        raise BagError(
            f"the bag is truncated or corrupt: {'; '.join(damage)}; the readable part was extracted into {out}",
            hint="pass --allow-truncated to accept the readable part (exit status 0)",
        )
    return final


def _plan_audio(src: BagSource, opts: ExtractOptions, topics: Topics, start: int | None,
                stop: int | None) -> AudioPlan:
    """The audio's type, format, stamps and time base, looked up before the pass."""
    audio, info_topic = topics.audio, topics.audio_info
    plan = AudioPlan()
    if not audio:
        return plan
    conns = conns_by_topic(src)
    plan.msgtype = audio_type = conns[audio[0]][0].msgtype
    for t in audio:
        if conns[t][0].msgtype != audio_type:
            raise BagError(f"{src.name}: per-channel audio topics mix {audio_type} and {conns[t][0].msgtype}")
    has_header = "header" in fields(src, audio_type)
    plan.use_header = opts.stamps != "receive" and has_header
    if opts.stamps == "header" and not has_header:
        raise UsageError(f"{audio[0]}: {audio_type} has no header stamp", hint="use --stamps receive or auto")
    if info_topic is not None and audio_type in AUDIO_TYPES:
        plan.info_msg = _info_in_effect(src, info_topic, start)
    if info_topic is not None and plan.info_msg is None and src.stopped is not None and opts.audio_format is None:
        raise BagError(f"{src.name}: no message of {info_topic} (AudioInfo) can be read: "
                       f"{src.stopped.describe(src.start_ns)}",
                       hint="give the audio's format with --audio-format --channels --rate to read it without")
    plan.fmt = fmt = _audio_format(src, opts, info_topic, audio, plan.info_msg)
    if opts.mp3_delay is not None and fmt.coding != "mp3":
        LOG.warning("--mp3-delay is for MP3 audio; %s carries %s: ignored", audio[0], fmt.describe())
    if opts.clock == "samples" and opts.gap_tolerance_ms is not None:
        LOG.warning("--gap-tolerance has no effect with --clock samples (no gaps are looked for): ignored")
    if fmt.coding != "mp3":  # check --geometry/--channel-order before the long pass
        resolve_geometry(opts.geometry, opts.channel_order, len(audio) if len(audio) > 1 else fmt.channels)
    if plan.use_header and opts.stamps == "auto":
        got = _first(src, conns[audio[0]][0], start, stop)
        if got is not None and header_ns(src.deserialize(got[1], audio_type)) == 0:
            plan.use_header = False
            LOG.warning("%s: the audio header stamps are zero: using the bag receive times", audio[0])
            plan.notes.append("audio header stamps are zero: receive times used")
    firsts = [_first_sample_ns(src, opts, plan, len(audio), got) for t in audio
              if (got := _first(src, conns[t][0], start, stop)) is not None]
    plan.base_ns = min(firsts) if firsts else None
    whole = _first(src, conns[audio[0]][0], None, None) if start is not None else None
    plan.origin_ns = _first_sample_ns(src, opts, plan, len(audio), whole) if whole is not None else plan.base_ns
    return plan


def _first_sample_ns(src: BagSource, opts: ExtractOptions, plan: AudioPlan, lanes: int, got: tuple[int, Raw]) -> int:
    """ROS time of the first sample of an audio message (receive time, raw bytes)."""
    t, raw = got
    msg = src.deserialize(raw, plan.msgtype)
    stamp = header_ns(msg) if plan.use_header else t
    fmt = plan.fmt
    if opts.audio_stamp == "end" and fmt is not None and fmt.coding != "mp3":
        lane_channels = 1 if lanes > 1 else fmt.channels
        n = _chunk_frames(audio_payload(msg, plan.msgtype), fmt, lane_channels)
        stamp -= round(n * 1e9 / fmt.rate)
    return stamp


def _run_pass(ctx: Context, topics: Topics, plan: AudioPlan, start: int | None, stop: int | None,
              progress: Progress | None) -> Made:
    """Build the sinks, feed them the bag, finish them (audio first, then the roles in table order,
    then the AudioInfo watch)."""
    sinks: dict[str, Sink] = {}
    order: list[tuple[str, Sink]] = []
    audio: AudioSink | None = None
    if plan.fmt is not None and topics.audio and plan.base_ns is not None:
        audio = AudioSink(ctx, plan.fmt, topics.audio, plan.msgtype, plan.base_ns, plan.use_header)
        sinks.update(audio.lanes)
        order.append(("audio", audio))
    for role in ROLES:
        topic = topics.roles.get(role.name)
        if topic:
            sinks[topic] = role.sink(ctx, topic)
            order.append((role.name, sinks[topic]))
    if topics.audio_info and plan.info_msg is not None:
        sinks[topics.audio_info] = AudioInfoSink(ctx, topics.audio_info, plan.info_msg)
        order.append(("audio_info", sinks[topics.audio_info]))
    skipped = feed(ctx.src, sinks, start, stop, progress)
    done: dict[str, Finished] = {name: sink.finish() for name, sink in order}
    streams: dict[str, Any] = {}
    notes: list[str] = []
    for fin in done.values():
        streams.update(fin.streams)
        notes.extend(fin.notes)
    # the take's start without audio: its first frame, else its first joint or pose row
    image_first = done["image"].first_ns if "image" in done else None
    others = [f.first_ns for name, f in done.items() if name != "image" and f.first_ns is not None]
    first_ns = image_first if image_first is not None else min(others, default=None)
    return Made(streams, audio.channels if audio is not None else 0, notes, first_ns or 0, skipped)


def _manifest(ctx: Context, paths: list[Path], topics: Topics, plan: AudioPlan, made: Made,
              files_future: Future[list[SourceFile]], params: dict[str, Any],
              window: tuple[int | None, int | None]) -> Manifest:
    """The take's manifest from what the pass made (and the references and truth imported)."""
    src, opts, streams, audio = ctx.src, ctx.opts, made.streams, topics.audio
    if opts.geometry is None and not streams.get("audio") and not streams.get("frames"):
        geometry = NO_ARRAY  # joints, poses, camera info only: no array to claim
    else:
        geometry = resolve_geometry(opts.geometry, opts.channel_order, made.channels)
    if not any(streams.values()):
        span = ""
        if window != (None, None):
            span = f" between {opts.start_s or 0:g} s and {opts.end_s if opts.end_s is not None else src.duration_s:g} s"
        raise BagError(f"{src.name}: nothing to extract{span} (no audio, frames, camera info, joints or tf)",
                       hint=f"the bag lasts {src.duration_s:.3f} s; see vbeam extract --list {src.paths[0]}")
    if audio and streams.get("audio") is None:
        LOG.warning("%s: no audio messages in the extracted span: the take has no audio", audio[0])
    time_base = plan.base_ns if plan.base_ns is not None and streams.get("audio") else made.first_ns
    if streams.get("audio") is not None:  # per-channel gaps: topic -> the channel's name
        names = dict(zip(audio, geometry.channel_names, strict=True)) if len(audio) > 1 else {}
        gaps = tuple(dataclasses.replace(g, channel=names.get(g.channel, g.channel)) if g.channel else g
                     for g in streams["audio"].gaps)
        streams["audio"] = dataclasses.replace(streams["audio"], channel_names=geometry.channel_names, gaps=gaps)
        if gaps:
            LOG.warning("audio: %s", describe_gaps(gaps))
    _import_sidecars(ctx, paths, streams, time_base, plan.origin_ns)
    files = files_future.result()
    notes = plan.notes + made.notes
    if src.recovered:
        notes.append(f"read by a recovery scan ({RECOVERED.get(src.fmt, 'rows read by scanning')})"
                     + (f": {src.recovered_why}" if src.recovered_why else ""))
    if src.stopped:
        notes.append("truncated: " + src.stopped.describe(src.start_ns))
    chosen = {k: v for k, v in (("audio", ",".join(audio)), ("audio_info", topics.audio_info)) if v}
    chosen.update(topics.chosen())
    if len(audio) > 1:
        chosen.update({name: t for name, t in zip(geometry.channel_names, audio, strict=True)})
        notes.append("channel order: " + ", ".join(f"{n}={t}" for n, t in
                                                    zip(geometry.channel_names, audio, strict=True)))
    if made.skipped:
        notes.append(describe_skipped(made.skipped))
    stamps = (("header" if plan.use_header else "receive") if audio else
              ("header" if ctx.frame_header else "receive"))
    source = Source(kind="rosbag", files=tuple(files), topics=chosen, stamps=stamps, notes="; ".join(notes),
                    skipped=made.skipped)
    known = {f.name for f in dataclasses.fields(Streams)}
    manifest = new_manifest(geometry, source, time_base or 0).with_streams(
        **{k: v for k, v in streams.items() if k in known})
    extra = {k: v for k, v in streams.items() if k not in known}
    if extra:  # a stream of a role the format does not list yet: kept in take.json as an unknown field
        manifest = dataclasses.replace(manifest, streams=dataclasses.replace(
            manifest.streams, unknown={**manifest.streams.unknown, **{k: to_dict(v) for k, v in extra.items()}}))
    return manifest.with_provenance(_provenance(params, files))


def _import_sidecars(ctx: Context, paths: list[Path], streams: dict[str, Any], time_base: int,
                     origin_ns: int | None) -> None:
    """References and ground truth (``--refs``/``--truth``, or the folder beside the bag), cut to the take."""
    opts = ctx.opts
    refs_src, truth_src = opts.refs, opts.truth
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
            streams["references"] = import_references(Path(refs_src), ctx.take, window)
        if truth_src:
            streams["truth"] = import_truth(Path(truth_src), ctx.take, window)
    elif refs_src or truth_src:
        LOG.warning("references/truth need the audio to align with; left out")
