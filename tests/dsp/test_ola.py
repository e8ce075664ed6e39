import numpy as np
import pytest

from vbcli.dsp.ola import ArrayReader, Framing, collect, periodic_hann, process, taper_window


def test_windows_sum_to_one_at_their_hop():
    w = periodic_hann(200)
    assert np.allclose(w[:100] + w[100:], 1.0)
    assert np.allclose(taper_window(200, 100), w)
    t = taper_window(130, 100)  # 30-sample crossfades
    assert np.allclose(t[100:] + t[:30], 1.0) and np.all(t[30:101] == 1.0)


@pytest.mark.parametrize("analysis,length,pad", [("taper", 100, 0), ("taper", 100, 13), ("taper", 60, 7),
                                                 ("sqrt-hann", 100, 0)])
@pytest.mark.parametrize("batch", [1, 3, 256])
def test_pass_through_is_identity(analysis, length, pad, batch):
    rng = np.random.default_rng(1)
    x = rng.standard_normal((2, 1234))
    framing = Framing(hop=50, frame_len=length, pad=pad, analysis=analysis, dtype="float64")
    y = collect(process(ArrayReader(x, 16000), framing, lambda spec, t: spec, batch=batch))
    assert y.shape == x.shape
    assert np.max(np.abs(y - x)) < 1e-12


def test_frames_are_centred_on_multiples_of_the_hop():
    seen = []
    x = np.zeros((1, 1000))
    x[0, 300] = 1.0  # an impulse at frame 3's centre (hop 100)

    def fn(spec, t):
        seen.append((t.copy(), np.abs(spec[0]).max(axis=-1)))
        return spec

    list(process(ArrayReader(x, 16000), Framing(hop=100, frame_len=200, dtype="float64"), fn, batch=4))
    frames = np.concatenate([s[0] for s in seen])
    mags = np.concatenate([s[1] for s in seen])
    assert list(frames) == list(range(11))  # ceil(1000 / 100) + 1 frames
    assert np.argmax(mags) == 3 and mags[3] == pytest.approx(1.0)  # Hann peak = 1 at the centre
    assert mags[2] == pytest.approx(0.0, abs=1e-12) and mags[4] == pytest.approx(0.0, abs=1e-12)
