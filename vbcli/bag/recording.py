"""Plain recordings (a WAV/FLAC file, optional video or image folder) -> a take.

For users who recorded without ROS (the paper's own audio came from the
Kinect SDK).  The audio is copied sample-exact in its own sample format;
``time_base_ns`` is ``start_ns`` (default 0: times are then relative to the
recording's start).  Frames from ``--video`` are decoded with OpenCV and
stored losslessly (binary PPM), stamped from the video's own timestamps
(``start_ns`` at the first frame) or with ``--fps`` at ``start_ns + i / fps``;
frames from a folder are the files OpenCV reads, told apart by content (a
file of another kind is skipped and reported), copied byte for byte under
their content's extension and stamped from ``--fps`` or from their file
names when those are integer ROS times in nanoseconds.  ``source.stamps``
says which: ``video``, ``fps`` or ``names`` (``none`` without frames).
"""

from __future__ import annotations

import dataclasses
import logging
import math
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
from vbcli.bag.frames import SIGNATURE_BYTES, FrameWriter, encoding_name, image_format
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


@dataclass(frozen=True)
class FrameFile:
    path: Path
    ext: str  # the format's file extension, from the content (frames.image_format)


def _frame_files(folder: Path) -> tuple[list[FrameFile], list[str]]:
    """The images OpenCV reads in ``folder`` (told apart by content), and what was skipped and why."""
    if not folder.is_dir():
        raise UsageError(f"--frames {folder}: not a directory")
    files: list[FrameFile] = []
    skipped: list[str] = []
    for path in sorted(folder.iterdir()):
        if not path.is_file():
            skipped.append(f"{path.name} (not a file)")
            continue
        try:
            with open(path, "rb") as handle:
                head = handle.read(SIGNATURE_BYTES)
        except OSError as exc:
            skipped.append(f"{path.name} (cannot read: {exc.strerror})")
            continue
        ext = image_format(head)
        if ext is None or not cv2.haveImageReader(str(path)):
            what = "not an image format OpenCV reads" if ext is None else f"{ext}: not in this OpenCV build"
            skipped.append(f"{path.name} ({what})")
            continue
        files.append(FrameFile(path, ext))
    if not files:
        raise UsageError(f"--frames {folder}: no images that OpenCV reads"
                         + (f" (skipped: {_listed(skipped)})" if skipped else " (the folder is empty)"),
                         hint="frames are image files (JPEG, PNG, WebP, TIFF, BMP, netpbm...), one per frame")
    return files, skipped


def _listed(items: Sequence[str], most: int = 5) -> str:
    return ", ".join(items[:most]) + (f" ... ({len(items)} in all)" if len(items) > most else "")


def _stamped_frames(files: Sequence[FrameFile], fps: float | None,
                    start_ns: int) -> tuple[list[tuple[FrameFile, int]], str]:
    """(file, stamp) in order and how they were stamped (``source.stamps``): from ``fps``
    (``fps``), else from file names that are ROS times in ns (``names``)."""
    if fps:
        return [(f, start_ns + round(i * 1e9 / fps)) for i, f in enumerate(files)], "fps"
    if all(re.fullmatch(r"\d+", f.path.stem) for f in files):
        pairs = sorted(((f, int(f.path.stem)) for f in files), key=lambda x: x[1])
        if pairs[0][1] > 10**15 and start_ns == 0:
            LOG.warning("frame names look like absolute ROS times but --start-ns is 0: give --start-ns, the "
                        "ROS time of the first audio sample, to align audio and frames")
        return pairs, "names"
    raise UsageError(f"--frames {files[0].path.parent}: cannot stamp the frames",
                     hint="give --fps N, or name the files by their ROS time in ns (1700000000123456789.jpg)")


def _copy_frames(folder: Path, frames: FrameWriter, fps: float | None, start_ns: int) -> tuple[str, list[str]]:
    """Copy the folder's images byte for byte, named by their content's format; stamps kind and notes."""
    images, skipped = _frame_files(folder)
    stamped, kind = _stamped_frames(images, fps, start_ns)
    renamed = []
    for image, stamp in stamped:
        if frames.wants(stamp):
            named = image.path.suffix.lower().lstrip(".")
            if encoding_name(named) != encoding_name(image.ext):
                renamed.append(f"{image.path.name} ({image.ext})")
            frames.add_bytes(stamp, image.path.read_bytes(), image.ext, None, image.ext)
    notes = [f"frames copied from {folder}"]
    if skipped:
        LOG.warning("--frames %s: skipped %d file(s) that are not frames: %s", folder, len(skipped),
                    _listed(skipped))
        notes.append(f"{len(skipped)} file(s) of {folder} skipped: {_listed(skipped)}")
    if renamed:
        LOG.warning("--frames %s: %d file name(s) do not match the content, stored by content: %s", folder,
                    len(renamed), _listed(renamed))
        notes.append(f"{len(renamed)} frame(s) stored by their content's format: {_listed(renamed)}")
    return kind, notes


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
        stamps = "none"
        if opts.frames_dir or opts.video:
            with FrameWriter(take, str(opts.frames_dir or opts.video), opts.every, opts.max_fps) as frames:
                if opts.frames_dir:
                    stamps, more = _copy_frames(opts.frames_dir, frames, opts.fps, opts.start_ns)
                    notes.extend(more)
                else:
                    assert opts.video is not None
                    stamps, timing = _read_video(opts.video, frames, opts.fps, opts.start_ns)
                    notes.append(f"frames decoded from {opts.video.name}, stamped {timing}, stored losslessly "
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
        source = Source(kind="wav", files=tuple(files), stamps=stamps, notes="; ".join(notes))
        manifest = new_manifest(geometry, source, opts.start_ns).with_streams(**streams)
        manifest = manifest.with_provenance(_provenance(opts.parameters(), files))
        write_manifest(take, manifest)
    return Result(Path(out), manifest)


def _read_video(path: Path, frames: FrameWriter, fps: float | None, start_ns: int) -> tuple[str, str]:
    """Decode the video's frames into ``frames``; ``source.stamps`` and how the frames were stamped.

    Frame ``i`` is at ``start_ns`` + its presentation time less the first frame's (``video``: a
    variable frame rate is kept), or ``start_ns + i / fps`` (``fps``) with ``--fps``.  Should the
    video's timestamps stop increasing, the frames from there on follow its nominal frame rate.
    """
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UsageError(f"--video {path}: OpenCV cannot open the video")
    try:
        rate = fps or float(cap.get(cv2.CAP_PROP_FPS) or 0)
        use_pts = fps is None
        first_ms = last_ms = math.nan
        base_ns, base_i = start_ns, 0  # the last frame stamped by its timestamp
        i = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if use_pts:
                pts_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                if i == 0:
                    first_ms = last_ms = pts_ms
                elif pts_ms > last_ms:
                    last_ms = pts_ms
                else:  # also NaN
                    use_pts = False
                    LOG.warning("--video %s: frame %d's timestamp %g ms does not follow %g ms; stamping the "
                                "frames from there on at the nominal frame rate", path, i, pts_ms, last_ms)
            if use_pts:
                base_ns, base_i = start_ns + round((last_ms - first_ms) * 1e6), i
                stamp = base_ns
            else:
                if not rate or rate != rate:
                    raise UsageError(f"--video {path}: the frame rate is unknown", hint="give --fps N")
                stamp = base_ns + round((i - base_i) * 1e9 / rate)
            if frames.wants(stamp):
                frames.add_array(stamp, np.ascontiguousarray(img), "video")
            i += 1
        if fps is None and (use_pts or base_i > 0):
            return "video", "by its timestamps" + ("" if use_pts else f" to frame {base_i}, then at {rate:g} fps")
        return "fps", f"at {rate:g} fps"
    finally:
        cap.release()
