"""A take's frames -> detections (in parallel) -> tracked AOI timeline, and its evaluation."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import logging
import math
import multiprocessing as mp
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vbcli.errors import TakeError
from vbcli.geometry import KINECT_RGB, CameraIntrinsics, CameraMount
from vbcli.progress import Progress
from vbcli.take import TABLES, TableStream, Take, read_table
from vbcli.vision.bearing import azimuth_at, pixels_to_aoi
from vbcli.vision.detection import Detection, Detector
from vbcli.vision.detectors import DETECTORS
from vbcli.vision.tracker import TrackerConfig, track_bearings

LOG = logging.getLogger("vbcli.vision")
HEAD_PAN = "head_pan_joint_rad"


# --------------------------------------------------------------------------- detectors


def build_detector(name: str, options: dict[str, Any]) -> Detector:
    """The detector ``name`` built with ``options`` (``DETECTORS``), refusing options it does not take."""
    detector: Detector = DETECTORS.entry(name).build(**options)
    return detector


def check_options(name: str, options: dict[str, Any]) -> None:
    """A ``UsageError`` for an unknown detector, or an option (or value) it does not take."""
    DETECTORS.entry(name).resolve(options)


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Frames:
    stamps_ns: np.ndarray  # (N,) int64
    paths: tuple[Path, ...]  # each frame's size is its file's (take.json records the first frame's)


def take_frames(take: Take) -> Frames:
    """The frame index of a take, checked: present, non-empty, stamped (the stamps not all equal)."""
    stream = take.require("frames", "extract the take from a bag with an image topic (vbeam extract --image-topic ...)")
    index = take.file(stream.index.path)
    table = read_table(index, TABLES["frames"])
    stamps = table["stamp_ns"].astype(np.int64)
    if stamps.size == 0:
        raise TakeError(f"{index}: the take has no frames", hint="extract a bag whose image topic has messages")
    if stamps.size > 1 and np.all(stamps == stamps[0]):
        raise TakeError(
            f"{index}: the frames have no time stamps (all {int(stamps[0])} ns)",
            hint="an AOI timeline needs frame times; re-extract with --stamps header or receive (a bag), "
            "or --fps N (a plain recording)",
        )
    paths = tuple(take.path / str(f) for f in table["file"])
    return Frames(stamps, paths)


def kinect_defaults(width: int, height: int) -> CameraIntrinsics:
    """The Kinect RGB intrinsics scaled to a ``width`` px wide image, centred (no camera.json)."""
    scale = width / KINECT_RGB.width
    return CameraIntrinsics(width=width, height=height, fx=KINECT_RGB.fx * scale, fy=KINECT_RGB.fy * scale,
                            cx=width / 2 - 0.5, cy=height / 2 - 0.5)


def check_intrinsics(intr: CameraIntrinsics, where: str) -> CameraIntrinsics | None:
    """``intr``, or None when K is all zero (ROS's "uncalibrated"); a ``TakeError`` for values no
    camera has (fx <= 0 ...), which would make every AOI wrong or NaN."""
    if intr.fx == intr.fy == intr.cx == intr.cy == 0:
        LOG.warning("%s: the camera is uncalibrated (fx = fy = cx = cy = 0): using the Kinect RGB defaults "
                    "scaled to each frame", where)
        return None
    bad = [f"{name} = {value!r} px" for name, value in (("fx", intr.fx), ("fy", intr.fy))
           if not (math.isfinite(value) and value > 0)]
    bad += [f"{name} = {value!r} px" for name, value in (("cx", intr.cx), ("cy", intr.cy)) if not math.isfinite(value)]
    bad += [f"{name} = {value!r} px" for name, value in (("width", intr.width), ("height", intr.height)) if value <= 0]
    bad += [f"distortion {value!r}" for value in intr.distortion if not math.isfinite(value)]
    if bad:
        raise TakeError(f"{where}: not a camera model: {', '.join(bad)} (expected focal lengths > 0, a finite "
                        "principal point and the image size the calibration is for)",
                        hint="fix camera.json with the camera's calibration, or re-extract with "
                        "--camera-info-topic none to use the Kinect defaults")
    return intr


class CameraModels:
    """The intrinsics for each frame size: the take's (camera.json) scaled to the frame when the
    frame is the same picture at another resolution, or the Kinect defaults without camera.json.

    A frame whose aspect ratio differs from camera.json's is refused: no angle is computed with the
    camera model of another image.
    """

    def __init__(self, intr: CameraIntrinsics | None, where: str = "camera.json") -> None:
        self.where = where
        self.base = check_intrinsics(intr, self.where) if intr is not None else None
        if intr is None:
            LOG.info("no %s: using the Kinect RGB defaults (fx = 525 px at 640 px wide)", where)
        self._sizes: dict[tuple[int, int], CameraIntrinsics] = {}

    @classmethod
    def of_take(cls, take: Take) -> CameraModels:
        """The take's camera.json (or the defaults when it has none)."""
        cam = take.manifest.streams.camera
        return cls(take.intrinsics(), str(take.file(cam.file.path)) if cam else "camera.json in the take")

    def for_frame(self, width: int, height: int, path: Path) -> CameraIntrinsics:
        size = (width, height)
        if size not in self._sizes:
            self._sizes[size] = self._model(width, height, path)
        return self._sizes[size]

    def _model(self, width: int, height: int, path: Path) -> CameraIntrinsics:
        base = self.base
        if base is None:
            return kinect_defaults(width, height)
        if (width, height) == (base.width, base.height):
            return base
        sx, sy = width / base.width, height / base.height
        if abs(base.width * sy - width) > 1 or abs(base.height * sx - height) > 1:
            raise TakeError(
                f"{path}: the frame is {width}x{height} px, {self.where} is for {base.width}x{base.height} px, "
                "and the aspect ratios differ: its camera model does not apply to this frame",
                hint="extract frames of one size (crop or resize the images alike), or give a camera.json for "
                "these frames",
            )
        LOG.warning("%s is %dx%d px, %s is for %dx%d px: its intrinsics scaled by %.4g x %.4g for frames of "
                    "this size", path, width, height, self.where, base.width, base.height, sx, sy)
        return dataclasses.replace(base, width=width, height=height, fx=base.fx * sx, fy=base.fy * sy,
                                   cx=(base.cx + 0.5) * sx - 0.5, cy=(base.cy + 0.5) * sy - 0.5)


def read_frame(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        what = "missing" if not path.exists() else "not a readable image"
        raise TakeError(f"{path}: frame {what}", hint="check the take with: vbeam validate TAKE")
    return np.asarray(image)


_WORKER: dict[str, Detector] = {}


def _init_worker(name: str, options: dict[str, Any]) -> None:
    cv2.setNumThreads(1)
    _WORKER["detector"] = build_detector(name, options)


@dataclass(frozen=True)
class Seen:
    """One frame's detections and its size (px) as decoded."""

    width: int
    height: int
    detections: list[Detection]


def _detect_one(detector: Detector, path: Path) -> Seen:
    image = read_frame(path)
    return Seen(int(image.shape[1]), int(image.shape[0]), detector(image))


def _detect_chunk(paths: Sequence[Path]) -> list[Seen]:
    detector = _WORKER["detector"]
    return [_detect_one(detector, p) for p in paths]


def _chunks(items: Sequence[Path], size: int) -> Iterator[Sequence[Path]]:
    for i in range(0, len(items), size):
        yield items[i : i + size]


def detect_frames(
    paths: Sequence[Path], name: str, options: dict[str, Any], jobs: int = 1,
    progress: Progress | None = None, chunk: int = 16,
) -> list[Seen]:
    """Decode and detect every frame, ``jobs`` processes in parallel; results in frame order."""
    results: list[Seen] = []
    total = len(paths)
    if jobs <= 1 or total <= chunk:
        _init_worker(name, options)
        for piece in _chunks(paths, chunk):
            results.extend(_detect_chunk(piece))
            if progress:
                progress(len(results), total)
        return results
    build_detector(name, options)  # fail here, once, on bad options or models
    # not fork: OpenCV's thread pool does not survive a fork of a process that already used it
    context = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_init_worker,
                                initargs=(name, options)) as pool:
        for part in pool.map(_detect_chunk, _chunks(paths, chunk)):
            results.extend(part)
            if progress:
                progress(len(results), total)
    return results


# --------------------------------------------------------------------------- timeline


@dataclass(frozen=True)
class Timeline:
    """The AOI timeline: columns of TABLES['aoi'] plus extras (``aoi_std_deg``, ``azimuth_deg``)."""

    columns: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def rows(self) -> int:
        return len(self.columns["stamp_ns"])


def bearings(dets: Sequence[Detection], camera: CameraIntrinsics,
             mount: CameraMount | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One frame's detections -> the tracker's candidates: (AOI deg, score) of each."""
    if not dets:
        return np.zeros(0), np.zeros(0)
    u = np.array([d.center[0] for d in dets])
    v = np.array([d.center[1] for d in dets])
    return pixels_to_aoi(u, v, camera, mount), np.array([d.score for d in dets])


def timeline_from_detections(
    stamps_ns: np.ndarray, detections: Sequence[Sequence[Detection]],
    intr: CameraIntrinsics | Sequence[CameraIntrinsics], mount: CameraMount | None = None,
    config: TrackerConfig | None = None, smooth: bool = False,
) -> Timeline:
    """Bearings of every detection (``intr``: one camera model, or each frame's), then the tracker
    (``smooth``: and RTS smoother); one row per frame."""
    cameras = [intr] * len(detections) if isinstance(intr, CameraIntrinsics) else list(intr)
    candidates = [bearings(dets, camera, mount) for dets, camera in zip(detections, cameras, strict=True)]
    samples = track_bearings(stamps_ns, candidates, config, smooth=smooth)
    nan = math.nan
    boxes = [
        (dets[s.chosen].x, dets[s.chosen].y, dets[s.chosen].w, dets[s.chosen].h) if s.chosen >= 0 else (nan,) * 4
        for s, dets in zip(samples, detections, strict=True)
    ]
    box = np.array(boxes, dtype=float).reshape(-1, 4)
    cols: dict[str, np.ndarray] = {
        "stamp_ns": np.asarray(stamps_ns, dtype=np.int64),
        "aoi_deg": np.array([s.aoi_deg for s in samples]),
        "confidence": np.array([s.confidence for s in samples]),
        "state": np.array([s.state for s in samples], dtype=object),
        "box_x_px": box[:, 0], "box_y_px": box[:, 1], "box_w_px": box[:, 2], "box_h_px": box[:, 3],
        "aoi_std_deg": np.array([s.std_deg for s in samples]),
    }
    return Timeline(cols)


def add_azimuth(timeline: Timeline, take: Take) -> Timeline:
    """Add the target's azimuth (deg, CCW) where the take has the poses for it.

    ``azimuth_deg``: in the robot's base frame, ``AOI + head pan`` (joints
    stream with ``head_pan_joint_rad``).  ``azimuth_odom_deg``: in the odom
    frame, adding the base yaw (base_pose stream), wrapped to (-180, 180].
    """
    joints = take.manifest.streams.joints
    if joints is None:
        return timeline
    table = take.read_table(joints)
    if HEAD_PAN not in table or len(table["stamp_ns"]) == 0:
        return timeline
    cols = dict(timeline.columns)
    cols["azimuth_deg"] = azimuth_at(cols["stamp_ns"], cols["aoi_deg"], table["stamp_ns"], table[HEAD_PAN])
    pose = take.manifest.streams.base_pose
    if pose is not None:
        base = take.read_table(pose)
        if len(base["stamp_ns"]):
            odom = azimuth_at(cols["stamp_ns"], cols["azimuth_deg"], base["stamp_ns"], np.unwrap(base["yaw_rad"]))
            cols["azimuth_odom_deg"] = (odom + 180.0) % 360.0 - 180.0
    return Timeline(cols)


def track_take(
    take: Take, detector: str = "sign", options: dict[str, Any] | None = None, jobs: int = 1,
    config: TrackerConfig | None = None, progress: Progress | None = None, smooth: bool = False,
) -> Timeline:
    """The whole step: the take's frames -> AOI timeline (nothing is written)."""
    frames = take_frames(take)
    models = CameraModels.of_take(take)
    seen = detect_frames(frames.paths, detector, options or {}, jobs, progress)
    cameras = [models.for_frame(s.width, s.height, p) for s, p in zip(seen, frames.paths, strict=True)]
    timeline = timeline_from_detections(frames.stamps_ns, [s.detections for s in seen], cameras,
                                        take.geometry.camera, config, smooth)
    return add_azimuth(timeline, take)


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class Evaluation:
    frames: int  # frames inside the truth's time span
    in_view: int  # of which the target was in view
    estimated: int  # in view and with an AOI (tracked or coasting)
    detected: int  # in view and tracked (a detection was used)
    mean_abs_deg: float
    median_abs_deg: float
    p95_abs_deg: float
    max_abs_deg: float

    @property
    def detection_rate_pct(self) -> float:
        return 100.0 * self.detected / self.in_view if self.in_view else math.nan


def has_truth(take: Take) -> bool:
    truth = take.manifest.streams.truth
    return truth is not None and truth.aoi is not None


def require_truth(take: Take) -> TableStream:
    truth = take.manifest.streams.truth
    if truth is None or truth.aoi is None:
        raise TakeError(
            f"{take.path}: the take has no ground-truth AOI (streams.truth.aoi)",
            hint="--eval needs a simulated take (vbeam simulate, then vbeam extract)",
        )
    return truth.aoi


def truth_at(take: Take, stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True AOI (deg) and in-view flags at ``stamps_ns``; ``inside`` marks stamps within the truth span."""
    stream = require_truth(take)
    table = take.read_table(stream)
    t = table["stamp_ns"]
    if t.size == 0:
        raise TakeError(f"{take.file(stream.file.path)}: the truth AOI table is empty")
    rel = (np.asarray(stamps_ns) - t[0]).astype(float)
    trel = (t - t[0]).astype(float)
    aoi = np.interp(rel, trel, table["aoi_deg"])
    nearest = np.clip(np.searchsorted(trel, rel), 0, t.size - 1)
    prev = np.clip(nearest - 1, 0, t.size - 1)
    pick = np.where(np.abs(trel[prev] - rel) < np.abs(trel[nearest] - rel), prev, nearest)
    in_view = table["in_view"][pick] > 0
    inside = (rel >= trel[0]) & (rel <= trel[-1])
    return aoi, in_view & inside, inside


def evaluate(timeline: Timeline, take: Take) -> Evaluation:
    """|AOI error| where the target is in view, and the detection rate."""
    cols = timeline.columns
    true_aoi, in_view, inside = truth_at(take, cols["stamp_ns"])
    est = cols["aoi_deg"]
    have = in_view & np.isfinite(est)
    err = np.abs(est[have] - true_aoi[have])
    stat = (lambda f: float(f(err))) if err.size else (lambda f: math.nan)
    return Evaluation(
        frames=int(inside.sum()), in_view=int(in_view.sum()), estimated=int(have.sum()),
        detected=int((in_view & (cols["state"] == "tracked")).sum()),
        mean_abs_deg=stat(np.mean), median_abs_deg=stat(np.median),
        p95_abs_deg=stat(lambda e: np.percentile(e, 95)), max_abs_deg=stat(np.max),
    )


def format_evaluation(ev: Evaluation) -> str:
    return "\n".join([
        f"frames evaluated:   {ev.frames} ({ev.in_view} with the target in view)",
        f"detection rate:     {ev.detection_rate_pct:.1f} % of in-view frames tracked on a detection",
        f"AOI estimated:      {ev.estimated} in-view frames (tracked or coasting)",
        f"|AOI error| mean:   {ev.mean_abs_deg:.3f} deg",
        f"|AOI error| median: {ev.median_abs_deg:.3f} deg",
        f"|AOI error| p95:    {ev.p95_abs_deg:.3f} deg",
        f"|AOI error| max:    {ev.max_abs_deg:.3f} deg",
    ])


def evaluation_dict(ev: Evaluation) -> dict[str, float | int]:
    return {
        "frames": ev.frames, "in_view": ev.in_view, "estimated": ev.estimated, "detected": ev.detected,
        "detection_rate_pct": ev.detection_rate_pct, "mean_abs_deg": ev.mean_abs_deg,
        "median_abs_deg": ev.median_abs_deg, "p95_abs_deg": ev.p95_abs_deg, "max_abs_deg": ev.max_abs_deg,
    }


