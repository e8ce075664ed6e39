import numpy as np
import pytest

from tests.dsp.planewave import FS, bandlimited_noise, moving_plane_wave, plane_wave
from vbcli.dsp.aoi import AoiTrack
from vbcli.dsp.das import delay_and_sum, merge_steering
from vbcli.dsp.ola import ArrayReader, collect
from vbcli.geometry import KINECT, planar_delays

HOP = 800  # 50 ms
EDGE = 2000


def run(x, track, aligned=False, record=None, crossfade=None):
    fn = track.delays_fn(KINECT)

    def steer(s):
        return fn(s), np.full((len(s), x.shape[0]), 1.0 / x.shape[0])

    return collect(delay_and_sum(ArrayReader(x, FS), HOP, steer, 11.0, crossfade, aligned=aligned, record=record))


def power_db(x):
    return 10 * np.log10(np.mean(x[EDGE:-EDGE] ** 2))


@pytest.mark.parametrize("crossfade", [None, 200])
@pytest.mark.parametrize("aoi", [-60.0, 0.0, 35.0, 90.0])
def test_plane_wave_comes_back_undistorted_with_its_delays(aoi, crossfade):
    rng = np.random.default_rng(3)
    s = bandlimited_noise(rng, 3 * FS)
    record = []
    y = run(plane_wave(s, aoi), AoiTrack.constant(aoi, FS), record=record, crossfade=crossfade)[0]
    err = y - s
    assert power_db(err) - power_db(s) < -60  # exact fractional alignment
    st = merge_steering(record)
    assert np.allclose(st.delays, planar_delays(KINECT, aoi) * FS)
    assert np.allclose(st.weights, 0.25)
    assert st.start_sample[:3].tolist() == [0, HOP, 2 * HOP]


def test_spatially_white_noise_gain_is_10_log10_n():
    rng = np.random.default_rng(4)
    noise = rng.standard_normal((4, 4 * FS))
    y = run(noise, AoiTrack.constant(30.0, FS))[0]
    gain = power_db(noise[0]) - power_db(y)  # signal gain is 1 (previous test)
    assert gain == pytest.approx(10 * np.log10(4), abs=0.15)


def test_mis_steering_loses_signal():
    rng = np.random.default_rng(5)
    s = bandlimited_noise(rng, 2 * FS, lo=2000, hi=6000)
    y = run(plane_wave(s, 60.0), AoiTrack.constant(-60.0, FS))[0]
    assert power_db(y) - power_db(s) < -3


def test_aligned_channels_sum_to_the_beam():
    rng = np.random.default_rng(6)
    x = rng.standard_normal((4, FS))
    out = run(x, AoiTrack.constant(20.0, FS), aligned=True)
    assert out.shape == (5, FS)
    assert np.allclose(out[1:].sum(axis=0), out[0], atol=1e-5)


def output_snr_db(sig_in, noise_in, track, s, crossfade=None):
    y_sig = run(sig_in, track, crossfade=crossfade)[0]
    y_noise = run(noise_in, track, crossfade=crossfade)[0]
    e = (y_sig - s)[EDGE:-EDGE]
    return 10 * np.log10(np.sum(s[EDGE:-EDGE] ** 2) / (np.sum(e**2) + np.sum(y_noise[EDGE:-EDGE] ** 2)))


@pytest.fixture(scope="module")
def sweep():
    rng = np.random.default_rng(7)
    n = 3 * FS
    s = bandlimited_noise(rng, n)
    noise = rng.standard_normal((4, n))  # 0 dB input SNR per microphone
    t = np.arange(n) / FS
    aoi = -45.0 + 30.0 * t  # 30 deg/s sweep, -45 -> +45 deg
    return s, noise, moving_plane_wave(s, aoi)


@pytest.mark.parametrize("crossfade", [None, 200])
def test_moving_source_followed_by_the_aoi_timeline_loses_under_half_a_db(crossfade, sweep):
    s, noise, moving = sweep
    stamps = np.arange(0, 3.0, 1 / 30)  # a 30 fps tracker
    table = {"stamp_ns": (stamps * 1e9).astype(np.int64), "aoi_deg": -45.0 + 30.0 * stamps,
             "confidence": np.ones(len(stamps)), "state": np.array(["tracked"] * len(stamps), dtype=object)}
    track = AoiTrack.from_table(table, 0, FS)
    dynamic = output_snr_db(moving, noise, track, s, crossfade)
    static = output_snr_db(plane_wave(s, 0.0), noise, AoiTrack.constant(0.0, FS), s)
    assert static == pytest.approx(10 * np.log10(4), abs=0.2)
    assert static - dynamic < 0.5
    # holding the first angle instead of following the source loses far more
    frozen = output_snr_db(moving, noise, AoiTrack.constant(-45.0, FS), s)
    assert static - frozen > 3.0


@pytest.mark.parametrize("crossfade", [None, 200])
def test_steering_change_makes_no_click(crossfade):
    n = FS
    tone = np.sin(2 * np.pi * 500 * np.arange(n) / FS)
    x = np.tile(tone, (4, 1))  # a broadside source; steering jumps between 0 and 10 deg every window
    fn0, fn1 = AoiTrack.constant(0.0, FS).delays_fn(KINECT), AoiTrack.constant(10.0, FS).delays_fn(KINECT)

    def steer(s):
        d = np.where(((s // HOP) % 2 == 0)[:, None], fn0(s), fn1(s))
        return d, np.full((len(s), 4), 0.25)

    y = collect(delay_and_sum(ArrayReader(x, FS), HOP, steer, 11.0, crossfade))[0]
    # the worst sample-to-sample step stays that of a 500 Hz tone (no discontinuity)
    step = np.max(np.abs(np.diff(y[EDGE:-EDGE])))
    assert step < 1.05 * 2 * np.sin(np.pi * 500 / FS)
