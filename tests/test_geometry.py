from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vbcli.errors import GeometryError
from vbcli.geometry import (
    KINECT,
    KINECT_RGB,
    CameraMount,
    aoi_to_pixel_u,
    load_geometry,
    pixel_to_aoi,
    planar_delays,
    robot_azimuth_deg,
)


def test_kinect_end_mics_are_10_5_samples_apart_at_90_deg() -> None:
    d = planar_delays(KINECT, 90.0) * 16000
    assert d[0] - d[3] == pytest.approx(0.226 / 343 * 16000)
    assert 10.4 < d[0] - d[3] < 10.6


def test_planar_delays_match_distances_to_a_far_source() -> None:
    # A source far away at AOI +30 deg (left of the MRA = toward -x): nearer mics hear it first.
    theta = np.deg2rad(30.0)
    src = 1e5 * np.array([-np.sin(theta), np.cos(theta), 0.0])
    dist = np.linalg.norm(KINECT.positions - src, axis=1)
    expected = (dist - dist[KINECT.reference]) / 343.0
    assert np.allclose(planar_delays(KINECT, 30.0), expected, atol=1e-8)
    # ch4 (x = -0.113) is nearest to a source on the left: it leads.
    assert planar_delays(KINECT, 30.0)[3] < 0


def test_planar_delays_vectorised_over_time() -> None:
    aoi = np.array([-20.0, 0.0, 20.0])
    d = planar_delays(KINECT, aoi)
    assert d.shape == (3, 4)
    assert np.allclose(d[1], 0.0)
    assert np.allclose(d[0], -d[2])


def test_target_left_of_image_centre_has_positive_aoi() -> None:
    assert pixel_to_aoi(KINECT_RGB.cx - 100, KINECT_RGB.cy, KINECT_RGB) > 0
    assert pixel_to_aoi(KINECT_RGB.cx + 100, KINECT_RGB.cy, KINECT_RGB) == pytest.approx(
        -np.degrees(np.arctan(100 / 525))
    )
    assert aoi_to_pixel_u(pixel_to_aoi(400.0, 239.5, KINECT_RGB), KINECT_RGB) == pytest.approx(400.0)


def test_camera_yaw_adds_to_aoi() -> None:
    mount = CameraMount(yaw_deg=10.0)
    assert pixel_to_aoi(KINECT_RGB.cx, KINECT_RGB.cy, KINECT_RGB, mount) == pytest.approx(10.0)


def test_robot_azimuth_adds_head_pan() -> None:
    assert robot_azimuth_deg(5.0, np.deg2rad(20.0)) == pytest.approx(25.0)


def test_geometry_file_and_channel_order(tmp_path: Path) -> None:
    path = tmp_path / "g.json"
    path.write_text(json.dumps({"name": "pair", "mics_m": [[0.05, 0], [-0.05, 0]]}))
    geo = load_geometry(path)
    assert geo.n_mics == 2 and geo.channel_names == ("ch1", "ch2") and geo.mics_m[1] == (-0.05, 0.0, 0.0)
    flipped = KINECT.reordered([3, 2, 1, 0])
    assert flipped.mics_m[0] == KINECT.mics_m[3] and flipped.reference == 3
    assert np.allclose(planar_delays(flipped, 40.0)[::-1], planar_delays(KINECT, 40.0))


def test_bad_geometry_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(GeometryError, match="neither a preset nor an existing file"):
        load_geometry("kinekt")
    path = tmp_path / "g.json"
    path.write_text(json.dumps({"mics_m": [[1, 2, 3, 4]]}))
    with pytest.raises(GeometryError, match="not a valid array geometry"):
        load_geometry(path)
    with pytest.raises(GeometryError, match="permutation"):
        KINECT.reordered([0, 0, 1, 2])
