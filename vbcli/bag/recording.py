"""Plain recordings (a WAV/FLAC file, optional video or image folder) -> a take.

For users who recorded without ROS (the paper's own audio came from the
Kinect SDK).  The audio is copied sample-exact in its own sample format;
``time_base_ns`` is ``start_ns`` (default 0: times are then relative to the
recording's start).  Frames from ``--video`` are decoded with OpenCV and
stored losslessly (binary PPM), stamped ``start_ns + i / fps``; frames from a folder
are copied byte for byte, stamped from ``--fps`` or from their file names
when those are integer ROS times in nanoseconds.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import soundfile as sf

from vbcli.audio import audio_info, audio_writer, iter_blocks
from vbcli.bag.extract import Result, _provenance, resolve_geometry, source_files
from vbcli.bag.frames import FrameWriter
from vbcli.bag.sidecar import Window, has_truth, import_references, import_truth
from vbcli.errors import AudioFormatError, UsageError
from vbcli.progress import Progress
from vbcli.take import (
    AUDIO_FILE,
    FRAMES_DIR,
    FRAMES_INDEX,
    AudioStream,
    FramesStream,
    Source,
    create_take,
    file_ref,
    new_manifest,
    write_manifest,
)

LOG = logging.getLogger("vbcli.bag")

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".ppm", ".pgm")
WAV_SUBTYPES = {"PCM_16": "int16", "PCM_24": "int32", "PCM_32": "int32", "FLOAT": "float32", "DOUBLE": "float64"}


@dataclass(frozen=True)
class RecordingOptions:
    geometry: str | None = None
    channel_order: str | None = None
    frames_dir: Path | None = None
    video: Path | None = None
    fps: float | None = None
    start_ns: int = 0  # ROS time of audio sample 0
    every: int = 1
    max_fps: float | None = None
    refs: Path | None = None
    truth: Path | None = None
    source_hash: Literal["fingerprint", "full"] = "fingerprint"

    def parameters(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(self).items()}


def _frame_files(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise UsageError(f"--frames {folder}: not a directory")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise UsageError(f"--frames {folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _stamped_frames(files: Sequence[Path], fps: float | None, start_ns: int) -> list[tuple[Path, int]]:
    """(file, stamp) in order: stamps from ``fps``, else from file names that are ROS times in ns."""
    if fps:
        return [(p, start_ns + round(i * 1e9 / fps)) for i, p in enumerate(files)]
    if all(re.fullmatch(r"\d+", p.stem) for p in files):
        pairs = sorted(((p, int(p.stem)) for p in files), key=lambda x: x[1])
        if pairs[0][1] > 10**15 and start_ns == 0:
            LOG.warning("frame names look like absolute ROS times but --start-ns is 0: give --start-ns, the "
                        "ROS time of the first audio sample, to align audio and frames")
        return pairs
    raise UsageError(f"--frames {files[0].parent}: cannot stamp the frames",
                     hint="give --fps N, or name the files by their ROS time in ns (1700000000123456789.jpg)")


def extract_recording(
    audio_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    opts: RecordingOptions = RecordingOptions(),
    overwrite: bool = False,
    progress: Progress | None = None,
) -> Result:
    """Copy a plain recording (and its frames, references, truth) into the take ``out``."""
    src = Path(audio_path)
    if not src.is_file():
        raise UsageError(f"{src}: no such audio file")
    if opts.frames_dir and opts.video:
        raise UsageError("give --frames DIR or --video FILE, not both")
    info = audio_info(src)
    geometry = resolve_geometry(opts.geometry, opts.channel_order, info.channels)
    subtype = info.subtype if info.subtype in WAV_SUBTYPES else "PCM_16"
    dtype = WAV_SUBTYPES[subtype]
    inputs = [src] + [p for p in (opts.video,) if p]
    files = source_files(inputs, full_hash=opts.source_hash == "full")
    with create_take(out, overwrite) as take:
        samples = 0
        with audio_writer(take / AUDIO_FILE, info.samplerate, info.channels, subtype) as handle:
            try:
                for block in iter_blocks(src, 1 << 16, dtype=dtype):
                    handle.write(block.T)
                    samples += block.shape[1]
                    if progress:
                        progress(samples / info.samplerate, info.frames / info.samplerate)
            except (RuntimeError, sf.LibsndfileError) as exc:
                raise AudioFormatError(f"{src}: cannot read the audio: {exc}") from exc
        streams: dict[str, Any] = {
            "audio": AudioStream(
                file=file_ref(take, AUDIO_FILE), sample_rate_hz=info.samplerate, channels=info.channels,
                samples=samples, sample_format=subtype, start_ns=opts.start_ns,
                channel_names=geometry.channel_names, made_by="extract",
            )
        }
        notes = [f"audio copied from {src.name} ({info.subtype})"]
        frames = None
        if opts.frames_dir or opts.video:
            with FrameWriter(take, str(opts.frames_dir or opts.video), opts.every, opts.max_fps) as frames:
                if opts.frames_dir:
                    images = _frame_files(opts.frames_dir)
                    for path, stamp in _stamped_frames(images, opts.fps, opts.start_ns):
                        if frames.wants(stamp):
                            ext = path.suffix.lower().lstrip(".")
                            frames.add_bytes(stamp, path.read_bytes(), {"jpeg": "jpg", "tif": "tiff"}.get(ext, ext),
                                             None, ext)
                    notes.append(f"frames copied from {opts.frames_dir}")
                else:
                    assert opts.video is not None
                    fps = _read_video(opts.video, frames, opts.fps, opts.start_ns)
                    notes.append(f"frames decoded from {opts.video.name} at {fps:g} fps, stored losslessly "
                                 f"({frames.encoding or 'none'})")
            if frames.count:
                streams["frames"] = FramesStream(
                    index=file_ref(take, FRAMES_INDEX), directory=FRAMES_DIR, count=frames.count,
                    width=frames.width, height=frames.height, encoding=frames.encoding, made_by="extract",
                )
        window = Window(0.0, samples / info.samplerate, opts.start_ns, info.samplerate)
        if opts.refs:
            streams["references"] = import_references(opts.refs, take, window)
        if opts.truth:
            if not has_truth(opts.truth):
                raise UsageError(f"--truth {opts.truth}: no truth files (truth_aoi.csv, positions.csv, ...)")
            streams["truth"] = import_truth(opts.truth, take, window)
        source = Source(kind="wav", files=tuple(files), stamps="none", notes="; ".join(notes))
        manifest = new_manifest(geometry, source, opts.start_ns).with_streams(**streams)
        manifest = manifest.with_provenance(_provenance(opts.parameters(), files))
        write_manifest(take, manifest)
    return Result(Path(out), manifest)


def _read_video(path: Path, frames: FrameWriter, fps: float | None, start_ns: int) -> float:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UsageError(f"--video {path}: OpenCV cannot open the video")
    try:
        rate = fps or float(cap.get(cv2.CAP_PROP_FPS) or 0)
        if not rate or rate != rate:
            raise UsageError(f"--video {path}: the frame rate is unknown", hint="give --fps N")
        i = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            stamp = start_ns + round(i * 1e9 / rate)
            if frames.wants(stamp):
                frames.add_array(stamp, np.ascontiguousarray(img), "video")
            i += 1
        return rate
    finally:
        cap.release()
