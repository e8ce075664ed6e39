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
from vbcli.vision.face import FaceDetector
from vbcli.vision.sign import SignDetector
from vbcli.vision.template import TemplateDetector
from vbcli.vision.yolo import YoloDetector

DETECTORS: dict[str, Callable[..., Detector]] = {
    "sign": SignDetector,
    "aruco": ArucoDetector,
    "template": TemplateDetector,
    "face": FaceDetector,
    "yolo": YoloDetector,
}


def make_detector(name: str, **options: Any) -> Detector:
    """Build detector ``name`` with ``options`` (a ``KeyError`` for an unknown name)."""
    return DETECTORS[name](**options)


__all__ = ["DETECTORS", "Detection", "Detector", "SignDetector", "make_detector"]
