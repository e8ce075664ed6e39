from __future__ import annotations

import math

import numpy as np
import pytest

from vbcli.geometry import KINECT, planar_delays
from vbcli.sim.scene import (
    PAPER_MEAN_ABS_AOI_DEG,
    Motion,
    Scene,
    aoi_of,
    array_pose,
    mean_abs_aoi_deg,
    mic_positions,
    span_for_mean_aoi,
)


def test_span_gives_the_paper_mean_aoi() -> None:
    motion = Motion()
    span = span_for_mean_aoi(PAPER_MEAN_ABS_AOI_DEG["NST"], 2.0, motion)
    assert mean_abs_aoi_deg(span, 2.0, motion) == pytest.approx(15.7, abs=1e-3)
    # constant speed at vmax would need a smaller span: dwell-free trapezoid spends longer near the ends
    uniform = np.linspace(-1, 1, 100001)
    assert np.mean(np.degrees(np.arctan(np.abs(uniform) * span / 2 / 2.0))) < 15.7
    assert 1.5 < span < 2.5


def test_trapezoid_respects_limits_and_ends() -> None:
    motion = Motion()
    span = 2.0
    t = np.arange(0, 3 * motion.leg_s(span), 0.001)
    x, v = motion.offset(t, span)
    assert x[0] == pytest.approx(-1.0) and v[0] == pytest.approx(0.0)
    assert np.max(np.abs(v)) == pytest.approx(0.45, abs=1e-9)
    assert np.max(np.abs(np.diff(v) / 0.001)) <= 0.5 + 1e-6
    assert x.min() >= -1.0 - 1e-9 and x.max() <= 1.0 + 1e-9
    # position is the integral of the velocity
    assert np.allclose(np.cumsum(v) * 0.001 + x[0], x, atol=2e-3)
    i = int(round(motion.leg_s(span) / 0.001))
    assert x[i] == pytest.approx(1.0, abs=1e-6)


def test_aoi_sign_convention() -> None:
    scene = Scene()
    # robot to the left (-x) of the target: the target is to its right: negative AOI
    assert aoi_of(scene, scene.target_xyz, -0.5, 0.0) < 0
    assert aoi_of(scene, scene.target_xyz, 0.5, 0.0) == pytest.approx(math.degrees(math.atan2(0.5, 2.0)))
    # turning the head left by the AOI centres the target (pan axis offset is small)
    a = float(aoi_of(scene, scene.target_xyz, 0.5, 0.0))
    assert abs(float(aoi_of(scene, scene.target_xyz, 0.5, math.radians(a)))) < 1.0


def test_mic_positions_follow_the_array_frame() -> None:
    scene = Scene()
    mics = mic_positions(scene, KINECT.positions, 0.0, 0.0)
    centre, yaw = array_pose(scene, 0.0, 0.0)
    assert yaw == pytest.approx(math.pi / 2)
    # ch1 (x = +0.113, image right) is at +x of the room when facing +y
    assert mics[0, 0] - centre[0] == pytest.approx(0.113)
    # far-field delays from a far source at AOI +30 deg match planar_delays
    d = np.array([-math.sin(math.radians(30)), math.cos(math.radians(30)), 0.0])
    far = centre + 1e4 * np.array([d[0], d[1], 0.0])
    tau = (np.linalg.norm(mics - far, axis=1) - np.linalg.norm(mics[0] - far)) / 343.0
    assert np.allclose(tau, planar_delays(KINECT, 30.0), atol=1e-8)
