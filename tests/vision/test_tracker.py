"""The bearing tracker: selection, filtering, coasting, loss and re-acquisition."""

from __future__ import annotations

import math

import numpy as np

from vbcli.vision.tracker import BearingTracker, TrackerConfig, track_bearings

FPS = 30.0


def _stamps(n):
    return (np.arange(n) * 1e9 / FPS).astype(np.int64)


def test_filter_reduces_noise_on_a_constant_velocity_target():
    rng = np.random.default_rng(0)
    n = 300
    truth = -10 + 8.0 * np.arange(n) / FPS  # 8 deg/s
    meas = truth + rng.normal(0, 0.5, n)
    out = track_bearings(_stamps(n), [([m], [0.9]) for m in meas], TrackerConfig(measurement_std_deg=0.5, accel_std_deg_s2=5.0))
    est = np.array([s.aoi_deg for s in out])
    raw_rms = np.sqrt(np.mean((meas[50:] - truth[50:]) ** 2))
    est_rms = np.sqrt(np.mean((est[50:] - truth[50:]) ** 2))
    assert est_rms < 0.5 * raw_rms
    assert all(s.state == "tracked" for s in out)


def test_chooses_the_detection_near_the_prediction_over_a_slightly_better_score():
    n = 40
    cand = [([5.0 + 0.1 * i, -25.0], [0.7, 0.8]) for i in range(n)]
    cand[0] = ([5.0], [0.7])  # the track starts on the target
    out = track_bearings(_stamps(n), cand)
    assert all(s.chosen == 0 for s in out[1:])
    assert abs(out[-1].aoi_deg - (5.0 + 0.1 * (n - 1))) < 0.3


def test_coasts_with_growing_uncertainty_then_lost_then_reacquires():
    cfg = TrackerConfig(lost_after_s=0.5)
    n = 60
    cand = [([2.0 + 0.2 * i], [0.9]) for i in range(20)] + [([], [])] * 25 + [([-30.0], [0.9])] * 15
    out = track_bearings(_stamps(n), cand, cfg)
    states = [s.state for s in out]
    assert states[:20] == ["tracked"] * 20
    coast = [s for s in out[20:] if s.state == "coasting"]
    assert len(coast) == 15  # frames 20..34 lie within 0.5 s of the last detection (frame 19)
    stds = [s.std_deg for s in coast]
    confs = [s.confidence for s in coast]
    assert all(b > a for a, b in zip(stds, stds[1:], strict=False))  # uncertainty grows
    assert all(b < a for a, b in zip(confs, confs[1:], strict=False))  # confidence falls
    # coasting extrapolates the motion (0.2 deg per frame)
    assert abs(coast[0].aoi_deg - (2.0 + 0.2 * 20)) < 0.3
    assert states[35] == "lost" and math.isnan(out[35].aoi_deg) and out[35].confidence == 0.0
    assert states[45] == "tracked" and abs(out[45].aoi_deg + 30.0) < 1e-9


def test_target_jump_outside_the_gate_is_reacquired_after_a_while():
    cfg = TrackerConfig(reacquire_after_s=0.2)
    n = 40
    cand = [([0.0], [0.9])] * 20 + [([15.0], [0.9])] * 20
    out = track_bearings(_stamps(n), cand, cfg)
    assert out[21].state == "coasting"  # outside the gate at first
    assert out[-1].state == "tracked" and abs(out[-1].aoi_deg - 15.0) < 0.5


def test_weak_detections_do_not_start_a_track():
    tracker = BearingTracker(TrackerConfig(init_score=0.5))
    s = tracker.step(0, [3.0], [0.2])
    assert s.state == "lost" and s.chosen == -1
    s = tracker.step(33_000_000, [3.0], [0.6])
    assert s.state == "tracked" and s.aoi_deg == 3.0


def test_rts_smoother_removes_lag_and_noise_offline():
    rng = np.random.default_rng(5)
    n = 150
    t = np.arange(n) / FPS
    truth = 25.0 * np.sin(2 * np.pi * t / 2.0)  # fast: up to 79 deg/s, 247 deg/s^2
    meas = truth + rng.normal(0, 0.3, n)
    cand = [([m], [0.9]) for m in meas]
    cand[70:74] = [([], [])] * 4  # a short miss
    cfg = TrackerConfig(measurement_std_deg=0.3)
    causal = np.array([s.aoi_deg for s in track_bearings(_stamps(n), cand, cfg)])
    smooth_samples = track_bearings(_stamps(n), cand, cfg, smooth=True)
    smooth = np.array([s.aoi_deg for s in smooth_samples])
    err_c = np.sqrt(np.mean((causal[10:] - truth[10:]) ** 2))
    err_s = np.sqrt(np.mean((smooth[10:] - truth[10:]) ** 2))
    assert err_s < 0.8 * err_c
    gap_c = np.max(np.abs(causal[70:74] - truth[70:74]))
    gap_s = np.max(np.abs(smooth[70:74] - truth[70:74]))
    assert gap_s < 0.5 * gap_c  # the gap is bridged by both sides
    assert smooth[-1] == causal[-1]  # the last step has no future
    assert [s.state for s in smooth_samples[70:74]] == ["coasting"] * 4
