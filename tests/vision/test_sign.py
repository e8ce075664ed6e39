"""The sign detector on rendered frames with the target at known pixels."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from tests.vision import testframes as tf
from vbcli.vision.detection import Detection
from vbcli.vision.detectors import DETECTORS
from vbcli.vision.sign import fit_octagon


def _frame(rng, size, cx, cy, squeeze=1.0):
    img = tf.background(rng)
    tf.draw_sign(img, cx, cy, size, squeeze=squeeze)
    return img


def _centre_error(det, cx, cy):
    found = det
    assert found, "sign not detected"
    u, v = found[0].center
    return float(np.hypot(u - cx, v - cy))


def test_detection_center_is_box_centre_or_point():
    d = Detection(10, 20, 30, 40, 0.9, "x")
    assert d.center == (25.0, 40.0)
    assert Detection(10, 20, 30, 40, 0.9, "x", point=(11.0, 12.0)).center == (11.0, 12.0)


def test_octagon_fit_recovers_exact_polygon_and_occluded_side():
    fit = fit_octagon(tf.octagon_vertices(100.3, 50.7, 60.0))
    assert fit is not None and fit.occluded == ()
    assert (fit.cx, fit.cy, fit.half_h, fit.half_w) == pytest.approx((100.3, 50.7, 30.0, 30.0), abs=1e-9)
    verts = tf.octagon_vertices(100.3, 50.7, 60.0, squeeze=0.9)  # seen at 26 deg
    fit = fit_octagon(verts)
    assert fit is not None
    assert fit.cx == pytest.approx(100.3, abs=1e-9) and fit.cy == pytest.approx(50.7, abs=1e-9)
    assert fit.half_w / fit.half_h == pytest.approx(0.9, abs=0.01)  # the soft prior pulls toward 1
    verts = tf.octagon_vertices(100.3, 50.7, 60.0)
    cut = verts[verts[:, 0] > 100.3 - 5]  # left part hidden: keep the right vertices
    cut = np.vstack([cut, [[95.3, 50.7 - 30], [95.3, 50.7 + 30]]])
    fit = fit_octagon(cut)
    assert fit is not None and 4 in fit.occluded
    assert fit.cx == pytest.approx(100.3, abs=0.5)


@pytest.mark.parametrize(
    "kind", ["clean", "blur", "jpeg", "noise", "dark", "bright", "cast", "occluded", "border"]
)
@pytest.mark.parametrize("seed", [0, 1])
def test_sign_centre_error_under_degradations(kind, seed):
    rng = np.random.default_rng(zlib.crc32(kind.encode()) + seed)
    det = DETECTORS["sign"]()
    errors = []
    for size in (20, 35, 60, 110, 200) if kind != "occluded" else (35, 50, 80, 140, 200):
        cx = rng.uniform(size / 2 + 5, 640 - size / 2 - 5)
        cy = rng.uniform(size / 2 + 5, 480 - size / 2 - 5)
        if kind == "border":
            cx = 0.2 * size  # 30 % of the plate outside the image, left edge
        img = _frame(rng, size, cx, cy, squeeze=rng.uniform(0.85, 1.0))
        if kind == "blur":
            img = tf.motion_blur(img, 9)
        elif kind == "jpeg":
            img = tf.jpeg(img, 40)
        elif kind == "noise":
            img = tf.noise(img, rng, 10.0)
        elif kind == "dark":
            img = tf.lighting(img, gain=0.35)
        elif kind == "bright":
            img = tf.lighting(img, gain=1.4, gamma=0.8)
        elif kind == "cast":
            img = tf.lighting(img, cast_bgr=(0.85, 1.0, 1.1))
        elif kind == "occluded":
            tf.occlude(img, cx - 0.7 * size, cy - 0.7 * size, cx - 0.2 * size, cy + 0.7 * size)
        errors.append(_centre_error(det(img), cx, cy) / (2.0 + 0.02 * size))
    # 2 px + 2 % of the plate: 0.22 deg at 20 px, 0.66 deg at 200 px (fx = 525 px)
    assert max(errors) < 1.0, errors


def test_sign_partly_outside_the_image_keeps_its_centre():
    rng = np.random.default_rng(7)
    img = tf.background(rng, clutter=0)
    size, cx, cy = 120.0, 20.0, 240.0  # the left 40 % of the plate is outside the image
    tf.draw_sign(img, cx, cy, size)
    found = DETECTORS["sign"]()(img)
    assert found and abs(found[0].center[0] - cx) < 2.5 and abs(found[0].center[1] - cy) < 1.5
    assert found[0].x < 0  # the box covers the hidden part


def test_sign_split_by_a_thin_pole():
    rng = np.random.default_rng(8)
    img = tf.background(rng, clutter=0)
    tf.draw_sign(img, 300.4, 200.6, 150)
    tf.occlude(img, 290, 0, 300, 479)
    found = DETECTORS["sign"]()(img)
    assert found and np.hypot(found[0].center[0] - 300.4, found[0].center[1] - 200.6) < 1.5
    assert found[0].h == pytest.approx(0.92 * 150, rel=0.05)


def test_rejects_red_clutter_that_is_not_octagonal():
    rng = np.random.default_rng(9)
    img = tf.background(rng, clutter=0)
    tf.draw_red_square(img, 150, 150, 100)
    tf.draw_red_disc(img, 450, 150, 110)
    det = DETECTORS["sign"]()
    assert det(img) == []
    tf.draw_sign(img, 320, 360, 90)
    found = det(img)
    assert len(found) == 1 and np.hypot(found[0].center[0] - 320, found[0].center[1] - 360) < 1.0


def test_scores_sorted_and_in_range():
    rng = np.random.default_rng(10)
    img = tf.background(rng, clutter=0)
    tf.draw_sign(img, 150, 200, 100)
    tf.draw_sign(img, 450, 200, 40)
    tf.occlude(img, 420, 150, 450, 250)
    found = DETECTORS["sign"]()(img)
    assert len(found) == 2
    assert 1.0 >= found[0].score >= found[1].score > 0.0
    assert found[0].label == "sign"


def test_rendered_sequence_median_and_p95():
    """Random sizes 20..200 px and degradations on cluttered backgrounds."""
    rng = np.random.default_rng(11)
    det = DETECTORS["sign"]()
    errors = []
    for i in range(60):
        size = rng.uniform(20, 200)
        cx = rng.uniform(size / 2, 640 - size / 2)
        cy = rng.uniform(size / 2, 480 - size / 2)
        img = _frame(rng, size, cx, cy, squeeze=rng.uniform(0.85, 1.0))
        img = [lambda x: x, lambda x: tf.motion_blur(x, 7), lambda x: tf.jpeg(x, 60),
               lambda x: tf.noise(x, rng, 8)][i % 4](img)
        found = det(img)
        errors.append(_centre_error(found, cx, cy) if found else np.inf)
    errors = np.array(errors)
    assert np.median(errors) < 0.6  # px
    assert np.percentile(errors, 95) < 3.0  # px: 0.33 deg at fx = 525


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(
    cx=st.floats(-100, 700), cy=st.floats(-100, 500), size=st.floats(10, 400),
    squeeze=st.floats(0.6, 1.0), cut=st.integers(0, 8), run=st.integers(1, 3),
)
def test_octagon_fit_centre_is_exact_for_whole_and_cut_polygons(cx, cy, size, squeeze, cut, run):
    """Whole octagons come back exactly; cutting 1-3 consecutive sides off (a straight occluder
    edge parallel to the middle side of the run, 30 % into the plate) keeps the centre."""
    verts = tf.octagon_vertices(cx, cy, size, squeeze)
    fit = fit_octagon(verts)
    assert fit is not None
    assert abs(fit.cx - cx) < 1e-6 * size and abs(fit.cy - cy) < 1e-6 * size
    if cut == 8 or squeeze < 0.95:
        return  # under foreshortening the cut fit trades centre against squeeze (soft prior)
    import math as m

    k = (cut + run // 2) % 8
    normal = np.array([m.cos(k * m.pi / 4), m.sin(k * m.pi / 4)])
    limit = (size / 2) * 0.7  # keep points whose offset along the normal is below this
    dense = np.vstack([verts[i] + t * (verts[(i + 1) % 8] - verts[i]) for i in range(8) for t in np.linspace(0, 1, 50)])
    keep = dense[(dense - [cx, cy]) @ normal <= limit]
    fit = fit_octagon(keep)
    assert fit is not None and k in fit.occluded
    assert np.hypot(fit.cx - cx, fit.cy - cy) < 0.01 * size + 0.05
