"""ArUco / AprilTag fiducial markers through ``cv2.aruco``."""

from __future__ import annotations

import cv2
import numpy as np

from vbcli.errors import UsageError
from vbcli.vision.detection import Detection, check_image, sort_by_score

DICTIONARIES = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


def marker_center(corners: np.ndarray) -> tuple[float, float]:
    """Intersection of the diagonals of a quad ``(4, 2)``: the marker's centre under perspective."""
    p0, p1, p2, p3 = (np.asarray(c, dtype=float) for c in corners)
    d1, d2 = p2 - p0, p3 - p1
    denom = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(denom) < 1e-9:
        c = np.mean(corners, axis=0)
        return float(c[0]), float(c[1])
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / denom
    c = p0 + t * d1
    return float(c[0]), float(c[1])


class ArucoDetector:
    """Markers of ``dictionary`` (default ``DICT_4X4_50``); ``marker_id`` keeps only that one.

    Score: 1 for a decoded marker, lowered for markers under ~12 px whose
    corners are less certain.
    """

    def __init__(self, marker_id: int | None = None, dictionary: str | None = None,
                 min_score: float = 0.0) -> None:
        name = dictionary or "DICT_4X4_50"
        if name not in DICTIONARIES:
            raise UsageError(
                f"unknown ArUco dictionary {name!r}",
                hint="use one of " + ", ".join(DICTIONARIES),
            )
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)), params)
        self.marker_id = marker_id
        self.min_score = float(min_score)
        self.dictionary = name

    def __call__(self, image: np.ndarray) -> list[Detection]:
        grey = cv2.cvtColor(check_image(image), cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(grey)
        out = []
        if ids is None:
            return out
        for quad, mid in zip(corners, ids.ravel(), strict=True):
            if self.marker_id is not None and int(mid) != self.marker_id:
                continue
            q = quad.reshape(4, 2).astype(float)
            x0, y0 = q.min(axis=0)
            x1, y1 = q.max(axis=0)
            side = float(np.mean(np.linalg.norm(q - np.roll(q, 1, axis=0), axis=1)))
            score = float(min(1.0, side / 12.0))
            if score < self.min_score:
                continue
            out.append(Detection(float(x0), float(y0), float(x1 - x0), float(y1 - y0), score,
                                 f"aruco:{int(mid)}", point=marker_center(q)))
        return sort_by_score(out)
