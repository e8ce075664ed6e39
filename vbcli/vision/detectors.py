"""The detector registry: ``DETECTORS[name](**options) -> Detector``.

A detector is a callable ``detector(image_bgr) -> list[Detection]`` taking
an ``(H, W, 3)`` uint8 BGR image and returning detections sorted by score,
best first.  Factories take keyword options only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from vbcli.vision.aruco import ArucoDetector
from vbcli.vision.detection import Detection, Detector
from vbcli.vision.sign import SignDetector

DETECTORS: dict[str, Callable[..., Detector]] = {
    "sign": SignDetector,
    "aruco": ArucoDetector,
}


def make_detector(name: str, **options: Any) -> Detector:
    """Build detector ``name`` with ``options`` (a ``KeyError`` for an unknown name)."""
    return DETECTORS[name](**options)


__all__ = ["DETECTORS", "Detection", "Detector", "SignDetector", "make_detector"]
