"""Faces, for tracking a human speaker: YuNet (ONNX, ``cv2.FaceDetectorYN``) or a Haar cascade.

``--model`` takes a YuNet ``.onnx`` (OpenCV zoo's face_detection_yunet) or a
cascade ``.xml``.  Without one, OpenCV's bundled frontal-face cascade is
used when the installed OpenCV can run cascades and ships it
(``cv2.data.haarcascades``) or the system has it (Debian's ``opencv-data``).
OpenCV 5 (opencv-python-headless 5.1) has neither the cascade classifier nor
the files: there the face detector needs a YuNet model.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from vbcli.errors import DetectorError
from vbcli.vision.detection import Detection, check_image, sort_by_score

CASCADE = "haarcascade_frontalface_default.xml"
HAS_CASCADES = hasattr(cv2, "CascadeClassifier")


def bundled_cascade() -> Path | None:
    """The frontal-face Haar cascade shipped with OpenCV or the system, if any."""
    places = [getattr(getattr(cv2, "data", None), "haarcascades", "")]
    places += ["/usr/share/opencv4/haarcascades", "/usr/share/opencv/haarcascades",
               "/usr/local/share/opencv4/haarcascades"]
    for place in places:
        if place and (Path(place) / CASCADE).is_file():
            return Path(place) / CASCADE
    return None


class FaceDetector:
    def __init__(self, model: str | None = None, min_score: float = 0.6) -> None:
        self.min_score = float(min_score)
        self._yunet = None
        self._cascade = None
        path = Path(model) if model else (bundled_cascade() if HAS_CASCADES else None)
        if path is None:
            why = "has no Haar cascade classifier (OpenCV 5 removed it)" if not HAS_CASCADES else (
                "ships no Haar cascades and none was found on the system")
            raise DetectorError(
                f"no face model: this OpenCV ({cv2.__version__}) {why}",
                hint="pass --model face_detection_yunet_2023mar.onnx (the YuNet model of the OpenCV zoo)"
                + ("" if not HAS_CASCADES else ", a Haar cascade .xml, or install opencv-data"),
            )
        if not path.is_file():
            raise DetectorError(f"{path}: face model not found")
        if path.suffix.lower() == ".onnx":
            try:
                self._yunet = cv2.FaceDetectorYN.create(str(path), "", (320, 320), self.min_score, 0.3, 50)
            except cv2.error as exc:
                raise DetectorError(f"{path}: OpenCV cannot load this YuNet model: {str(exc).strip().splitlines()[-1]}") from exc
        elif not HAS_CASCADES:
            raise DetectorError(
                f"{path}: OpenCV {cv2.__version__} cannot run Haar/LBP cascades (removed in OpenCV 5)",
                hint="use a YuNet ONNX face model (face_detection_yunet_2023mar.onnx from the OpenCV zoo)",
            )
        else:
            cascade = cv2.CascadeClassifier(os.fspath(path))  # type: ignore[attr-defined]
            if cascade.empty():
                raise DetectorError(f"{path}: not a Haar/LBP cascade OpenCV can read")
            self._cascade = cascade

    def __call__(self, image: np.ndarray) -> list[Detection]:
        image = check_image(image)
        out: list[Detection] = []
        if self._yunet is not None:
            self._yunet.setInputSize((image.shape[1], image.shape[0]))
            _, faces = self._yunet.detect(image)
            for f in [] if faces is None else faces:
                if float(f[-1]) >= self.min_score:
                    out.append(Detection(float(f[0]), float(f[1]), float(f[2]), float(f[3]), float(f[-1]), "face"))
            return sort_by_score(out)
        assert self._cascade is not None
        grey = cv2.equalizeHist(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        boxes, _, weights = self._cascade.detectMultiScale3(grey, 1.1, 4, minSize=(20, 20), outputRejectLevels=True)
        for (x, y, w, h), wt in zip(boxes, np.ravel(weights), strict=False):
            score = 1.0 / (1.0 + math.exp(-float(wt)))  # the cascade's last-stage margin -> 0..1
            if score >= self.min_score:
                out.append(Detection(float(x), float(y), float(w), float(h), score, "face"))
        return sort_by_score(out)
