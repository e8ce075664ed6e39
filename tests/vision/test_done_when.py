"""Issue 5's acceptance figures on rendered takes: median |AOI error| <= 1 deg, p95 <= 3 deg."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vision import testframes as tf
from vbcli.take import Take
from vbcli.vision.pipeline import evaluate, track_take


def _degrade(img, rng):
    img = tf.motion_blur(img, int(rng.integers(1, 4)))  # up to 3 px
    img = tf.lighting(img, gain=float(rng.uniform(0.6, 1.3)))
    return tf.noise(img, rng, 5.0)


@pytest.mark.parametrize("target", ["sign", "aruco"])
def test_median_and_p95_aoi_error_on_a_rendered_sweep(target, tmp_path):
    n = 75
    t = np.arange(n) / 25.0
    aoi = 22.0 * np.sin(2 * np.pi * t / 3.0)  # deg: the whole marker stays in the image (edge: 31 deg)
    sizes = np.linspace(20, 160, n)  # px: from 5 m to 1.5 m away
    hidden = np.zeros(n, bool)
    hidden[30:34] = True
    take = tf.render_take(tmp_path / target, aoi, fps=25.0, target=target, size_px=sizes,
                          rows_px=200 + 40 * np.sin(t), degrade=_degrade, hidden=hidden, seed=12)
    opened = Take.open(take)
    timeline = track_take(opened, target)
    ev = evaluate(timeline, opened)
    assert ev.in_view == n - 4
    assert ev.detection_rate_pct > 90.0
    assert ev.median_abs_deg <= 1.0 and ev.p95_abs_deg <= 3.0
    # far better than required, in fact:
    assert ev.median_abs_deg <= 0.2
    states = timeline.columns["state"]
    assert set(states[30:34]) == {"coasting"}
