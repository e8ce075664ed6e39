import numpy as np
import pytest

from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from vbcli.dsp.aoi import AoiTrack
from vbcli.dsp.das import delay_and_sum
from vbcli.dsp.ola import ArrayReader, collect
from vbcli.dsp.postfilter import PostfilterConfig, StreamReader, postfilter
from vbcli.geometry import KINECT


def aligned_blocks(x, aoi):
    fn = AoiTrack.constant(aoi, FS).delays_fn(KINECT)
    return delay_and_sum(ArrayReader(x, FS), 800, lambda s: (fn(s), np.full((len(s), 4), 0.25)), 11.0,
                         aligned=True)


def run(x, aoi, gains=None):
    return collect(postfilter(aligned_blocks(x, aoi), x.shape[1], FS, 4, PostfilterConfig(), gains))[0]


def test_coherent_target_passes_and_incoherent_noise_is_floored():
    rng = np.random.default_rng(12)
    s = bandlimited_noise(rng, 2 * FS)
    gains = []
    y = run(plane_wave(s, 25.0), 25.0, gains)
    h = np.concatenate(gains)[10:-10, 20:180]  # 600 Hz .. 5.6 kHz
    assert np.median(h) > 0.98
    assert 10 * np.log10(np.mean((y - s)[2000:-2000] ** 2) / np.mean(s**2)) < -20
    gains = []
    run(rng.standard_normal((4, 2 * FS)), 25.0, gains)
    h = np.concatenate(gains)[10:-10]
    assert np.median(h) < 0.3


def test_postfilter_raises_output_snr_on_a_bursty_target_in_white_noise():
    rng = np.random.default_rng(13)
    n = 4 * FS
    gate = ((np.arange(n) // (FS // 2)) % 2 == 0).astype(float)
    s = bandlimited_noise(rng, n) * gate
    noise = 0.5 * rng.standard_normal((4, n))
    sig, noi = plane_wave(s, 0.0), noise
    y = run(sig + noi, 0.0)
    ds = collect(aligned_blocks(sig + noi, 0.0))[0]
    pause = gate == 0
    # in the target's pauses the post-filter removes most of the residual noise
    residual_db = 10 * np.log10(np.mean(y[pause] ** 2) / np.mean(ds[pause] ** 2))
    assert residual_db < -8
    # and keeps the target: the speech-part error does not grow by much
    talk = (gate == 1) & (np.arange(n) > 4000)
    assert np.mean((y - s)[talk] ** 2) < 1.5 * np.mean((ds - s)[talk] ** 2)


def test_stream_reader_serves_forward_reads_across_blocks():
    x = np.arange(30.0).reshape(1, 30)
    r = StreamReader(iter([x[:, :7], x[:, 7:19], x[:, 19:]]), 30, 1, FS)
    assert r.read(-3, 5).tolist() == [[0, 0, 0, 0, 1, 2, 3, 4]]
    assert r.read(4, 12).tolist() == [list(range(4, 12))]
    assert r.read(25, 33).tolist() == [[25, 26, 27, 28, 29, 0, 0, 0]]
    with pytest.raises(StopIteration):
        StreamReader(iter([]), 5, 1, FS).read(0, 5)
