"""B+AOI block by block (vbcli.dsp.beamformit_stream): the offline B+AOI with the same choices, sample for
sample; the slow per-sample reference over the whole stream; SNR; block sizes and memory."""

import numpy as np
import pytest

from tests.dsp.bfit_reference import slow_sum
from tests.dsp.feeding import push_with_rows
from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from vbcli.dsp.aoi import AoiTrack
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.dsp.beamformit import BeamformItConfig, beamformit_array
from vbcli.dsp.beamformit_stream import LIVE_GAIN, BeamformItStream
from vbcli.dsp.methods import BeamParams, max_pair_delay, stream_beam
from vbcli.dsp.metrics import si_sdr
from vbcli.dsp.streaming import AoiFeed, SteeredStream, aoi_delays
from vbcli.errors import BeamformError
from vbcli.geometry import DEFAULT_SPEED_OF_SOUND, KINECT, planar_delays

BASE = 1_700_000_000_000_000_000
C_SOUND = DEFAULT_SPEED_OF_SOUND


@pytest.fixture(scope="module")
def recording():
    """3.3 s of a talker moving from -40 to +35 deg in sensor noise, and its AOI rows at 8 fps."""
    rng = np.random.default_rng(11)
    n = int(3.3 * FS) + 77
    s = 0.2 * bandlimited_noise(rng, n)
    x = plane_wave(s, -40.0) * np.linspace(1, 0, n) + plane_wave(s, 35.0) * np.linspace(0, 1, n)
    x = (x + 0.05 * rng.standard_normal((4, n))).astype(np.float32)
    stamps = BASE - 40_000_000 + np.arange(29) * 125_000_000
    aoi = np.linspace(-40, 35, stamps.size) + rng.normal(0, 0.5, stamps.size)
    state = np.array(["tracked"] * stamps.size, dtype=object)
    state[[9, 10]] = "lost"
    aoi[state == "lost"] = np.nan
    return x, {"stamp_ns": stamps, "aoi_deg": aoi, "state": state}


def stream_it(x, table, options, rng, max_block=3001, row_delay=(0, 3000)):
    """B+AOI through a ``SteeredStream`` (``push_with_rows``); the beam, the stream, the most input samples and
    AOI rows it kept."""
    feed = AoiFeed(BASE, FS)
    method = BEAMFORMERS.entry("beamformit-aoi").build(**options)
    frames, hop = stream_beam(method, KINECT, BeamParams(), 4, FS, aoi_delays(feed, KINECT, C_SOUND))
    steered = SteeredStream(frames, hop, feed, 10 * FS)
    got, kept, rows = push_with_rows(steered, feed, x, table, BASE, FS, rng, max_block, row_delay)
    return got, steered, kept, rows


CHOICES = [
    ({}, BeamformItConfig(), KINECT.reference, LIVE_GAIN),
    ({"reference": 3, "output_gain": 0.37, "kaldi": True}, BeamformItConfig.kaldi(), 2, 0.37),
]


@pytest.mark.parametrize(("options", "config", "reference", "gain"), CHOICES)
def test_random_blocks_give_the_offline_b_aoi_with_the_same_choices(recording, options, config, reference, gain):
    x, table = recording
    got, steered, _, _ = stream_it(x, table, options, np.random.default_rng(3))
    track = AoiTrack.from_table(table, BASE, FS)
    fixed = config.replace(do_compute_reference=0, reference_channel=reference)
    want, result = beamformit_array(x, FS, fixed, delays_fn=track.delays_fn(KINECT, C_SOUND), gain=gain)
    S, n = 4000, x.shape[1]
    assert steered.hop == S and steered.first_steer == 4000  # hops of 250 ms steered mid-window
    assert got.shape == want.shape == (n,) and steered.samples_out == n
    assert steered.stats.forced_frames == 0
    # sample for sample up to the offline last hop, which reads to the end of the file (a stream's end is
    # not known in advance)
    end = (result.n_frames - 1) * S
    assert np.array_equal(got[:end], want[:end].astype(np.float32))
    assert not np.allclose(got[end:], want[end:], atol=1e-3)
    # the whole stream: the tool's sum, per sample, over the input followed by zeros, the same hops on
    hops = -(-n // S) + 2
    tau = planar_delays(KINECT, track.at(np.arange(hops) * S + 4000), C_SOUND) * FS
    delays = np.rint(tau - tau[:, [reference]]).astype(int)
    padded = np.concatenate([x.astype(np.float64), np.zeros((4, 3 * S))], axis=1)
    ref_y, _, ref_w = slow_sum(padded, S, hops, delays, gain, np.zeros((hops, 4), bool), config, reference)
    assert np.max(np.abs(got - ref_y[:n])) < 2e-6
    assert np.allclose(steered.stream.last_weights, ref_w[-(hops - steered.stream.next_frame) - 1], atol=1e-6)


def test_fractional_delays_stream_as_offline(recording):
    x, table = recording
    got, steered, _, _ = stream_it(x, table, {"fractional": True}, np.random.default_rng(8))
    track = AoiTrack.from_table(table, BASE, FS)
    fixed = BeamformItConfig(do_compute_reference=0, reference_channel=KINECT.reference)
    want, result = beamformit_array(x, FS, fixed, delays_fn=track.delays_fn(KINECT, C_SOUND), fractional=True,
                                    gain=LIVE_GAIN)
    whole, _ = beamformit_array(x, FS, fixed, delays_fn=track.delays_fn(KINECT, C_SOUND), gain=LIVE_GAIN)
    end = (result.n_frames - 1) * 4000
    assert steered.stream.reach == 8000 + max_pair_delay(KINECT, C_SOUND, FS) + 32
    assert np.max(np.abs(got[:end] - want[:end])) < 1e-6
    assert np.max(np.abs(want[:end] - whole[:end])) > 1e-3  # (the fractional parts do change the beam)


def test_the_streamed_beam_improves_the_snr_over_the_reference_mic():
    """A plane wave from +30 deg, a noise source at -60 deg and sensor noise; the AOI says +30 deg."""
    rng = np.random.default_rng(21)
    n = 8 * FS
    s = 0.1 * bandlimited_noise(rng, n, lo=300.0, hi=6000.0)
    noise = 0.1 * bandlimited_noise(rng, n, lo=1500.0, hi=6000.0)
    x = plane_wave(s, 30.0) + plane_wave(noise, -60.0) + 0.03 * rng.standard_normal((4, n))
    table = {"stamp_ns": BASE + np.arange(0, 9 * 10**9, 10**8), "aoi_deg": np.full(90, 30.0),
             "state": np.array(["tracked"] * 90, dtype=object)}
    got, _, _, _ = stream_it(x.astype(np.float32), table, {"fractional": True}, rng)
    ref = KINECT.reference
    core = slice(FS, n - FS)  # past the first hop's ramp and the last hops
    before = si_sdr(x[ref, core], s[core])
    after = si_sdr(got[core], s[core])
    assert after - before > 5.0, (before, after)  # measured 8.0 dB (-0.4 -> +7.6 dB); steered to -30 deg: -18.9 dB


def test_block_sizes_do_not_change_the_beam_and_memory_stays_flat(recording):
    x, table = recording
    one, _, _, _ = stream_it(x, table, {}, np.random.default_rng(1), max_block=x.shape[1] + 1)
    small, steered, kept, rows = stream_it(x, table, {}, np.random.default_rng(2), max_block=65,
                                           row_delay=(0, 1))
    assert np.array_equal(one, small)
    stream = steered.stream
    # the input kept: from the next hop's first sample (less the look-ahead) to the last sample fed
    assert kept <= stream.lead + stream.reach + 64 < x.shape[1] / 4
    assert stream._in.shape[1] <= stream.lead + stream.reach and not stream._out
    assert rows <= 6 < len(table["stamp_ns"])  # the rows the look-ahead still needs (8 fps), not the timeline


def test_a_stream_refuses_a_reference_channel_the_audio_lacks_and_plain_beamformit():
    method = BEAMFORMERS.entry("beamformit-aoi").build(reference=5)
    with pytest.raises(BeamformError, match="reference channel 5 does not exist: the audio has channels 1..4"):
        stream_beam(method, KINECT, BeamParams(), 4, FS, lambda s: np.zeros((len(s), 4)))
    with pytest.raises(BeamformError, match="method beamformit cannot run block by block"):
        stream_beam(BEAMFORMERS.entry("beamformit").build(), KINECT, BeamParams(), 4, FS, None)
    stream = BeamformItStream(4, FS, BeamformItConfig(), 0, 1.0, lambda s: np.tile([0.0, 40.0, 0.0, 0.0], (len(s), 1)), 12)
    stream.feed(np.zeros((4, 9000), np.float32))
    with pytest.raises(BeamformError, match="an AOI delay of 40 samples exceeds the array's largest"):
        stream.run()
