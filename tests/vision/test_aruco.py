"""ArUco markers rendered at known pixels."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vision import testframes as tf
from vbcli.errors import UsageError
from vbcli.vision.aruco import ArucoDetector, marker_center
from vbcli.vision.detectors import DETECTORS


def test_marker_center_is_the_diagonal_intersection():
    quad = np.array([[0, 0], [10, 0], [12, 8], [-2, 8]], float)  # a trapezoid
    u, v = marker_center(quad)
    # diagonals (0,0)-(12,8) and (10,0)-(-2,8) cross at x = 5
    assert u == pytest.approx(5.0) and v == pytest.approx(5.0 * 8 / 12)


def test_finds_the_requested_marker_among_others():
    rng = np.random.default_rng(2)
    img = tf.background(rng)
    tf.draw_marker(img, 200.3, 240.6, 60, marker_id=3)
    tf.draw_marker(img, 450.2, 200.1, 50, marker_id=7)
    found = DETECTORS["aruco"](marker_id=7)(img)
    assert len(found) == 1 and found[0].label == "aruco:7"
    assert np.hypot(found[0].center[0] - 450.2, found[0].center[1] - 200.1) < 0.5
    both = ArucoDetector()(img)
    assert sorted(d.label for d in both) == ["aruco:3", "aruco:7"]


@pytest.mark.parametrize("degrade", ["clean", "jpeg", "noise", "blur"])
def test_centre_error_over_sizes(degrade):
    rng = np.random.default_rng(4)
    det = ArucoDetector(marker_id=7)
    errors = []
    for size in (20, 40, 80, 150):
        cx, cy = rng.uniform(size, 640 - size), rng.uniform(size, 480 - size)
        img = tf.background(rng)
        tf.draw_marker(img, cx, cy, size)
        img = {"clean": lambda x: x, "jpeg": lambda x: tf.jpeg(x, 50),
               "noise": lambda x: tf.noise(x, rng, 8.0), "blur": lambda x: tf.motion_blur(x, 3)}[degrade](img)
        found = det(img)
        assert found, f"{size} px marker missed ({degrade})"
        errors.append(np.hypot(found[0].center[0] - cx, found[0].center[1] - cy))
    assert max(errors) < 1.0  # px


def test_unknown_dictionary_lists_valid_ones():
    with pytest.raises(UsageError, match="DICT_4X4_50"):
        ArucoDetector(dictionary="DICT_NOPE")
