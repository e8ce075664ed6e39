"""Visual servoing of the head pan toward a detected target (the paper's loop, section 2.4).

For each camera frame: detect the target, take its bearing from the image
centre (``pixel_to_aoi``: degrees, + = left, the same sense as the head pan),
and -- once the detection is available after ``latency_s`` -- set the pan
set-point to ``pan_at_capture + bearing`` unless the bearing is inside the
deadband.  The head follows the set-point with a proportional velocity
command limited in velocity and acceleration (``step``).

The servo never sees true positions: only detections of camera frames.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vbcli.geometry import KINECT_RGB, CameraIntrinsics, pixel_to_aoi


class DetectionLike(Protocol):
    @property
    def center(self) -> tuple[float, float]: ...

    @property
    def score(self) -> float: ...


Detector = Callable[[np.ndarray], Sequence[DetectionLike]]


@dataclass(frozen=True)
class ServoParams:
    latency_s: float = 0.10  # detector round trip (the paper's GPU server; docs/simulation.md)
    deadband_deg: float = 1.0  # "if the target is not centred"
    kp_per_s: float = 6.0  # velocity command per rad of pan error (1/s)
    ki_per_s2: float = 0.0  # optional integral term (PI)
    vmax_rad_s: float = 1.0  # PR2 head pan velocity limit used here (rad/s)
    amax_rad_s2: float = 4.0  # acceleration limit (rad/s^2)
    pan_limit_rad: float = math.radians(160.0)  # PR2 head pan range is about +-168 deg
    min_score: float = 0.3


@dataclass
class ServoState:
    pan_rad: float = 0.0
    rate_rad_s: float = 0.0
    setpoint_rad: float = 0.0
    integral: float = 0.0
    detections: int = 0
    frames: int = 0


class HeadServo:
    """Closed-loop head pan controller fed with camera frames (simulated time in seconds)."""

    def __init__(self, detector: Detector, params: ServoParams | None = None,
                 intrinsics: CameraIntrinsics = KINECT_RGB) -> None:
        self.detector = detector
        self.params = params or ServoParams()
        self.intr = intrinsics
        self.state = ServoState()
        self._pending: deque[tuple[float, float | None, float]] = deque()  # (ready time, bearing, pan at capture)

    def bearing_deg(self, image_bgr: np.ndarray) -> float | None:
        """Bearing (deg, + = left) of the best detection in the frame, or None."""
        dets = [d for d in self.detector(image_bgr) if d.score >= self.params.min_score]
        if not dets:
            return None
        best = max(dets, key=lambda d: d.score)
        u, v = best.center
        return float(pixel_to_aoi(u, v, self.intr))

    def on_frame(self, t_s: float, image_bgr: np.ndarray) -> float | None:
        """Feed the frame captured at ``t_s``; its result is used from ``t_s + latency``."""
        bearing = self.bearing_deg(image_bgr)
        self.observe(t_s, bearing, self.state.pan_rad, self.params.latency_s)
        return bearing

    def observe(self, t_s: float, bearing_deg: float | None, pan_at_capture_rad: float, latency_s: float = 0.0) -> None:
        """A frame captured at ``t_s`` saw the target at ``bearing_deg`` (None: not seen) with the head at
        ``pan_at_capture_rad``; it is used from ``t_s + latency_s`` (a robot's frames come already late)."""
        self.state.frames += 1
        self._pending.append((t_s + latency_s, bearing_deg, pan_at_capture_rad))

    def update_setpoint(self, t_s: float) -> float:
        """Apply the observations available at ``t_s`` (deadband, pan limits); the pan set-point (rad)."""
        p = self.params
        st = self.state
        while self._pending and self._pending[0][0] <= t_s:
            _, bearing, pan_at_capture = self._pending.popleft()
            if bearing is None:
                continue
            st.detections += 1
            if abs(bearing) > p.deadband_deg:
                st.setpoint_rad = float(np.clip(pan_at_capture + math.radians(bearing), -p.pan_limit_rad,
                                                p.pan_limit_rad))
        return st.setpoint_rad

    def step(self, t_s: float, dt_s: float) -> ServoState:
        """Advance the head by ``dt_s`` at time ``t_s`` (apply detections that became available)."""
        p = self.params
        st = self.state
        self.update_setpoint(t_s)
        err = st.setpoint_rad - st.pan_rad
        st.integral += err * dt_s
        want = p.kp_per_s * err + p.ki_per_s2 * st.integral
        want = max(-p.vmax_rad_s, min(p.vmax_rad_s, want))
        # stop in time: never faster than the braking distance allows
        brake = math.sqrt(2 * p.amax_rad_s2 * abs(err))
        want = max(-brake, min(brake, want))
        dv = max(-p.amax_rad_s2 * dt_s, min(p.amax_rad_s2 * dt_s, want - st.rate_rad_s))
        st.rate_rad_s += dv
        st.pan_rad += st.rate_rad_s * dt_s
        return st
