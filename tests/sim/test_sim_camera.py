from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from vbcli.geometry import KINECT_RGB, aoi_to_pixel_u
from vbcli.sim.camera import CameraRenderer, project
from vbcli.sim.scene import Scene, aoi_of, array_pose


def _frame(scene: Scene, dx: float, pan: float) -> tuple[np.ndarray, np.ndarray]:
    renderer = CameraRenderer(scene)
    centre, yaw = array_pose(scene, dx, pan)
    img = renderer.render(centre, float(yaw), 0.0, 0, np.random.default_rng(0))
    img = cv2.imdecode(np.frombuffer(renderer.encode(img), np.uint8), cv2.IMREAD_COLOR)
    uv = project(np.array([scene.sign_centre_xyz]), centre, float(yaw))[0]
    return img, uv


@pytest.mark.parametrize(("dx", "pan_deg"), [(0.0, 0.0), (0.8, 0.0), (-0.9, -10.0)])
def test_sign_is_drawn_where_it_projects(dx: float, pan_deg: float) -> None:
    scene = Scene()
    img, (u, v, z) = _frame(scene, dx, math.radians(pan_deg))
    b, g, r = (img[..., k].astype(int) for k in range(3))
    red = (r > 140) & (g < 70) & (b < 90)
    ys, xs = np.nonzero(red)
    assert len(xs) > 500
    # the red face with white STOP letters: its pixel centroid sits at the projected sign centre
    assert np.mean(xs) == pytest.approx(u, abs=3.0) and np.mean(ys) == pytest.approx(v, abs=4.0)
    # a horizontal-plane target's column follows the AOI (pinhole, aligned mount)
    aoi = float(aoi_of(scene, scene.sign_centre_xyz, dx, math.radians(pan_deg)))
    assert u == pytest.approx(float(aoi_to_pixel_u(aoi, KINECT_RGB)), abs=0.5)
    # the red face (92 % of the 0.30 m across flats, inside the white rim) at depth z, the sign's plane
    # turned by the pan against the image plane
    assert np.ptp(xs) == pytest.approx(525 * 0.30 * 0.92 * math.cos(math.radians(pan_deg)) / z, rel=0.07)


def test_aruco_marker_is_detectable() -> None:
    scene = replace(Scene(), target_marker="aruco")
    img, (u, v, _) = _frame(scene, 0.5, 0.0)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(img)
    assert ids is not None and list(ids.ravel()) == [0]
    cu, cv = corners[0][0].mean(axis=0)
    assert cu == pytest.approx(u, abs=2.0) and cv == pytest.approx(v, abs=2.0)


def test_in_view() -> None:
    scene = Scene()
    renderer = CameraRenderer(scene)
    c, yaw = array_pose(scene, 0.0, 0.0)
    assert renderer.in_view(c, float(yaw))
    c, yaw = array_pose(scene, 0.0, math.radians(90))
    assert not renderer.in_view(c, float(yaw))
