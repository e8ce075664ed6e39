"""Synthetic camera frames with targets at known pixels, for tests and benchmarks.

Everything is drawn with sub-pixel accuracy (``cv2.fillPoly`` with ``shift``)
so that a detector's centre error can be measured against the exact value.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from vbcli.geometry import KINECT_RGB, CameraIntrinsics
from vbcli.sim.camera import SIGN_BGR  # the plate's face, as the simulator draws it

_SHIFT = 4
_ONE = 1 << _SHIFT


def background(rng: np.random.Generator, width: int = 640, height: int = 480, clutter: int = 12) -> np.ndarray:
    """A textured room-like background with coloured (non-octagonal) clutter, BGR uint8."""
    grey = rng.uniform(50, 200, size=(height // 16 + 1, width // 16 + 1, 1)).astype(np.float32)
    tint = rng.normal(0, 12, size=grey.shape[:2] + (3,)).astype(np.float32)
    base = cv2.resize(grey + tint, (width, height), interpolation=cv2.INTER_CUBIC)
    base += rng.normal(0, 10, size=(height, width, 3)).astype(np.float32)
    img = np.clip(base, 0, 255).astype(np.uint8)
    img = np.asarray(cv2.GaussianBlur(img, (3, 3), 0))
    for _ in range(clutter):
        colour = tuple(int(c) for c in rng.integers(0, 256, size=3))
        while colour[2] > 1.4 * max(colour[0], colour[1]) + 30:  # keep red targets for the tests to place
            colour = tuple(int(c) for c in rng.integers(0, 256, size=3))
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        w, h = int(rng.integers(10, 90)), int(rng.integers(10, 90))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + w, y + h), colour, -1)
        else:
            cv2.line(img, (x, y), (x + w, y + h), colour, int(rng.integers(2, 8)))
    return img


def octagon_vertices(cx: float, cy: float, across_flats_px: float, squeeze: float = 1.0) -> np.ndarray:
    """``(8, 2)`` vertices of an upright regular octagon (flat top), width scaled by ``squeeze``."""
    radius = across_flats_px / 2.0 / math.cos(math.pi / 8)
    ang = np.deg2rad(22.5 + 45.0 * np.arange(8))
    return np.stack([cx + squeeze * radius * np.cos(ang), cy + radius * np.sin(ang)], axis=1)


def _fill(img: np.ndarray, pts: np.ndarray, colour: tuple[int, int, int]) -> None:
    cv2.fillPoly(img, [np.round(pts * _ONE).astype(np.int32)], colour, cv2.LINE_AA, shift=_SHIFT)


def draw_sign(
    img: np.ndarray, cx: float, cy: float, across_flats_px: float, squeeze: float = 1.0,
    face_bgr: tuple[int, int, int] = SIGN_BGR,
) -> None:
    """Draw the testbed target in place: white octagon rim, red face, white STOP text."""
    _fill(img, octagon_vertices(cx, cy, across_flats_px, squeeze), (245, 245, 245))
    face = across_flats_px * 0.92
    _fill(img, octagon_vertices(cx, cy, face, squeeze), face_bgr)
    scale = face / 110.0
    thick = max(1, int(round(face / 30)))
    (tw, th), _ = cv2.getTextSize("STOP", cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    if tw > 2:
        cv2.putText(
            img, "STOP", (int(round(cx - tw / 2)), int(round(cy + th / 2))),
            cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA,
        )


def draw_red_disc(img: np.ndarray, cx: float, cy: float, diameter_px: float) -> None:
    cv2.circle(img, (int(round(cx * _ONE)), int(round(cy * _ONE))), int(round(diameter_px / 2 * _ONE)),
               SIGN_BGR, -1, cv2.LINE_AA, shift=_SHIFT)


def draw_red_square(img: np.ndarray, cx: float, cy: float, side_px: float) -> None:
    h = side_px / 2
    _fill(img, np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]), SIGN_BGR)


def motion_blur(img: np.ndarray, length_px: int, angle_deg: float = 0.0) -> np.ndarray:
    """Blur along a line of ``length_px`` pixels (centred, so the image does not shift)."""
    if length_px <= 1:
        return img
    k = np.zeros((length_px, length_px), np.float32)
    k[length_px // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((length_px - 1) / 2, (length_px - 1) / 2), angle_deg, 1.0)
    k = np.asarray(cv2.warpAffine(k, rot, (length_px, length_px)), np.float32)
    k /= k.sum()
    return cv2.filter2D(img, -1, k, anchor=(-1, -1), borderType=cv2.BORDER_REFLECT)


def jpeg(img: np.ndarray, quality: int = 70) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR))


def noise(img: np.ndarray, rng: np.random.Generator, sigma: float = 6.0) -> np.ndarray:
    return np.clip(img.astype(np.float32) + rng.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)


def lighting(img: np.ndarray, gain: float = 1.0, cast_bgr: tuple[float, float, float] = (1, 1, 1),
             gamma: float = 1.0) -> np.ndarray:
    """Global brightness ``gain``, per-channel colour cast, gamma."""
    x = img.astype(np.float32) / 255.0
    x = np.clip(x * gain * np.array(cast_bgr, np.float32), 0, 1) ** gamma
    return (x * 255 + 0.5).astype(np.uint8)


def occlude(img: np.ndarray, x0: float, y0: float, x1: float, y1: float, bgr: tuple[int, int, int] = (90, 90, 90)) -> None:
    """Cover a rectangle (an object in front of the target) in place."""
    cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), bgr, -1)


# --------------------------------------------------------------------------- takes


def aoi_to_pixel(aoi_deg: float, v: float, intr: CameraIntrinsics) -> tuple[float, float]:
    """Undistorted pixel ``(u, v)`` on row ``v`` whose AOI (aligned mount) is ``aoi_deg``."""
    y = (v - intr.cy) / intr.fy
    x = -math.tan(math.radians(aoi_deg)) * math.sqrt(1.0 + y * y)
    return intr.cx + intr.fx * x, v


def distort_pixel(u: float, v: float, intr: CameraIntrinsics) -> tuple[float, float]:
    """Where an undistorted pixel lands in the recorded (distorted) image."""
    if not any(intr.distortion):
        return u, v
    ray = np.array([[(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0]])
    pts, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), intr.matrix, np.asarray(intr.distortion))
    return float(pts[0, 0, 0]), float(pts[0, 0, 1])


def render_take(
    path: str | os.PathLike[str],
    aoi_deg: np.ndarray,
    fps: float = 30.0,
    target: str = "sign",
    size_px: float | np.ndarray = 60.0,
    rows_px: float | np.ndarray | None = None,
    intr: CameraIntrinsics | None = None,
    head_pan_rad: np.ndarray | None = None,
    encoding: str = "jpg",
    seed: int = 0,
    degrade: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None,
    marker_id: int = 7,
    time_base_ns: int = 1_700_000_000_000_000_000,
    hidden: np.ndarray | None = None,
    write_camera: bool = True,
    base_yaw_rad: np.ndarray | None = None,
) -> Path:
    """Build a take whose frames show ``target`` (``sign`` or ``aruco``) at AOI ``aoi_deg[i]``.

    Writes frames (``frames/NNNNNN.jpg``), ``frames.csv``, ``camera.json``,
    ``truth/truth_aoi.csv`` (and ``joints.csv`` with ``head_pan_rad``).
    ``hidden[i]`` true leaves the target out of frame ``i`` (in_view 0);
    ``base_yaw_rad`` adds a ``base_pose.csv`` (x = y = 0).
    """
    from vbcli.geometry import KINECT
    from vbcli.take import (
        BASE_POSE_FILE,
        CAMERA_FILE,
        FRAMES_DIR,
        FRAMES_INDEX,
        JOINTS_FILE,
        TABLES,
        CameraStream,
        FramesStream,
        Source,
        TableStream,
        TruthStream,
        create_take,
        file_ref,
        new_manifest,
        write_manifest,
        write_table,
    )

    intr = intr or KINECT_RGB
    rng = np.random.default_rng(seed)
    n = len(aoi_deg)
    stamps = time_base_ns + np.round(np.arange(n) * 1e9 / fps).astype(np.int64)
    sizes = np.broadcast_to(np.asarray(size_px, dtype=float), (n,))
    rows = np.broadcast_to(np.asarray(intr.cy if rows_px is None else rows_px, dtype=float), (n,))
    hide = np.zeros(n, bool) if hidden is None else np.asarray(hidden, bool)
    bg = background(rng, intr.width, intr.height)
    with create_take(path) as root:
        (root / FRAMES_DIR).mkdir()
        files, hashes, in_view = [], [], []
        for i in range(n):
            img = bg.copy()
            if rng.random() < 0.5:  # a little camera shake in the background
                img = np.roll(img, int(rng.integers(-3, 4)), axis=1)
            u, v = distort_pixel(*aoi_to_pixel(float(aoi_deg[i]), float(rows[i]), intr), intr)
            half = sizes[i] / 2
            visible = not hide[i] and -0.3 * half < u < intr.width + 0.3 * half
            if not hide[i]:
                if target == "sign":
                    draw_sign(img, u, v, sizes[i])
                else:
                    draw_marker(img, u, v, sizes[i], marker_id)
            if degrade is not None:
                img = degrade(img, rng)
            name = f"{FRAMES_DIR}/{i:06d}.{encoding}"
            params = [cv2.IMWRITE_JPEG_QUALITY, 85] if encoding == "jpg" else []
            cv2.imwrite(str(root / name), img, params)
            files.append(name)
            hashes.append(file_ref(root, name).sha256)
            in_view.append(int(visible and 0 <= u < intr.width))
        write_table(root / FRAMES_INDEX, TABLES["frames"],
                    {"index": np.arange(n), "stamp_ns": stamps, "file": files, "sha256": hashes})
        cam = dict(intr.to_dict(), frame_id="head_mount_kinect_rgb_optical_frame")
        if write_camera:
            (root / CAMERA_FILE).write_text(json.dumps(cam), encoding="utf-8")
        pan = np.zeros(n) if head_pan_rad is None else np.asarray(head_pan_rad, dtype=float)
        (root / "truth").mkdir()
        truth_cols = ("stamp_ns", "aoi_deg", "head_pan_rad", "in_view")
        write_table(root / "truth/truth_aoi.csv", TABLES["truth_aoi"],
                    dict(zip(truth_cols, (stamps, np.asarray(aoi_deg, float), pan, np.array(in_view)), strict=True)))
        manifest = new_manifest(KINECT, Source(kind="simulation", stamps="header"), int(stamps[0]))
        streams: dict[str, object] = {
            "frames": FramesStream(index=file_ref(root, FRAMES_INDEX), directory=FRAMES_DIR, count=n,
                                   width=intr.width, height=intr.height,
                                   encoding="jpeg" if encoding == "jpg" else encoding, made_by="test"),
            "truth": TruthStream(aoi=TableStream(file_ref(root, "truth/truth_aoi.csv"), "truth_aoi", n,
                                                 truth_cols, "test"), made_by="test"),
        }
        if write_camera:
            streams["camera"] = CameraStream(file_ref(root, CAMERA_FILE), made_by="test")
        if head_pan_rad is not None:
            write_table(root / JOINTS_FILE, TABLES["joints"], {"stamp_ns": stamps, "head_pan_joint_rad": pan})
            streams["joints"] = TableStream(file_ref(root, JOINTS_FILE), "joints", n,
                                            ("stamp_ns", "head_pan_joint_rad"), "test")
        if base_yaw_rad is not None:
            zeros = np.zeros(n)
            write_table(root / BASE_POSE_FILE, TABLES["base_pose"],
                        {"stamp_ns": stamps, "x_m": zeros, "y_m": zeros, "yaw_rad": np.asarray(base_yaw_rad, float)})
            streams["base_pose"] = TableStream(file_ref(root, BASE_POSE_FILE), "base_pose", n,
                                               ("stamp_ns", "x_m", "y_m", "yaw_rad"), "test")
        write_manifest(root, manifest.with_streams(**streams))
    return Path(path)


def draw_marker(img: np.ndarray, cx: float, cy: float, size_px: float, marker_id: int = 7,
                dictionary: int = cv2.aruco.DICT_4X4_50) -> None:
    """Draw an ArUco marker (with a white quiet zone) centred at ``(cx, cy)``, sub-pixel placed."""
    dic = cv2.aruco.getPredefinedDictionary(dictionary)
    side = 240
    marker = cv2.aruco.generateImageMarker(dic, marker_id, side)
    pad = side // 6
    tile = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    tile = cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
    full = size_px * tile.shape[0] / side  # size_px is the black square's side
    scale = full / tile.shape[0]
    # map tile pixel centres so that the tile's centre lands on (cx, cy)
    c = (tile.shape[0] - 1) / 2
    m = np.array([[scale, 0, cx - scale * c], [0, scale, cy - scale * c]], dtype=np.float64)
    warped = cv2.warpAffine(tile, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_AREA,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    cover = cv2.warpAffine(np.full(tile.shape[:2], 255, np.uint8), m, (img.shape[1], img.shape[0]),
                           flags=cv2.INTER_LINEAR)
    alpha = (cover.astype(np.float32) / 255.0)[..., None]
    img[:] = (alpha * warped + (1 - alpha) * img).astype(np.uint8)
