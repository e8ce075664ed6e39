"""A bearing tracker: choose the target among detections, filter its AOI.

State ``(aoi_deg, rate_deg_s)`` under a constant-velocity model with white
acceleration noise (a Kalman filter).  Each frame:

* predict to the frame's time;
* choose the detection that is both likely and near the prediction: the
  smallest ``d^2 / 2 - ln(score)`` among detections whose normalised
  innovation ``d^2`` passes the gate (any detection above ``init_score``
  starts a track when there is none);
* update with it (``tracked``), or else coast on the prediction with its
  growing variance (``coasting``) until ``lost_after_s`` without a
  detection (``lost``: AOI NaN, the track is dropped and re-acquired).

Confidence (0..1) per sample: the detection score on a tracked frame
(scaled down while the track is young), decaying linearly to 0 over the
coasting time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class TrackerConfig:
    measurement_std_deg: float = 0.2  # detector noise on the bearing
    accel_std_deg_s2: float = 1000.0  # target angular acceleration (process noise)
    init_std_rate_deg_s: float = 30.0  # prior uncertainty of the rate on a new track
    gate_sigma: float = 4.0  # accept detections within this many innovation sigmas
    gate_min_deg: float = 2.0  # ... but never a gate narrower than this
    init_score: float = 0.4  # a detection must score this to start a track
    lost_after_s: float = 1.0  # coasting longer than this -> lost
    reacquire_after_s: float = 0.25  # detections outside the gate this long -> restart on them
    mature_hits: int = 3  # confidence is scaled by hits / mature_hits while younger


@dataclass(frozen=True)
class Sample:
    stamp_ns: int
    aoi_deg: float  # NaN when lost
    std_deg: float  # NaN when lost
    confidence: float
    state: str  # tracked | coasting | lost
    chosen: int  # index of the detection used, -1 for none


class BearingTracker:
    """Feed ``step(stamp_ns, aois_deg, scores)`` frame by frame, in time order."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self._x: np.ndarray | None = None
        self._p = np.zeros((2, 2))
        self._t_ns = 0
        self._last_hit_ns = 0
        self._last_conf = 0.0
        self._hits = 0
        self._outside_since: int | None = None
        self._track = 0
        self._f = np.eye(2)
        self._pred: tuple[np.ndarray, np.ndarray] = (np.zeros(2), np.zeros((2, 2)))
        #: per step: (track number, F, predicted x, P, filtered x, P), None when lost
        self.history: list[Step | None] = []

    def _predict(self, stamp_ns: int) -> None:
        assert self._x is not None
        dt = max(0.0, (stamp_ns - self._t_ns) * 1e-9)
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = self.config.accel_std_deg_s2**2 * np.array(
            [[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]
        )
        self._x = f @ self._x
        self._p = f @ self._p @ f.T + q
        self._t_ns = stamp_ns
        self._f = f
        self._pred = (self._x.copy(), self._p.copy())

    def _start(self, stamp_ns: int, aoi: float, score: float) -> None:
        c = self.config
        self._x = np.array([aoi, 0.0])
        self._p = np.diag([c.measurement_std_deg**2, c.init_std_rate_deg_s**2])
        self._track += 1
        self._f = np.eye(2)
        self._pred = (self._x.copy(), self._p.copy())
        self._t_ns = self._last_hit_ns = stamp_ns
        self._hits = 1
        self._outside_since = None
        self._last_conf = score / c.mature_hits

    def step(
        self, stamp_ns: int, aois_deg: Sequence[float] | np.ndarray, scores: Sequence[float] | np.ndarray
    ) -> Sample:
        sample = self._step(stamp_ns, aois_deg, scores)
        if sample.state == "lost" or self._x is None:
            self.history.append(None)
        else:
            self.history.append((self._track, self._f, *self._pred, self._x.copy(), self._p.copy()))
        return sample

    def _step(
        self, stamp_ns: int, aois_deg: Sequence[float] | np.ndarray, scores: Sequence[float] | np.ndarray
    ) -> Sample:
        c = self.config
        aois = np.asarray(aois_deg, dtype=float)
        sc = np.clip(np.asarray(scores, dtype=float), 1e-6, 1.0)
        valid = np.isfinite(aois)
        if self._x is None:
            ok = np.flatnonzero(valid & (sc >= c.init_score))
            if ok.size == 0:
                return Sample(stamp_ns, math.nan, math.nan, 0.0, "lost", -1)
            best = int(ok[np.argmax(sc[ok])])
            self._start(stamp_ns, float(aois[best]), float(sc[best]))
            return self._sample(stamp_ns, "tracked", best)
        self._predict(stamp_ns)
        r = c.measurement_std_deg**2
        s = self._p[0, 0] + r
        d2 = (aois - self._x[0]) ** 2 / s
        gate = max(c.gate_sigma**2, c.gate_min_deg**2 / s)
        inside = np.flatnonzero(valid & (d2 <= gate))
        if inside.size:
            cost = d2[inside] / 2 - np.log(sc[inside])
            best = int(inside[np.argmin(cost)])
            k = self._p[:, 0] / s
            self._x = self._x + k * (aois[best] - self._x[0])
            self._p = self._p - np.outer(k, self._p[0, :])
            self._hits += 1
            self._last_hit_ns = stamp_ns
            self._outside_since = None
            self._last_conf = float(sc[best]) * min(1.0, self._hits / c.mature_hits)
            return self._sample(stamp_ns, "tracked", best)
        strong = np.flatnonzero(valid & (sc >= c.init_score))
        if strong.size:
            if self._outside_since is None:
                self._outside_since = stamp_ns
            elif (stamp_ns - self._outside_since) * 1e-9 >= c.reacquire_after_s:
                best = int(strong[np.argmax(sc[strong])])
                self._start(stamp_ns, float(aois[best]), float(sc[best]))
                return self._sample(stamp_ns, "tracked", best)
        else:
            self._outside_since = None
        since = (stamp_ns - self._last_hit_ns) * 1e-9
        if since > c.lost_after_s:
            self._x = None
            return Sample(stamp_ns, math.nan, math.nan, 0.0, "lost", -1)
        return self._sample(stamp_ns, "coasting", -1, decay=1.0 - since / c.lost_after_s)

    def _sample(self, stamp_ns: int, state: str, chosen: int, decay: float = 1.0) -> Sample:
        assert self._x is not None
        return Sample(
            stamp_ns, float(self._x[0]), float(math.sqrt(self._p[0, 0])),
            float(np.clip(self._last_conf * decay, 0.0, 1.0)), state, chosen,
        )


Step = tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def rts_smooth(samples: list[Sample], history: Sequence[Step | None]) -> list[Sample]:
    """Rauch-Tung-Striebel smoothing of each track: the estimate given past *and* future frames.

    ``history[i]``: (track number, F, predicted x, P, filtered x, P) of step
    ``i`` (None when lost).  Offline use only (it removes the filter's lag);
    states and confidences are kept.
    """
    out = list(samples)
    later: Step | None = None
    x_s = p_s = np.zeros(0)
    for i in range(len(history) - 1, -1, -1):
        step = history[i]
        if step is None:
            later = None
            continue
        track, _, _, _, x_f, p_f = step
        if later is None or later[0] != track:
            x_s, p_s = x_f, p_f  # the last step of a track: smoothed = filtered
        else:
            _, f_next, xp_next, pp_next, _, _ = later
            gain = p_f @ f_next.T @ np.linalg.inv(pp_next)
            x_s = x_f + gain @ (x_s - xp_next)
            p_s = p_f + gain @ (p_s - pp_next) @ gain.T
            out[i] = replace(out[i], aoi_deg=float(x_s[0]), std_deg=float(math.sqrt(max(p_s[0, 0], 0.0))))
        later = step
    return out


def track_bearings(
    stamps_ns: Sequence[int] | np.ndarray,
    candidates: Sequence[tuple[Sequence[float] | np.ndarray, Sequence[float] | np.ndarray]],
    config: TrackerConfig | None = None,
    smooth: bool = False,
) -> list[Sample]:
    """Run the tracker over frames: ``candidates[i] = (aois_deg, scores)`` of frame ``i``.

    ``smooth``: follow the causal filter with an RTS smoother (offline; no lag).
    """
    tracker = BearingTracker(config)
    samples = [tracker.step(int(t), a, s) for t, (a, s) in zip(stamps_ns, candidates, strict=True)]
    return rts_smooth(samples, tracker.history) if smooth else samples
