"""The testbed's target: a red regular octagon plate, found by colour and shape.

No model: red pixels (HSV) -> connected regions (and pairs of nearby regions,
for a sign split by a thin occluder) -> a regular octagon fitted to each
region's *support* in the octagon's eight side directions.

The fit is what makes the detector robust to partial occlusion: an occluder
or the image border can only push a side inward, never outward, so sides
whose support falls short of the fit are dropped (one contiguous run of at
most four) and the octagon is re-fitted to the rest.  The fitted octagon
gives the centre (its centroid, used for the AOI) and a box covering the
whole plate even when part of it is hidden.  A horizontal foreshortening
``s = width / height`` (sign seen at an angle) is fitted too.

Score (0..1): how much of the region lies inside the octagon (a square or a
blob sticking out fails), how much of the octagon is visible, for signs big
enough to tell whether the corners are sharp (a red disc fails), and the
white rim just outside or the white text inside (red clutter has neither).
Sides that the region touches on the image border are always taken as cut.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from vbcli.vision.detection import Detection, check_image, iou, sort_by_score

_T = math.tan(math.pi / 8)  # tan 22.5 deg
_R2 = 1.0 / math.sqrt(2.0)
#: outward side normals, image axes (x right, y down): 0, 45, ..., 315 deg
_NORMALS = np.array([[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(8)])
#: support of side k = M[k] @ (cx, cy, A, B); A = half-height across flats, B = A * s
_M = np.array(
    [
        [1, 0, 0, 1],
        [_R2, _R2, _R2, _T * _R2],
        [0, 1, 1, 0],
        [-_R2, _R2, _R2, _T * _R2],
        [-1, 0, 0, 1],
        [-_R2, -_R2, _R2, _T * _R2],
        [0, -1, 1, 0],
        [_R2, -_R2, _R2, _T * _R2],
    ]
)
_KERNEL = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
_PRIOR = np.array([0.0, 0.0, 1.0, -1.0])  # soft s = 1 (no foreshortening)
#: octagon vertices (unit half-height), between side k and side k+1
_VERTS = np.array(
    [
        [1.0, _T],
        [_T, 1.0],
        [-_T, 1.0],
        [-1.0, _T],
        [-1.0, -_T],
        [-_T, -1.0],
        [_T, -1.0],
        [1.0, -_T],
    ]
)


@dataclass(frozen=True)
class OctagonFit:
    cx: float
    cy: float
    half_h: float  # A: half the height across flats (px)
    half_w: float  # B: half the width across flats (px)
    occluded: tuple[int, ...]  # side indices judged hidden
    overshoot: float  # largest outward excess of the region over the octagon (px)

    def vertices(self, grow: float = 0.0) -> np.ndarray:
        """``(8, 2)`` vertex pixels, the octagon grown outward by ``grow`` px."""
        scale = np.array([self.half_w + grow, self.half_h + grow])
        return _VERTS * scale + np.array([self.cx, self.cy])


def _occlusion_patterns(max_hidden: int = 4) -> list[tuple[int, ...]]:
    """Every run of up to ``max_hidden`` consecutive sides (cyclic), and the empty run."""
    runs: list[tuple[int, ...]] = [()]
    for length in range(1, max_hidden + 1):
        runs += [tuple((start + i) % 8 for i in range(length)) for start in range(8)]
    return runs


_PATTERNS = _occlusion_patterns()


def _solvers(prior_weight: float) -> np.ndarray:
    """``(P, 4, 9)``: least-squares solution operators, one per occlusion pattern."""
    ops = []
    for hidden in _PATTERNS:
        keep = np.ones(9)
        keep[list(hidden)] = 0.0
        rows = np.vstack([_M, prior_weight * _PRIOR]) * keep[:, None]
        ops.append(np.linalg.pinv(rows))
    return np.array(ops)


_SOLVERS = {0.3: _solvers(0.3)}


def fit_octagon(points: np.ndarray, prior_weight: float = 0.3, cut: tuple[int, ...] = ()) -> OctagonFit | None:
    """Fit an upright regular octagon (with horizontal scale) to region points ``(N, 2)`` px.

    Occluders can only pull a side's support inward, so every contiguous run
    of up to four sides is tried as hidden; the pattern kept minimises the
    squared residual of the visible sides plus a cost per hidden side (a
    side is only called hidden when that pays for itself), among patterns
    whose octagon contains the region at the hidden sides.  Sides in ``cut``
    (known to be truncated, e.g. by the image border) are always hidden when
    some pattern allows it.  Returns None when the size comes out degenerate.
    """
    if prior_weight not in _SOLVERS:
        _SOLVERS[prior_weight] = _solvers(prior_weight)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    support = (pts @ _NORMALS.T).max(axis=0)
    rhs = np.concatenate([support, [0.0]])
    params = _SOLVERS[prior_weight] @ rhs  # (P, 4)
    resid = support[None, :] - params @ _M.T  # (P, 8): > 0 where the region pokes out
    half = np.maximum(params[:, 2], 1e-6)
    tol = np.maximum(1.0, 0.03 * half)  # an occluded side falls short by more than this
    sigma = np.maximum(0.5, 0.01 * half)  # support noise of a visible side
    hidden = np.zeros((len(_PATTERNS), 8), bool)
    for j, pattern in enumerate(_PATTERNS):
        hidden[j, list(pattern)] = True
    rss = np.where(hidden, 0.0, resid**2).sum(axis=1)
    cost = rss / sigma**2 + 2.0 * hidden.sum(axis=1)
    cost[np.any(hidden & (resid > tol[:, None]), axis=1)] = np.inf
    if cut:
        forced = np.all(hidden[:, list(cut)], axis=1)
        if np.any(forced & np.isfinite(cost)):
            cost[~forced] = np.inf
    best = int(np.argmin(cost))
    cx, cy, half_h, half_w = (float(v) for v in params[best])
    if half_h < 2.0 or half_w < 1.0 or not np.isfinite(cost[best]):
        return None
    overshoot = float(np.max(np.where(hidden[best], -np.inf, resid[best])))
    return OctagonFit(cx, cy, half_h, half_w, _PATTERNS[best], overshoot)


class SignDetector:
    """Red octagon detector; ``__call__(image_bgr) -> [Detection]`` best first.

    Options: ``min_size_px`` / ``max_size_px`` (height across flats),
    ``min_score``, the red thresholds ``hue_tol`` (OpenCV hue units, 0..180
    wraps), ``min_saturation``, ``min_value`` (0..255), ``max_squeeze``
    (narrowest accepted width/height, for a sign seen at an angle).
    """

    def __init__(
        self,
        min_size_px: float = 18.0,
        max_size_px: float = 2000.0,
        min_score: float = 0.3,
        hue_tol: int = 12,
        min_saturation: int = 90,
        min_value: int = 40,
        min_chroma: int = 40,
        max_squeeze: float = 0.45,
        max_candidates: int = 40,
    ) -> None:
        self.min_size = float(min_size_px)
        self.max_size = float(max_size_px)
        self.min_score = float(min_score)
        self.hue_tol = int(hue_tol)
        self.min_sat = int(min_saturation)
        self.min_val = int(min_value)
        self.min_chroma = int(min_chroma)
        self.max_squeeze = float(max_squeeze)
        self.max_candidates = int(max_candidates)
        self.label = "sign"

    # -- pixels
    def red_mask(self, image: np.ndarray) -> np.ndarray:
        """``(H, W)`` uint8 mask (255 = red) of a BGR image."""
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        low = cv2.inRange(hsv, (0, self.min_sat, self.min_val), (self.hue_tol, 255, 255))
        high = cv2.inRange(hsv, (180 - self.hue_tol, self.min_sat, self.min_val), (180, 255, 255))
        red = cv2.bitwise_or(low, high)
        b, g, r = cv2.split(image)
        chroma = cv2.subtract(r, cv2.max(g, b))  # dark noisy pixels have saturation, not chroma
        strong = cv2.compare(chroma, self.min_chroma, cv2.CMP_GE)  # type: ignore[call-overload]
        red = cv2.bitwise_and(red, strong)
        return np.asarray(cv2.morphologyEx(red, cv2.MORPH_OPEN, _KERNEL))  # speckles of sensor noise

    def __call__(self, image: np.ndarray) -> list[Detection]:
        image = check_image(image)
        mask = self.red_mask(image)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        min_area = 0.25 * (0.8 * self.min_size) ** 2
        regions = [c for c in contours if cv2.contourArea(c) >= min_area]
        regions.sort(key=cv2.contourArea, reverse=True)
        regions = regions[: self.max_candidates]
        groups: list[list[np.ndarray]] = [[c] for c in regions]
        boxes = [cv2.boundingRect(c) for c in regions]
        areas = [cv2.contourArea(c) for c in regions]  # descending
        for i in range(len(regions)):
            for j in range(i + 1, len(regions)):
                if _near(boxes[i], boxes[j]) and areas[j] >= 0.1 * areas[i]:
                    groups.append([regions[i], regions[j]])
        found = [d for g in groups if (d := self._judge(g, mask, image)) is not None]
        return _suppress(sort_by_score(found))

    # -- shape
    def _judge(self, group: list[np.ndarray], mask: np.ndarray, image: np.ndarray) -> Detection | None:
        shape = mask.shape
        points = np.vstack([c.reshape(-1, 2) for c in group])
        hull = cv2.convexHull(points).reshape(-1, 2)
        fit = fit_octagon(hull, cut=_border_sides(hull, mask.shape))
        if fit is None:
            return None
        height = 2 * fit.half_h
        squeeze = fit.half_w / fit.half_h
        if not (self.min_size <= height <= self.max_size and self.max_squeeze <= squeeze <= 1.25):
            return None
        if fit.overshoot > 1.5 + 0.12 * fit.half_h:
            return None
        # rasterise region and octagon in a common window
        verts = fit.vertices(grow=0.5)
        lo = np.floor(np.minimum(verts.min(axis=0), points.min(axis=0))).astype(int) - 2
        hi = np.ceil(np.maximum(verts.max(axis=0), points.max(axis=0))).astype(int) + 2
        size = (int(hi[1] - lo[1]), int(hi[0] - lo[0]))
        region = np.zeros(size, np.uint8)
        cv2.drawContours(region, [c - lo for c in group], -1, 1, thickness=cv2.FILLED)
        octo = np.zeros(size, np.uint8)
        cv2.fillPoly(octo, [np.round((verts - lo) * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
        # the part of the octagon that lies inside the image
        frame = np.zeros(size, np.uint8)
        fx0, fy0 = max(0, -lo[0]), max(0, -lo[1])
        fx1, fy1 = min(size[1], shape[1] - lo[0]), min(size[0], shape[0] - lo[1])
        frame[fy0:fy1, fx0:fx1] = 1
        n_region = int(region.sum())
        inside = int((region & octo).sum())
        n_octo = int(octo.sum())
        if n_region == 0 or n_octo == 0:
            return None
        precision = inside / n_region
        coverage = min(1.0, inside / n_octo)
        in_frame = int((octo & frame).sum()) / n_octo
        visible = min(1.0, coverage / max(in_frame, 1e-6))  # hidden by the border is not held against it
        p_term = float(np.clip((precision - 0.75) / 0.2, 0.0, 1.0))
        score = p_term * math.sqrt(max(0.0, 0.5 * visible + 0.5 * coverage))
        score *= self._corners(fit, hull.astype(float))
        score *= 0.4 + 0.6 * self._white(fit, region, lo, mask, image)
        if score < self.min_score:
            return None
        return Detection(
            x=fit.cx - fit.half_w,
            y=fit.cy - fit.half_h,
            w=2 * fit.half_w,
            h=2 * fit.half_h,
            score=float(min(1.0, score)),
            label=self.label,
        )

    def _white(self, fit: OctagonFit, region: np.ndarray, lo: np.ndarray, mask: np.ndarray,
               image: np.ndarray) -> float:
        """0..1: evidence of the white rim (a band just outside) and white text (holes inside)."""
        h, w = region.shape
        x0, y0 = int(lo[0]), int(lo[1])
        sx0, sy0 = max(0, x0), max(0, y0)
        sx1, sy1 = min(mask.shape[1], x0 + w), min(mask.shape[0], y0 + h)
        if sx1 <= sx0 or sy1 <= sy0:
            return 0.0
        reg = region[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0]
        red = mask[sy0:sy1, sx0:sx1] > 0
        pix = image[sy0:sy1, sx0:sx1]
        bright = pix.min(axis=2).astype(np.int16)
        face = pix[..., 2][red & (reg > 0)]
        if face.size == 0:
            return 0.0
        level = float(np.median(face))
        white = (bright >= 0.75 * level) & ~red
        holes = (reg > 0) & ~red
        text = min(1.0, float(holes.sum()) / max(1, int(reg.sum())) / 0.06)
        rim_width = max(1.5, 0.12 * fit.half_h)
        outer = np.zeros((sy1 - sy0, sx1 - sx0), np.uint8)
        verts = fit.vertices(grow=rim_width) - np.array([sx0, sy0])
        cv2.fillPoly(outer, [np.round(verts * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
        band = (outer > 0) & (reg == 0)
        rim = float(white[band].mean()) if band.any() else 0.0
        return max(text, rim)

    def _corners(self, fit: OctagonFit, hull: np.ndarray) -> float:
        """1 for sharp octagon corners, down to 0.2 for a disc (judged from 15 px half-height).

        The region's reach toward each visible vertex, in units of the
        half-height, is 1/cos(22.5 deg) = 1.082 for an octagon and 1 for its
        inscribed disc.
        """
        if fit.half_h < 15:
            return 1.0
        unit = (hull - np.array([fit.cx, fit.cy])) / np.array([fit.half_w, fit.half_h])
        visible = [k for k in range(8) if k not in fit.occluded and (k + 1) % 8 not in fit.occluded]
        if len(visible) < 3:
            return 1.0
        dirs = _VERTS[visible] / np.linalg.norm(_VERTS[visible], axis=1, keepdims=True)
        reach = (unit @ dirs.T).max(axis=0)
        sharp = float(np.mean((reach - 1.0) / (math.hypot(1.0, _T) - 1.0)))
        return float(np.clip(sharp, 0.2, 1.0))


def _border_sides(hull: np.ndarray, shape: tuple[int, ...]) -> tuple[int, ...]:
    """Sides whose support the region reaches on the image border (so the border cut them)."""
    pts = np.asarray(hull, dtype=float).reshape(-1, 2)
    h, w = shape[0], shape[1]
    best = pts[np.argmax(pts @ _NORMALS.T, axis=0)]  # (8, 2): the extreme point per side
    cut = []
    for k, (nx, ny) in enumerate(_NORMALS):
        x, y = best[k]
        if (nx < -0.1 and x <= 0.5) or (nx > 0.1 and x >= w - 1.5) or (ny < -0.1 and y <= 0.5) or (
            ny > 0.1 and y >= h - 1.5
        ):
            cut.append(k)
    return tuple(cut)


def _near(a: Sequence[int], b: Sequence[int]) -> bool:
    """Boxes ``(x, y, w, h)`` close enough to be two parts of one sign."""
    gap_x = max(a[0], b[0]) - min(a[0] + a[2], b[0] + b[2])
    gap_y = max(a[1], b[1]) - min(a[1] + a[3], b[1] + b[3])
    size = max(a[2], a[3], b[2], b[3])
    return max(gap_x, gap_y) <= 0.3 * size


def _suppress(detections: list[Detection], overlap: float = 0.3) -> list[Detection]:
    """Greedy NMS; also drops pieces lying inside a bigger octagon (islands inside letters)."""
    inner = [d for d in detections if any(_inside(d, o) and o.score >= 0.5 * d.score for o in detections)]
    kept: list[Detection] = []
    for det in detections:
        if det not in inner and all(iou(det, k) <= overlap for k in kept):
            kept.append(det)
    return kept


def _inside(a: Detection, b: Detection, share: float = 0.8) -> bool:
    """True when at least ``share`` of box ``a`` lies in the larger box ``b``."""
    if a.w * a.h >= 0.25 * b.w * b.h:
        return False
    ix = max(0.0, min(a.x + a.w, b.x + b.w) - max(a.x, b.x))
    iy = max(0.0, min(a.y + a.h, b.y + b.h) - max(a.y, b.y))
    return ix * iy >= share * a.w * a.h
