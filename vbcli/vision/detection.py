"""What every detector returns: boxes in pixels with a score and a label."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One detected object.

    ``x, y, w, h``: box in pixels, top-left origin (``x`` right, ``y`` down).
    ``score``: 0..1.  ``point``: the pixel the AOI is taken from when it is
    not the box centre (e.g. the projected centre of a template).
    """

    x: float
    y: float
    w: float
    h: float
    score: float
    label: str
    point: tuple[float, float] | None = None

    @property
    def center(self) -> tuple[float, float]:
        """``(u, v)`` in pixels: the point used for the AOI."""
        if self.point is not None:
            return self.point
        return (self.x + self.w / 2.0, self.y + self.h / 2.0)


#: ``detector(image_bgr (H, W, 3) uint8) -> detections sorted by score, best first``.
Detector = Callable[[np.ndarray], list[Detection]]


def sort_by_score(detections: list[Detection]) -> list[Detection]:
    return sorted(detections, key=lambda d: -d.score)


def iou(a: Detection, b: Detection) -> float:
    """Intersection over union of two boxes."""
    ix = max(0.0, min(a.x + a.w, b.x + b.w) - max(a.x, b.x))
    iy = max(0.0, min(a.y + a.h, b.y + b.h) - max(a.y, b.y))
    inter = ix * iy
    union = a.w * a.h + b.w * b.h - inter
    return inter / union if union > 0 else 0.0


def check_image(image: np.ndarray) -> np.ndarray:
    """Accept ``(H, W, 3)`` uint8 BGR (a grey image is expanded)."""
    if image.ndim == 2:
        import cv2

        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {image.shape} {image.dtype}")
    return image
