"""References (Kaldi ``segments``/``text``/``utt2spk`` or NIST STM) and ground truth into a take.

Reference times and the simulator's ``clean.wav`` (``clean_early.wav``, ``clean_direct.wav``) are
relative to an *origin* (the stamp of the bag's first audio message, docs/format.md).  The
take's audio starts at ``time_base_ns``; with ``--start`` the two differ by
``shift_s``, and everything is moved by it and trimmed to the take's
duration: segments that do not lie wholly inside the audio are dropped with
their text, truth rows outside the audio's time span are dropped, and the
clean images are cut sample-aligned with ``audio.wav``.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from vbcli.audio import audio_writer, iter_blocks
from vbcli.errors import TakeError
from vbcli.kaldi import read_kaldi_map, read_segments, read_stm, write_kaldi_map, write_segments
from vbcli.take import (
    REFS_DIR,
    TABLES,
    TRUTH_DIR,
    TRUTH_FILES,
    AudioStream,
    ReferencesStream,
    TableStream,
    TruthStream,
    file_ref,
    read_table,
    write_table,
)

LOG = logging.getLogger("vbcli.bag")


@dataclass(frozen=True)
class Window:
    """The take's audio span relative to the references' origin."""

    shift_s: float  # take sample 0 sits this many seconds after the origin
    duration_s: float  # length of the take's audio
    time_base_ns: int  # ROS time of take sample 0
    rate: int  # the take's sample rate (Hz)

    @property
    def trivial(self) -> bool:
        return abs(self.shift_s) < 1e-9


def find_references(src: Path) -> tuple[Path, ...] | None:
    """``(segments, text[, utt2spk])`` or ``(stm,)`` in a directory (or an STM file), else None."""
    if src.is_file() and src.suffix.lower() == ".stm":
        return (src,)
    if not src.is_dir():
        return None
    if (src / "text").is_file():
        files = [src / "text"]
        for name in ("segments", "utt2spk"):
            files.append(src / name)
        return tuple(files)
    stms = sorted(src.glob("*.stm"))
    if len(stms) == 1:
        return (stms[0],)
    if len(stms) > 1:
        raise TakeError(f"{src}: {len(stms)} STM files; give the one to use: --refs {stms[0]}")
    return None


def import_references(src: Path, take: Path, window: Window) -> ReferencesStream:
    """Kaldi files or an STM from ``src`` -> ``take/refs/``, shifted and trimmed to the audio."""
    found = find_references(src)
    if found is None:
        raise TakeError(f"{src}: no references found",
                        hint="expected Kaldi 'text' (+ 'segments', 'utt2spk') or one .stm file")
    out = take / REFS_DIR
    out.mkdir(exist_ok=True)
    if found[0].suffix.lower() == ".stm":
        stm = read_stm(found[0])
        segs, text, spk = stm.segments, stm.text, stm.utt2spk
        copy_verbatim = False
    else:
        text_path, seg_path, spk_path = found
        text = read_kaldi_map(text_path)
        segs = read_segments(seg_path) if seg_path.is_file() else {}
        spk = read_kaldi_map(spk_path) if spk_path.is_file() else {}
        copy_verbatim = window.trivial
    kept = list(text)
    if segs:
        kept = []
        for utt in text:
            if utt not in segs:
                raise TakeError(f"{src}: utterance {utt!r} is in text but not in segments")
            _, start, end = segs[utt]
            if start - window.shift_s >= -1e-6 and end - window.shift_s <= window.duration_s + 1e-6:
                kept.append(utt)
        dropped = len(text) - len(kept)
        if dropped:
            copy_verbatim = False
            LOG.warning("%s: %d of %d utterances lie outside the extracted audio (%.3f s from %.3f s) "
                        "and are left out", src, dropped, len(text), window.duration_s, window.shift_s)
    if copy_verbatim:
        for path in found:
            if path.is_file():
                shutil.copyfile(path, out / path.name)
    else:
        write_kaldi_map(out / "text", {u: text[u] for u in kept})
        if segs:
            write_segments(out / "segments", {
                u: (segs[u][0], max(0.0, segs[u][1] - window.shift_s), min(window.duration_s, segs[u][2] - window.shift_s))
                for u in kept})
        if spk:
            write_kaldi_map(out / "utt2spk", {u: spk[u] for u in kept if u in spk})
    rel = f"{REFS_DIR}/"
    return ReferencesStream(
        text=file_ref(take, rel + "text"),
        utterances=len(kept),
        segments=file_ref(take, rel + "segments") if (out / "segments").is_file() else None,
        utt2spk=file_ref(take, rel + "utt2spk") if (out / "utt2spk").is_file() else None,
        made_by="extract",
    )


def has_truth(src: Path) -> bool:
    return src.is_dir() and any((src / TRUTH_FILES[k]).is_file() for k in ("aoi", "positions", "clean", "scene"))


def import_truth(src: Path, take: Path, window: Window, made_by: str = "simulate") -> TruthStream:
    """Truth tables, clean speech and scene from ``src`` -> ``take/truth/``, cut to the audio."""
    out = take / TRUTH_DIR
    out.mkdir(exist_ok=True)
    tables: dict[str, TableStream | None] = {}
    end_ns = window.time_base_ns + round(window.duration_s * 1e9)
    for key, table in (("aoi", "truth_aoi"), ("positions", "positions")):
        path = src / TRUTH_FILES[key]
        if not path.is_file():
            tables[key] = None
            continue
        rel = f"{TRUTH_DIR}/{TRUTH_FILES[key]}"
        data = read_table(path, TABLES[table])
        stamps = data["stamp_ns"]
        keep = (stamps >= window.time_base_ns) & (stamps <= end_ns)
        if window.trivial or keep.all():
            shutil.copyfile(path, take / rel)
            rows = len(stamps)
        else:
            rows = write_table(take / rel, TABLES[table], {k: v[keep] for k, v in data.items()})
        tables[key] = TableStream(file_ref(take, rel), table, rows, tuple(data), made_by)
    cleans: dict[str, AudioStream | None] = {}
    for key in ("clean", "clean_early", "clean_direct"):
        cpath = src / TRUTH_FILES[key]
        cleans[key] = _import_clean(cpath, take, window, made_by, key) if cpath.is_file() else None
    scene = None
    spath = src / TRUTH_FILES["scene"]
    if spath.is_file():
        try:
            json.loads(spath.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise TakeError(f"{spath}: not valid JSON: {exc}") from exc
        shutil.copyfile(spath, out / TRUTH_FILES["scene"])
        scene = file_ref(take, f"{TRUTH_DIR}/{TRUTH_FILES['scene']}")
    return TruthStream(aoi=tables["aoi"], positions=tables["positions"], clean=cleans["clean"],
                       clean_early=cleans["clean_early"], clean_direct=cleans["clean_direct"], scene=scene,
                       made_by=made_by)


def _import_clean(path: Path, take: Path, window: Window, made_by: str, key: str = "clean") -> AudioStream:
    info = sf.info(str(path))
    rel = f"{TRUTH_DIR}/{TRUTH_FILES[key]}"
    if info.samplerate != window.rate:
        raise TakeError(f"{path}: clean speech at {info.samplerate} Hz, the take's audio is at {window.rate} Hz")
    offset = round(window.shift_s * window.rate)
    length = round(window.duration_s * window.rate)
    if offset == 0 and info.frames <= length:
        shutil.copyfile(path, take / rel)
        samples = info.frames
    else:
        samples = 0
        with audio_writer(take / rel, info.samplerate, info.channels, info.subtype) as handle:
            if offset < 0:  # the take starts before the clean signal: pad
                pad = min(-offset, length)
                handle.write(np.zeros((pad, info.channels)))
                samples += pad
            pos = 0
            for block in iter_blocks(path, 65536, dtype="float64"):
                lo = max(offset - pos, 0)
                hi = min(block.shape[1], offset + length - pos)
                if hi > lo:
                    part = block[:, lo:hi]
                    handle.write(part.T)
                    samples += part.shape[1]
                pos += block.shape[1]
                if pos >= offset + length:
                    break
    return AudioStream(
        file=file_ref(take, rel), sample_rate_hz=info.samplerate, channels=info.channels, samples=samples,
        sample_format=info.subtype, start_ns=window.time_base_ns, made_by=made_by,
    )
