"""``validate`` and ``info`` for takes: consistency checks and summaries."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import soundfile as sf

from vbcli.audio import iter_blocks, soundfile_reason
from vbcli.errors import AudioFormatError, TakeError, VbeamError
from vbcli.fsio import is_partial_name, sha256_file
from vbcli.kaldi import read_kaldi_map, read_segments
from vbcli.take import (
    MANIFEST,
    TABLES,
    AudioStream,
    BeamStream,
    FileRef,
    Manifest,
    TableStream,
    Take,
    read_table,
    to_dict,
)

GAPS_SHOWN = 10  # gaps and overlaps listed one per line by format_description
FLOAT_SUBTYPES = ("FLOAT", "DOUBLE")  # the sample formats that can hold a NaN


@dataclass(frozen=True)
class Problem:
    file: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.message}"


def audio_mismatches(stream: AudioStream | BeamStream, info: Any) -> list[str]:
    """How the audio file (its ``soundfile`` info) differs from its manifest entry ``stream``
    (a beam: mono)."""
    return [
        f"{what}: file has {found}, manifest says {expected}"
        for what, found, expected in (
            ("samples", info.frames, stream.samples),
            ("channels", info.channels, getattr(stream, "channels", 1)),
            ("sample rate (Hz)", info.samplerate, stream.sample_rate_hz),
            ("sample format", info.subtype, stream.sample_format),
        )
        if found != expected
    ]


def check_audio_file(take: Take, stream: AudioStream | BeamStream) -> Path:
    """The path of ``stream``'s file (an audio stream or a beam), after checking that its length,
    channels, rate and format are the manifest's (``TakeError`` otherwise: a truncated or replaced file)."""
    path = take.file(stream.audio.path if isinstance(stream, BeamStream) else stream.file.path)
    try:
        info = sf.info(str(path))
    except (RuntimeError, sf.LibsndfileError) as exc:
        raise TakeError(f"{path}: not readable audio: {exc}",
                        hint=f"check the take with `vbeam validate {take.path}`") from exc
    problems = audio_mismatches(stream, info)
    if problems:
        if info.frames != stream.samples and info.samplerate and stream.sample_rate_hz:
            problems.append(f"{info.frames / info.samplerate:.3f} s of audio for a take of "
                            f"{stream.samples / stream.sample_rate_hz:.3f} s")
        raise TakeError(
            f"{path} does not match take.json: " + "; ".join(problems),
            hint=f"the file was truncated or replaced: check the take with `vbeam validate {take.path}` "
                 "and re-extract it",
        )
    return path


class _Checker:
    def __init__(self, take: Take, hashes: bool) -> None:
        self.take = take
        self.hashes = hashes
        self.problems: list[Problem] = []

    def add(self, file: str | Path, message: str) -> None:
        self.problems.append(Problem(str(file), message))

    def ref(self, ref: FileRef) -> bool:
        path = self.take.file(ref.path)
        if not path.is_file():
            self.add(path, "missing (listed in take.json)")
            return False
        size = path.stat().st_size
        if size != ref.bytes:
            self.add(path, f"size {size} bytes, manifest says {ref.bytes} (truncated or replaced?)")
            return False
        if self.hashes and sha256_file(path) != ref.sha256:
            self.add(path, "sha256 differs from take.json (the file was modified)")
            return False
        return True

    def audio(self, stream: AudioStream | BeamStream) -> None:
        ref = stream.audio if isinstance(stream, BeamStream) else stream.file
        if not self.ref(ref):
            return
        path = self.take.file(ref.path)
        try:
            info = sf.info(str(path))
        except (RuntimeError, sf.LibsndfileError) as exc:
            self.add(path, f"not readable audio: {soundfile_reason(exc)}")
            return
        for message in audio_mismatches(stream, info):
            self.add(path, message)
        self.samples(path, info)
        if isinstance(stream, BeamStream):
            return
        if stream.channel_names and len(stream.channel_names) != stream.channels:
            self.add(path, f"{len(stream.channel_names)} channel names for {stream.channels} channels")
        for gap in stream.gaps:
            where = f"{gap.kind} at sample {gap.start_sample} (+{gap.length_samples}) in {gap.channel or 'all channels'}"
            if not 0 <= gap.start_sample <= stream.samples or gap.length_samples <= 0:
                self.add(path, f"{where} is out of range")
            if gap.channel is not None and gap.channel not in stream.channel_names:
                self.add(path, f"{where}: no channel {gap.channel!r} in channel_names "
                         f"({', '.join(stream.channel_names) or 'none'})")

    def samples(self, path: Path, info: Any) -> None:
        """With ``hashes`` (every byte is read anyway): a float file's samples are all finite."""
        if not self.hashes or info.subtype not in FLOAT_SUBTYPES:
            return
        try:
            for _ in iter_blocks(path, 1 << 16):
                pass
        except AudioFormatError as exc:
            self.add(path, exc.message.removeprefix(f"{path}: "))

    def table(self, stream: TableStream, strict: bool = False) -> dict[str, np.ndarray] | None:
        if not self.ref(stream.file):
            return None
        path = self.take.file(stream.file.path)
        if stream.table not in TABLES:
            self.add(path, f"unknown table kind {stream.table!r}")
            return None
        try:
            data = read_table(path, TABLES[stream.table])
        except TakeError as exc:
            self.add(path, str(exc).removeprefix(f"{path}: "))
            return None
        rows = len(next(iter(data.values()))) if data else 0
        if rows != stream.rows:
            self.add(path, f"{rows} rows, manifest says {stream.rows}")
        if tuple(data) != tuple(stream.columns):
            self.add(path, f"columns {list(data)}, manifest says {list(stream.columns)}")
        if strict and "stamp_ns" in data and np.any(np.diff(data["stamp_ns"]) <= 0):
            i = int(np.flatnonzero(np.diff(data["stamp_ns"]) <= 0)[0]) + 1
            self.add(path, f"stamp_ns not strictly increasing at line {i + 2}")
        return data

    def run(self) -> list[Problem]:
        s = self.take.manifest.streams
        try:
            self.take.geometry  # noqa: B018
        except VbeamError as exc:
            self.add(self.take.file("take.json"), str(exc))
        if s.audio:
            self.audio(s.audio)
        if s.frames:
            self.frames()
        if s.camera and self.ref(s.camera.file):
            try:
                self.take.intrinsics()
            except TakeError as exc:
                self.add(self.take.file(s.camera.file.path), str(exc))
        for tab in (s.joints, s.base_pose, s.aoi):
            if tab:
                self.table(tab)
        if s.truth:
            for tab in (s.truth.aoi, s.truth.positions):
                if tab:
                    self.table(tab)
            for clean in (s.truth.clean, s.truth.clean_early, s.truth.clean_direct):
                if clean:
                    self.audio(clean)
            if s.truth.scene:
                self.json_file(s.truth.scene)
        for beam in s.beams.values():
            self.audio(beam)
            self.json_file(beam.sidecar)
            for extra in beam.extra_files:
                self.ref(extra)
        if s.references:
            self.references()
        for score in s.scores.values():
            self.json_file(score.file)
        return self.problems

    def json_file(self, ref: FileRef) -> Any:
        if not self.ref(ref):
            return None
        path = self.take.file(ref.path)
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, OSError) as exc:
            self.add(path, f"not valid JSON: {exc}")
            return None

    def frames(self) -> None:
        fr = self.take.manifest.streams.frames
        assert fr is not None
        if not self.ref(fr.index):
            return
        path = self.take.file(fr.index.path)
        try:
            data = read_table(path, TABLES["frames"], check_monotonic=False)
        except TakeError as exc:
            self.add(path, str(exc).removeprefix(f"{path}: "))
            return
        n = len(data["index"])
        if n != fr.count:
            self.add(path, f"{n} frames listed, manifest says {fr.count}")
        stamps = data["stamp_ns"]
        bad = np.flatnonzero(np.diff(stamps) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            self.add(path, f"frame stamps not increasing at frame {i} ({stamps[i - 1]} -> {stamps[i]})")
        for rel, digest in zip(data["file"], data["sha256"], strict=True):
            fpath = self.take.file(str(rel))
            if not fpath.is_file():
                self.add(fpath, "frame listed in the index is missing")
            elif self.hashes and sha256_file(fpath) != digest:
                self.add(fpath, "frame sha256 differs from the index (the file was modified)")

    def references(self) -> None:
        refs = self.take.manifest.streams.references
        assert refs is not None
        text: dict[str, str] | None = None
        if self.ref(refs.text):
            try:
                text = read_kaldi_map(self.take.file(refs.text.path))
            except TakeError as exc:
                self.add(self.take.file(refs.text.path), str(exc))
            if text is not None and len(text) != refs.utterances:
                self.add(self.take.file(refs.text.path), f"{len(text)} utterances, manifest says {refs.utterances}")
        if refs.segments and self.ref(refs.segments):
            spath = self.take.file(refs.segments.path)
            try:
                segs = read_segments(spath)
            except TakeError as exc:
                self.add(spath, str(exc).removeprefix(f"{spath}: "))
                return
            only_seg = sorted(set(segs) - set(text)) if text is not None else []
            only_text = sorted(set(text) - set(segs)) if text is not None else []
            if only_seg:
                self.add(spath, f"ids without a transcript in text: {', '.join(only_seg[:10])}")
            if only_text:
                self.add(spath, f"ids in text without a segment: {', '.join(only_text[:10])}")
            audio = self.take.manifest.streams.audio
            if audio:
                past = [u for u, (_, _, end) in segs.items() if end > audio.duration_s + 1e-6]
                if past:
                    self.add(
                        spath,
                        f"{len(past)} segments end after the audio ({audio.duration_s:.3f} s), "
                        f"first {past[0]}",
                    )
        if refs.utt2spk:
            self.ref(refs.utt2spk)


def file_refs(node: Any) -> Iterator[dict[str, Any]]:
    """The file references (a ``FileRef`` as JSON: ``{"path", "sha256", "bytes"}``) anywhere inside
    ``node`` (a manifest's streams, or one entry of them, as ``to_dict`` or ``json`` gives it)."""
    if isinstance(node, dict):
        if set(node) == {"path", "sha256", "bytes"} and isinstance(node["path"], str):
            yield node
        for value in node.values():
            yield from file_refs(value)
    elif isinstance(node, list | tuple):
        for value in node:
            yield from file_refs(value)


def own_files(take: Take) -> tuple[list[str], list[str]]:
    """The take's own files and directories, relative to it: ``take.json`` and every file its
    streams list; and the frames directory."""
    files = [MANIFEST, *(ref["path"] for ref in file_refs(to_dict(take.manifest.streams)))]
    frames = take.manifest.streams.frames
    return files, [frames.directory] if frames is not None else []


STRAY = "a partial output left by an interrupted vbeam command (killed, or the machine stopped); delete it"


def stray_partials(path: str | Path) -> list[Problem]:
    """The temporary outputs (``.NAME.partial-*`` ...) left in the take at ``path`` and beside it."""
    root = Path(path)
    found = []
    if root.parent.is_dir():
        found += [p for p in root.parent.iterdir() if p.name.startswith(f".{root.name}.") and is_partial_name(p.name)]
    if root.is_dir():
        for dirpath, dirnames, filenames in os.walk(root):
            for name in sorted(dirnames + filenames):
                if is_partial_name(name):
                    found.append(Path(dirpath) / name)
            dirnames[:] = [d for d in dirnames if not is_partial_name(d)]
    return [Problem(str(p) + ("/" if p.is_dir() else ""), STRAY) for p in sorted(found)]


def validate_take(path: str | Path, hashes: bool = True) -> list[Problem]:
    """Every problem found in the take at ``path`` (empty list: valid), stray partial outputs included."""
    try:
        take = Take.open(path)
    except TakeError as exc:
        return [Problem(str(Path(path) / "take.json"), str(exc).split(": ", 1)[-1]), *stray_partials(path)]
    return _Checker(take, hashes).run() + stray_partials(path)


def _geometry_summary(take: Take) -> dict[str, Any]:
    """The array's name and microphone count, or what is wrong with take.json's geometry."""
    try:
        array = take.geometry
    except VbeamError as exc:
        return {"name": None, "mics": None, "problem": str(exc)}
    return {"name": array.name, "mics": array.n_mics}


def describe_take(take: Take) -> dict[str, Any]:
    """A JSON-ready summary of the take (what ``vbeam info --json`` prints)."""
    m: Manifest = take.manifest
    s = m.streams
    out: dict[str, Any] = {
        "path": str(take.path),
        "schema": f"{m.schema} {m.version}",
        "time_base_ns": m.time_base_ns,
        "geometry": _geometry_summary(take),
        "source": to_dict(m.source),
        "streams": {},
        "steps": [
            {"command": p.command, "time": p.time, "vbeam_version": p.vbeam_version, "parameters": p.parameters}
            for p in m.provenance
        ],
    }
    st = out["streams"]
    if s.audio:
        st["audio"] = {
            "file": s.audio.file.path,
            "channels": s.audio.channels,
            "sample_rate_hz": s.audio.sample_rate_hz,
            "samples": s.audio.samples,
            "duration_s": round(s.audio.duration_s, 3),
            "sample_format": s.audio.sample_format,
            "gaps": sum(1 for g in s.audio.gaps if g.kind == "gap"),
            "gap_samples": sum(g.length_samples for g in s.audio.gaps if g.kind == "gap"),
            "overlaps": sum(1 for g in s.audio.gaps if g.kind == "overlap"),
            "gap_list": [{"kind": g.kind, "start_sample": g.start_sample, "length_samples": g.length_samples,
                          "start_s": round(g.start_sample / s.audio.sample_rate_hz, 6), "channel": g.channel}
                         for g in s.audio.gaps],
        }
    if s.frames:
        st["frames"] = {"count": s.frames.count, "size_px": [s.frames.width, s.frames.height], "encoding": s.frames.encoding}
    if s.camera:
        st["camera"] = {"file": s.camera.file.path}
    for name in ("joints", "base_pose", "aoi"):
        tab = getattr(s, name)
        if tab:
            st[name] = {"file": tab.file.path, "rows": tab.rows, "columns": list(tab.columns)}
    if s.references:
        st["references"] = {"utterances": s.references.utterances, "segments": s.references.segments is not None}
    if s.truth:
        t = s.truth
        st["truth"] = {k: v is not None for k, v in (("aoi", t.aoi), ("positions", t.positions), ("clean", t.clean),
                                                     ("clean_early", t.clean_early),
                                                     ("clean_direct", t.clean_direct))}
    if s.beams:
        st["beams"] = {k: {"file": b.audio.path, "samples": b.samples} for k, b in s.beams.items()}
    if s.scores:
        st["scores"] = {k: {"wer_percent": round(100 * v.wer, 2), "words": v.words} for k, v in s.scores.items()}
    return out


def format_description(desc: dict[str, Any]) -> str:
    """The text form of ``describe_take``."""
    lines = [f"take      {desc['path']}  ({desc['schema']})", f"time base {desc['time_base_ns']} ns (ROS time)"]
    geo = desc["geometry"]
    if "problem" in geo:
        lines.append(f"geometry  not valid: {geo['problem']}")
    else:
        lines.append(f"geometry  {geo['name']}, {geo['mics']} microphones")
    src = desc["source"]
    files = ", ".join(f["path"] for f in src.get("files", []))
    lines.append(f"source    {src['kind']}{': ' + files if files else ''} (stamps: {src.get('stamps')})")
    st = desc["streams"]
    if "audio" in st:
        a = st["audio"]
        lines.append(
            f"audio     {a['file']}: {a['channels']} ch, {a['sample_rate_hz']} Hz, {a['sample_format']}, "
            f"{a['samples']} samples ({a['duration_s']:.3f} s), {a['gaps']} gaps ({a['gap_samples']} samples), "
            f"{a['overlaps']} overlaps"
        )
        for g in a["gap_list"][:GAPS_SHOWN]:
            lines.append(f"{g['kind']:<9} {g['channel'] or 'all channels'}: at sample {g['start_sample']} "
                         f"({g['start_s']:.3f} s), {g['length_samples']} samples")
        if len(a["gap_list"]) > GAPS_SHOWN:
            lines.append(f"{'':<9} ... {len(a['gap_list']) - GAPS_SHOWN} more (vbeam info --json lists all)")
    if "frames" in st:
        f = st["frames"]
        lines.append(f"frames    {f['count']} frames, {f['size_px'][0]}x{f['size_px'][1]} px, {f['encoding']}")
    for name in ("camera", "joints", "base_pose", "aoi"):
        if name in st:
            t = st[name]
            rows = f", {t['rows']} rows ({', '.join(t['columns'])})" if "rows" in t else ""
            lines.append(f"{name:<9} {t['file']}{rows}")
    if "references" in st:
        r = st["references"]
        lines.append(f"refs      {r['utterances']} utterances{' with segments' if r['segments'] else ''}")
    if "truth" in st:
        lines.append("truth     " + ", ".join(k for k, v in st["truth"].items() if v))
    for name, b in st.get("beams", {}).items():
        lines.append(f"beam      {name}: {b['file']}, {b['samples']} samples")
    for name, sc in st.get("scores", {}).items():
        lines.append(f"score     {name}: WER {sc['wer_percent']:.2f} % over {sc['words']} words")
    for step in desc["steps"]:
        lines.append(f"step      {step['time']}  vbeam {step['vbeam_version']}  {step['command']}")
    return "\n".join(lines)
