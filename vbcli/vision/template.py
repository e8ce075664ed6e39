"""The paper's "personalised template": any image of the target, found by local
features (ORB or SIFT) and a RANSAC homography, so scale, rotation and
perspective do not matter.

The AOI point is the template's centre mapped through the homography (not
the box centre, which perspective moves).  Score: inlier share times a
saturation on the inlier count.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vbcli.errors import DetectorError, UsageError
from vbcli.vision.detection import Detection, check_image

FEATURES = ("orb", "sift")  # AKAZE left the main OpenCV modules in 5.x


class TemplateDetector:
    def __init__(self, template: str | None = None, features: str = "orb", min_score: float = 0.2,
                 min_inliers: int = 10, ratio: float = 0.8, max_features: int = 1500) -> None:
        if template is None:
            raise UsageError("the template detector needs --template IMAGE")
        if features not in FEATURES:
            raise UsageError(f"unknown feature type {features!r}", hint=f"use one of {', '.join(FEATURES)}")
        image = cv2.imread(str(template), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DetectorError(f"{template}: not a readable image", hint="give a PNG or JPEG of the target")
        self._extractor: Any = (
            cv2.ORB.create(nfeatures=max_features) if features == "orb" else cv2.SIFT.create(nfeatures=max_features)
        )
        self.template_shape = image.shape
        self._kp: Any
        self._desc: Any
        self._kp, self._desc = self._extractor.detectAndCompute(image, None)
        if self._desc is None or len(self._kp) < min_inliers:
            raise DetectorError(
                f"{template}: only {0 if self._desc is None else len(self._kp)} {features.upper()} features",
                hint="the template needs texture (edges, corners); use a sharper or larger image",
            )
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING if features == "orb" else cv2.NORM_L2)
        self.min_score = float(min_score)
        self.min_inliers = int(min_inliers)
        self.ratio = float(ratio)
        self.label = Path(template).stem

    def __call__(self, image: np.ndarray) -> list[Detection]:
        grey = cv2.cvtColor(check_image(image), cv2.COLOR_BGR2GRAY)
        kp, desc = self._extractor.detectAndCompute(grey, None)
        if desc is None or len(kp) < self.min_inliers:
            return []
        pairs = self._matcher.knnMatch(self._desc, desc, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
        if len(good) < self.min_inliers:
            return []
        src = np.array([self._kp[m.queryIdx].pt for m in good], np.float32).reshape(-1, 1, 2)
        dst = np.array([kp[m.trainIdx].pt for m in good], np.float32).reshape(-1, 1, 2)
        hom, inl = cv2.findHomography(src, dst, cv2.RANSAC, 4.0)
        if hom is None or inl is None:
            return []
        inliers = int(inl.sum())
        if inliers < self.min_inliers or abs(np.linalg.det(hom[:2, :2])) < 1e-6:
            return []
        h, w = self.template_shape
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32).reshape(-1, 1, 2)
        quad = np.asarray(cv2.perspectiveTransform(corners, hom))
        quad = quad.reshape(4, 2)
        if not cv2.isContourConvex(quad.astype(np.float32)):
            return []
        centre = np.asarray(cv2.perspectiveTransform(np.array([[[w / 2, h / 2]]], np.float32), hom)).reshape(2)
        score = (inliers / len(good)) * min(1.0, inliers / (3 * self.min_inliers))
        if score < self.min_score:
            return []
        x0, y0 = quad.min(axis=0)
        x1, y1 = quad.max(axis=0)
        return [Detection(float(x0), float(y0), float(x1 - x0), float(y1 - y0), float(score), self.label,
                          point=(float(centre[0]), float(centre[1])))]
