from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from vbcli.geometry import KINECT_RGB, aoi_to_pixel_u
from vbcli.vision.servo import HeadServo, ServoParams


@dataclass
class Det:
    center: tuple[float, float]
    score: float = 0.9


class FakeWorld:
    """A target at a fixed azimuth; the 'detector' reads the bearing the current pan would see."""

    def __init__(self, azimuth_deg: float) -> None:
        self.azimuth = azimuth_deg
        self.pan = 0.0

    def detector(self, image: np.ndarray) -> list[Det]:
        bearing = self.azimuth - math.degrees(self.pan)
        if abs(bearing) > 31:
            return []
        return [Det((float(aoi_to_pixel_u(bearing, KINECT_RGB)), 200.0))]


def _run(world: FakeWorld, params: ServoParams, seconds: float, fps: float = 15.0, dt: float = 0.002) -> list[float]:
    servo = HeadServo(world.detector, params)
    img = np.zeros((480, 640, 3), np.uint8)
    pans, next_frame = [], 0.0
    for i in range(int(seconds / dt)):
        t = i * dt
        if t >= next_frame - 1e-12:
            servo.on_frame(t, img)
            next_frame += 1 / fps
        st = servo.step(t, dt)
        world.pan = st.pan_rad
        pans.append(st.pan_rad)
    return pans


def test_servo_centres_a_static_target_within_the_deadband() -> None:
    world = FakeWorld(20.0)
    pans = _run(world, ServoParams(), 3.0)
    assert abs(math.degrees(pans[-1]) - 20.0) <= 1.0 + 1e-6


def test_latency_delays_the_first_move() -> None:
    world = FakeWorld(20.0)
    pans = _run(world, ServoParams(latency_s=0.2), 0.5)
    assert pans[int(0.19 / 0.002)] == 0.0 and pans[int(0.3 / 0.002)] > 0.0


def test_velocity_and_acceleration_limits_hold() -> None:
    params = ServoParams(vmax_rad_s=0.5, amax_rad_s2=2.0)
    pans = np.array(_run(FakeWorld(28.0), params, 2.0))
    v = np.diff(pans) / 0.002
    assert np.max(np.abs(v)) <= 0.5 + 1e-9
    assert np.max(np.abs(np.diff(v) / 0.002)) <= 2.0 + 1e-6


def test_deadband_holds_the_head() -> None:
    pans = _run(FakeWorld(0.8), ServoParams(deadband_deg=1.0), 1.0)
    assert max(abs(p) for p in pans) == 0.0


def test_no_detection_no_motion() -> None:
    pans = _run(FakeWorld(60.0), ServoParams(), 1.0)  # outside the field of view
    assert max(abs(p) for p in pans) == 0.0


def test_bearing_sign_follows_the_aoi_convention() -> None:
    servo = HeadServo(lambda img: [Det((100.0, 239.5))])
    assert servo.bearing_deg(np.zeros((480, 640, 3), np.uint8)) == pytest.approx(
        math.degrees(math.atan((319.5 - 100.0) / 525.0)))
