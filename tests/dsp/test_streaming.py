"""The offline methods fed block by block (vbcli.dsp.streaming): the offline beam, sample for sample."""

import math

import numpy as np
import pytest

from tests.dsp.feeding import push_with_rows
from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from vbcli.audio import read_audio, write_audio
from vbcli.dsp.aoi import AoiTrack, LostPolicy
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.dsp.methods import BeamJob, BeamParams, beamform, stream_beam
from vbcli.dsp.ola import FileReader
from vbcli.dsp.streaming import AoiFeed, SteeredStream, aoi_delays
from vbcli.geometry import KINECT

BASE = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """3 s of a talker moving from -30 to +25 deg in noise, and its AOI rows at 8 fps with lost spans."""
    rng = np.random.default_rng(5)
    n = 3 * FS
    s = 0.2 * bandlimited_noise(rng, n)
    x = plane_wave(s, -30.0) * np.linspace(1, 0, n) + plane_wave(s, 25.0) * np.linspace(0, 1, n)
    x += 0.05 * rng.standard_normal((4, n))
    path = tmp_path_factory.mktemp("s") / "in.wav"
    write_audio(path, x, FS, "PCM_16")
    stamps = BASE - 40_000_000 + np.arange(26) * 125_000_000  # the first row before sample 0
    aoi = np.linspace(-30, 25, stamps.size) + rng.normal(0, 0.5, stamps.size)
    state = np.array(["tracked"] * stamps.size, dtype=object)
    state[[7, 8, 15]] = "lost"
    state[16] = "coasting"
    aoi[state == "lost"] = np.nan
    return path, {"stamp_ns": stamps, "aoi_deg": aoi, "state": state}


def offline(tmp_path, path, table, method, policy):
    track = AoiTrack.from_table(table, BASE, FS, policy)
    job = BeamJob(path, KINECT, track, BeamParams(lost=policy))
    beamform(method, job, tmp_path / f"{method}.wav", "FLOAT", options={"angle_deg": 20.0} if method == "ds" else {})
    y, _ = read_audio(tmp_path / f"{method}.wav")
    return y[0] if y.ndim == 2 else y


def stream_it(path, table, method, policy, rng, max_wait=10 * FS, row_delay=(0, 3000)):
    """Feed the file in random blocks, each AOI row added a random time after the audio reached it."""
    with FileReader(path) as reader:
        x = reader.read(0, reader.n_samples)
    feed = AoiFeed(BASE, FS, policy)
    built = BEAMFORMERS.entry(method).build(**({"angle_deg": 20.0} if method == "ds" else {}))
    frames, hop = stream_beam(built, KINECT, BeamParams(lost=policy), 4, FS, aoi_delays(feed, KINECT, 343.0))
    steered = SteeredStream(frames, hop, feed if method != "ds" else None, max_wait)
    got, kept_in, kept_rows = push_with_rows(steered, feed, x, table, BASE, FS, rng, row_delay=row_delay)
    return got, steered, max(kept_in, kept_rows)


@pytest.mark.parametrize("method", ["ds-aoi", "ds", "mvdr-aoi"])
@pytest.mark.parametrize("policy", [LostPolicy(), LostPolicy("blend", timeout_s=0.05, blend_s=0.1)])
def test_random_blocks_give_the_offline_beam_sample_for_sample(tmp_path, recording, method, policy):
    path, table = recording
    want = offline(tmp_path, path, table, method, policy)
    got, steered, kept = stream_it(path, table, method, policy, np.random.default_rng(3))
    assert got.shape == want.shape
    assert np.array_equal(got.astype(np.float32), want.astype(np.float32))  # the beam file holds float32
    assert steered.stats.forced_frames == 0 and steered.samples_out == want.size
    assert kept < 12000  # memory: a few rows and one block of input, not the recording


def test_a_steering_that_never_comes_is_forced_after_max_wait(tmp_path, recording):
    path, table = recording
    rng = np.random.default_rng(4)
    # the rows arrive 1 s late; the beam may wait 0.2 s: frames are steered before their AOI is final
    got, steered, _ = stream_it(path, table, "ds-aoi", LostPolicy(), rng, max_wait=FS // 5,
                                row_delay=(FS, FS + 1))
    want = offline(tmp_path, path, table, "ds-aoi", LostPolicy())
    assert got.shape == want.shape and steered.stats.forced_frames > 10
    assert not np.array_equal(got, want)


def test_the_aoi_feed_answers_as_the_whole_timeline(recording):
    _, table = recording
    full = AoiTrack.from_table(table, BASE, FS)
    feed = AoiFeed(BASE, FS)
    q = np.arange(-2000, 3 * FS + 2000, 37)
    got = np.full(q.size, np.nan)
    for stamp, aoi, state in zip(table["stamp_ns"], table["aoi_deg"], table["state"], strict=True):
        feed.add(int(stamp), float(aoi), str(state))
        final = (q < feed.resolved()) & np.isnan(got)
        got[final] = feed.at(q[final])
        if final.any():
            feed.prune(q[final][-1])
    assert np.isnan(got).sum() > 0  # after the last row: not final until the feed is closed
    feed.close()
    rest = np.isnan(got)
    got[rest] = feed.at(q[rest])
    assert np.array_equal(got, full.at(q))
    assert len(feed._pos) < 4
    assert math.isinf(feed.resolved())



def test_past_the_last_row_the_angle_goes_on_at_its_rate_for_two_row_intervals():
    """Forced frames ask past the last row: the last two rows' slope for two row intervals, then held; a lost
    last row gives the policy's hold; a closed feed holds, as the offline track."""
    feed = AoiFeed(BASE, FS)
    step_ns = 62_500_000  # 16 fps: 1000 samples apart
    for k, deg in enumerate([10.0, 12.0, 14.5]):
        feed.add(BASE + k * step_ns, deg, "tracked")
    last = 2000
    q = np.array([last - 500, last, last + 250, last + 1000, last + 2000, last + 5000])
    rate = 2.5 / 1000  # deg per sample between the last two rows
    np.testing.assert_allclose(feed.at(q), [13.25, 14.5, 14.5 + 250 * rate, 17.0, 19.5, 19.5])
    assert feed.resolved() == last  # nothing past the last row is final: only forced frames see this

    feed.add(BASE + 3 * step_ns, math.nan, "lost")
    np.testing.assert_allclose(feed.at(np.array([3000.0, 3500.0])), [14.5, 14.5])

    closed = AoiFeed(BASE, FS)
    for k, deg in enumerate([10.0, 12.0, 14.5]):
        closed.add(BASE + k * step_ns, deg, "tracked")
    closed.close()
    np.testing.assert_allclose(closed.at(q), [13.25, 14.5, 14.5, 14.5, 14.5, 14.5])
