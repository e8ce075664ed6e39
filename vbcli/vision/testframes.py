"""Synthetic camera frames with targets at known pixels, for tests and benchmarks.

Everything is drawn with sub-pixel accuracy (``cv2.fillPoly`` with ``shift``)
so that a detector's centre error can be measured against the exact value.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

SIGN_BGR = (32, 16, 200)  # the plate's face, RGB (200, 16, 32)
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
