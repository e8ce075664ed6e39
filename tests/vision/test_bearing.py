"""Pixels -> AOI with distortion and mount; the sign convention against acoustics."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vision import testframes as tf
from vbcli.geometry import KINECT, KINECT_RGB, CameraIntrinsics, CameraMount, planar_delays
from vbcli.take import Take
from vbcli.vision.bearing import azimuth_at, pixels_to_aoi, undistort_pixels
from vbcli.vision.pipeline import track_take

DISTORTED = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, "plumb_bob", (-0.25, 0.08, 0.001, -0.0005, 0.0))


def test_undistort_inverts_projection():
    rng = np.random.default_rng(1)
    u = rng.uniform(20, 620, 50)
    v = rng.uniform(20, 460, 50)
    du, dv = np.array([tf.distort_pixel(a, b, DISTORTED) for a, b in zip(u, v, strict=True)]).T
    assert np.max(np.hypot(du - u, dv - v)) > 5  # the lens really bends these pixels
    uu, vv = undistort_pixels(du, dv, DISTORTED)
    assert np.max(np.hypot(uu - u, vv - v)) < 0.05


def test_pixel_aoi_sign_and_mount():
    left = pixels_to_aoi(np.array([100.0]), np.array([239.5]), KINECT_RGB)[0]
    assert left > 0  # left of the image centre is positive
    assert left == pytest.approx(np.degrees(np.arctan((319.5 - 100) / 525)), abs=1e-9)
    turned = pixels_to_aoi(np.array([319.5]), np.array([239.5]), KINECT_RGB, CameraMount(yaw_deg=10.0))[0]
    assert turned == pytest.approx(10.0, abs=1e-9)


def test_azimuth_adds_the_interpolated_head_pan():
    az = azimuth_at(np.array([0, 5, 10]), np.array([1.0, 1.0, 1.0]), np.array([0, 10]), np.radians([0.0, 20.0]))
    assert az == pytest.approx([1.0, 11.0, 21.0])


def _gcc_phat_delay(x, ref, fs, up=32):
    """Delay of ``x`` after ``ref`` (s), by GCC-PHAT with a zero-padded (interpolated) peak."""
    n = 2 * len(x)
    cross = np.fft.rfft(x, n) * np.conj(np.fft.rfft(ref, n))
    cross /= np.maximum(np.abs(cross), 1e-12)
    cc = np.fft.irfft(cross, n * up)
    cc = np.concatenate([cc[-n * up // 2 :], cc[: n * up // 2]])
    return (np.argmax(cc) - n * up // 2) / (fs * up)


def test_target_right_of_centre_gives_the_aoi_whose_delays_match_the_acoustic_arrival(tmp_path):
    """End to end: render a target right of the image centre, track it, and compare the
    delays of that AOI with a plane wave from the target's physical direction."""
    fs = 16000
    true_aoi = -25.0  # right of the MRA
    take = tf.render_take(tmp_path / "t", np.full(12, true_aoi), size_px=70, rows_px=200)
    cols = track_take(Take.open(take), "sign").columns
    aoi = float(np.median(cols["aoi_deg"]))
    u = np.nanmedian(cols["box_x_px"] + cols["box_w_px"] / 2)
    assert u > KINECT_RGB.cx  # really drawn right of the centre
    assert aoi == pytest.approx(true_aoi, abs=0.3)
    # the physical wave: from a far source in the horizontal plane to the right (x > 0)
    az = np.radians(-true_aoi)
    toward = np.array([np.sin(az), np.cos(az), 0.0])  # unit vector array -> source
    arrival = -(KINECT.positions @ toward) / KINECT.speed_of_sound_m_s  # nearer mics hear it first
    rng = np.random.default_rng(3)
    src = rng.normal(size=fs // 2)
    spec = np.fft.rfft(src)
    f = np.fft.rfftfreq(src.size, 1 / fs)
    mics = np.array([np.fft.irfft(spec * np.exp(-2j * np.pi * f * t), src.size) for t in arrival])
    ref = KINECT.reference
    measured = np.array([_gcc_phat_delay(mics[n], mics[ref], fs) for n in range(KINECT.n_mics)])
    predicted = planar_delays(KINECT, aoi)
    assert np.all(measured[1:] > 0)  # ch1, on the image-right end, hears the target first
    assert np.sign(predicted[1:]).tolist() == np.sign(measured[1:]).tolist()
    assert np.max(np.abs(predicted - measured)) * fs < 0.1  # samples
    mirrored = planar_delays(KINECT, -aoi)
    assert np.max(np.abs(mirrored - measured)) * fs > 3.0  # the opposite sign would be badly off


def test_distorted_take_tracks_the_true_aoi(tmp_path):
    aoi = np.linspace(-25, 25, 15)
    take = tf.render_take(tmp_path / "d", aoi, size_px=50, rows_px=120, intr=DISTORTED)
    cols = track_take(Take.open(take), "sign").columns
    err = np.abs(cols["aoi_deg"] - aoi)
    assert np.median(err) < 0.3 and np.max(err) < 1.0


def test_azimuth_columns_from_head_pan_and_base_yaw(tmp_path):
    n = 6
    pan = np.radians(np.linspace(0, 30, n))
    yaw = np.radians(np.full(n, 170.0))
    take = tf.render_take(tmp_path / "p", np.full(n, 10.0), size_px=60, head_pan_rad=pan, base_yaw_rad=yaw)
    cols = track_take(Take.open(take), "sign").columns
    np.testing.assert_allclose(cols["azimuth_deg"], cols["aoi_deg"] + np.degrees(pan))
    expected = (cols["azimuth_deg"] + 170.0 + 180.0) % 360.0 - 180.0  # wraps past 180
    np.testing.assert_allclose(cols["azimuth_odom_deg"], expected)
    assert cols["azimuth_odom_deg"].min() < -150


def test_take_without_camera_info_uses_the_kinect_defaults(tmp_path):
    aoi = np.linspace(-20.0, 15.0, 20)  # 1.8 deg per frame
    take = tf.render_take(tmp_path / "nocam", aoi, size_px=60, write_camera=False)
    opened = Take.open(take)
    assert opened.intrinsics() is None
    cols = track_take(opened, "sign").columns
    np.testing.assert_allclose(cols["aoi_deg"], aoi, atol=0.2)
