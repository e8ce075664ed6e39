import numpy as np

from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from vbcli.dsp.aoi import AoiTrack
from vbcli.dsp.das import delay_and_sum
from vbcli.dsp.mvdr import MvdrConfig, mvdr
from vbcli.dsp.ola import ArrayReader, collect
from vbcli.geometry import KINECT

EDGE = 4000


def db(x):
    return 10 * np.log10(np.mean(x[EDGE:-EDGE] ** 2))


def beam_mvdr(x, aoi, masks=None):
    return collect(mvdr(ArrayReader(x, FS), AoiTrack.constant(aoi, FS).delays_fn(KINECT), MvdrConfig(),
                        noise_mask=masks))[0]


def beam_ds(x, aoi):
    fn = AoiTrack.constant(aoi, FS).delays_fn(KINECT)
    return collect(delay_and_sum(ArrayReader(x, FS), 800, lambda s: (fn(s), np.full((len(s), 4), 0.25)), 11.0))[0]


def scene():
    """Target bursts at +20 deg (on 1 s of every 2), a continuous interferer at -50 deg, weak white noise."""
    rng = np.random.default_rng(9)
    n = 8 * FS
    gate = ((np.arange(n) // FS) % 2 == 1).astype(float)
    target = bandlimited_noise(rng, n) * gate
    interf = 0.5 * bandlimited_noise(rng, n, lo=200, hi=5000)
    white = 0.01 * rng.standard_normal((4, n))
    return target, plane_wave(target, 20.0), plane_wave(interf, -50.0) + white


def test_mvdr_is_distortionless_toward_the_aoi_and_nulls_the_interferer():
    target, t_in, n_in = scene()
    masks = []
    y_mix = beam_mvdr(t_in + n_in, 20.0, masks)
    noise_frac = np.concatenate(masks).mean()
    assert 0.3 < noise_frac < 0.7  # the VAD finds the target's pauses
    # target distortion small in the last bursts (after the covariance has converged)
    tail = slice(5 * FS, 6 * FS)
    err = y_mix[tail] - target[tail]
    sir_mvdr = 10 * np.log10(np.sum(target[tail] ** 2) / np.sum(err**2))
    err_ds = beam_ds(t_in + n_in, 20.0)[tail] - target[tail]
    sir_ds = 10 * np.log10(np.sum(target[tail] ** 2) / np.sum(err_ds**2))
    print(f"SIR after MVDR {sir_mvdr:.1f} dB, after DS {sir_ds:.1f} dB")
    assert sir_mvdr > sir_ds + 10
    assert sir_mvdr > 15


def test_mvdr_on_white_noise_is_delay_and_sum():
    rng = np.random.default_rng(10)
    noise = rng.standard_normal((4, 4 * FS))
    gain = db(noise[0]) - db(beam_mvdr(noise, 30.0))
    # at least delay-and-sum's 10 log10(4) dB; a little more as it fits the sample covariance
    assert 10 * np.log10(4) - 0.2 < gain < 10 * np.log10(4) + 1.0


def test_mvdr_passes_a_lone_plane_wave():
    rng = np.random.default_rng(11)
    s = bandlimited_noise(rng, 2 * FS)
    y = beam_mvdr(plane_wave(s, -35.0), -35.0)
    assert db(y - s) - db(s) < -40
