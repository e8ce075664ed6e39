"""The live session without ROS: the sample bag's messages through it give the offline AOI and beam."""

import numpy as np
import pytest

from tests.live.replay import messages
from vbcli.audio import read_audio
from vbcli.bag.audio import AudioFormat
from vbcli.errors import AudioFormatError, BeamformError
from vbcli.live import messages as m
from vbcli.live.node import Dispatcher, Topics
from vbcli.live.session import LiveConfig, LiveSession
from vbcli.take import TABLES, read_table


class Collect:
    def __init__(self):
        self.rows, self.blocks, self.stamps, self.heads = [], [], [], []

    def aoi(self, row):
        self.rows.append(row)

    def beam(self, stamp_ns, samples):
        self.stamps.append((stamp_ns, samples.size))
        self.blocks.append(samples)

    def head(self, stamp_ns, position_rad, duration_s):
        self.heads.append((stamp_ns, position_rad, duration_s))


def replay(bag, config):
    out = Collect()
    dispatcher = Dispatcher(LiveSession(config, out), Topics())
    for topic, msgtype, t, raw in messages(bag):
        dispatcher.handle(topic, msgtype, t, raw)
    counters = dispatcher.close()
    out.session = dispatcher.session
    return out, counters


@pytest.mark.parametrize("method", ["ds-aoi", "mvdr-aoi", "ds"])
def test_replaying_the_bag_gives_the_offline_track_and_beam(sample, method):
    bag, take = sample
    out, counters = replay(bag, LiveConfig(method=method, max_wait_s=1.0))
    offline = read_table(take / "aoi.csv", TABLES["aoi"])
    assert len(out.rows) == len(offline["stamp_ns"]) == counters.frames
    assert [r.stamp_ns for r in out.rows] == list(offline["stamp_ns"])
    assert [r.state for r in out.rows] == list(offline["state"])
    np.testing.assert_array_equal([r.degrees for r in out.rows], offline["aoi_deg"])
    np.testing.assert_array_equal([r.confidence for r in out.rows], offline["confidence"])
    want, rate = read_audio(take / "beams" / f"{method}.wav")
    want = want.reshape(-1)
    got = np.concatenate(out.blocks)
    assert got.size == want.size == counters.samples_in == counters.samples_out
    assert np.array_equal(got.astype(np.float32), want.astype(np.float32))
    # each block is stamped with the ROS time of its first sample (sample 0 = the first chunk's receive time)
    first = next(t for topic, _, t, _ in messages(bag) if topic == "/kinect/audio")
    starts = np.cumsum([0] + [n for _, n in out.stamps[:-1]])
    assert [s for s, _ in out.stamps] == [first + round(k * 1e9 / rate) for k in starts]
    assert counters.gaps == counters.overlaps == counters.forced_frames == 0
    # memory: what the session keeps does not grow with the recording
    assert not out.session.tracker.history and len(out.session.feed._pos) < 4
    assert out.session.beam.stream._in.shape[1] < 4096


def test_an_audio_info_that_disagrees_with_the_options_is_refused(sample):
    bag, _ = sample
    config = LiveConfig(audio_format=AudioFormat(4, 48000, "S16LE", origin="--rate 48000"))
    with pytest.raises(AudioFormatError, match="the audio is S16LE, 4 ch, 16000 Hz, the options say S16LE, 4 ch, 48000"):
        replay(bag, config)


def test_a_payload_that_is_not_whole_frames_is_refused():
    session = LiveSession(LiveConfig(), Collect())
    with pytest.raises(AudioFormatError, match="/a message 1: payload of 7 bytes is not a whole number of frames"):
        session.audio(10**18, bytes(7), "/a")


def test_beamformit_is_refused_at_start():
    with pytest.raises(BeamformError, match="beamformit cannot run block by block"):
        LiveSession(LiveConfig(method="beamformit"), Collect())


def test_beamformit_aoi_live_is_the_offline_one_with_its_choices_but_for_the_last_hops(sample):
    """B+AOI replayed: the offline B+AOI made with the live choices (reference channel 1, gain 1), sample for
    sample up to the offline last hop (it reads to the end of the file, which a stream cannot know)."""
    bag, take = sample
    out, counters = replay(bag, LiveConfig(method="beamformit-aoi", max_wait_s=1.0))
    want = read_audio(take / "beams" / "beamformit-aoi-live.wav")[0].reshape(-1)
    got = np.concatenate(out.blocks)
    assert got.size == want.size == counters.samples_in == counters.samples_out
    S, W = 4000, 8000
    end = ((want.size - W) // S - 1) * S
    assert end > 0.8 * want.size
    assert np.array_equal(got[:end], want[:end].astype(np.float32))
    assert counters.gaps == counters.overlaps == counters.forced_frames == 0
    assert len(out.session.feed._pos) < 8 and out.session.beam.stream._in.shape[1] < 2 * W


def test_a_gap_in_the_audio_is_zero_filled_and_counted():
    out = Collect()
    session = LiveSession(LiveConfig(method="ds"), out)
    chunk = np.arange(4 * 1024, dtype=np.int16).tobytes()
    t0, dt = 10**18, 64_000_000  # 1024 samples at 16 kHz
    for k in (0, 1, 2, 5, 6):  # messages 3 and 4 lost: 2048 samples missing
        session.audio(t0 + k * dt, chunk, "/a")
    c = session.close()
    assert (c.gaps, c.gap_samples, c.samples_in) == (1, 2048, 5 * 1024)
    assert c.samples_out == 7 * 1024 == sum(b.size for b in out.blocks)


def test_message_definitions_are_those_of_audio_common_msgs():
    # the MD5s real audio_capture publishers and rosbag announce
    assert m.definition(m.AUDIO_DATA)[1] == "f43a8e1b362b75baa741461b46adc7e0"
    assert m.definition(m.AUDIO_INFO)[1] == "9413d9b7029680d3b1db6ed0ae535f88"
    assert m.definition(m.AUDIO_DATA_STAMPED)[1] == "3cdd84a06846af0dca4d0434908f9d96"
    text, md5 = m.definition(m.AOI_TYPE)
    assert "float64 degrees" in text and "MSG: std_msgs/Header" in text and len(md5) == 32
    row = m.AoiRow(1_700_000_000_125_000_000, -12.5, 0.75, "coasting")
    assert m.aoi_row(m.aoi_bytes(row, "kinect")) == row


def test_without_waiting_for_the_aoi_the_beam_stays_close_to_the_offline_one(sample):
    """--max-wait 0 (the default, low latency): frames steered at once with the last AOI carried on at its rate,
    not the offline beam but close to it on the sample bag (measured 56.0 dB; 33.7 dB with the last AOI held)."""
    bag, take = sample
    out, counters = replay(bag, LiveConfig(method="ds-aoi"))
    got = np.concatenate(out.blocks)
    want = read_audio(take / "beams" / "ds-aoi.wav")[0].reshape(-1)
    snr = 10 * np.log10(np.sum(want**2) / np.sum((want - got) ** 2))
    assert counters.forced_frames > 100 and not np.array_equal(got, want)
    assert snr >= 45.0


def test_stamped_audio_and_raw_images_through_the_dispatcher():
    """AudioDataStamped chunks placed by their header stamps (a lost chunk zero-filled); an rgb8 Image is
    read as the BGR picture track reads."""
    from vbcli.bag.types import Messages, typestore_for
    from vbcli.live.node import bgr_image

    out = Collect()
    dispatcher = Dispatcher(LiveSession(LiveConfig(method="ds", header_stamps=True), out), Topics())
    t0, dt = 10**18, 64_000_000
    chunk = np.ones((1024, 4), "<i2").tobytes()
    for k in (0, 1, 2, 4, 5):  # chunk 3 lost; receive times all equal: only the headers tell
        dispatcher.handle("/kinect/audio", m.AUDIO_DATA_STAMPED, 5 * 10**18,
                          m.audio_bytes(chunk, True, t0 + k * dt, "kinect", k))
    c = dispatcher.close()
    assert (c.gaps, c.gap_samples, c.samples_out) == (1, 1024, 6 * 1024)
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 200  # red in RGB order
    store = typestore_for("ros1")
    msg = Messages(store, "ros1").image(t0, "cam", rgb, "rgb8")
    bgr = bgr_image(m.IMAGE, m.deserialize(store.serialize_ros1(msg, "sensor_msgs/msg/Image"), m.IMAGE), "x")
    assert bgr.shape == (4, 6, 3) and (bgr[..., 2] == 200).all() and (bgr[..., 0] == 0).all()


def test_the_beamformit_aoi_options_reach_the_stream_and_are_refused_for_other_methods(tmp_path):
    from click.testing import CliRunner

    from vbcli.cli import cli
    from vbcli.live.session import live_config

    cfg = tmp_path / "bfit.cfg"
    cfg.write_text("scroll_size = 125\nwindow_size = 250\n")
    config = live_config("beamformit-aoi", {"reference": 3, "output_gain": 0.5, "fractional": True, "config": str(cfg)},
                         "sign", {}, 1.0, "hold", 2.0, None, None, None, True, "auto", 1.0, False)
    session = LiveSession(config, Collect())
    session.audio(10**18, np.zeros((1024, 4), "<i2").tobytes(), "/a")
    stream = session.beam.stream
    assert (stream.reference, stream.gain, stream.fractional, stream.hop, stream.first_steer) == (2, 0.5, True,
                                                                                                   2000, 2000)
    assert session.beam.first_steer == 2000
    # the latency: one to two hops of 125 ms, + the Kinect's 12 samples, + the interpolator's 32
    assert session.beam_choices() == {"reference_channel": 3, "gain": 0.5, "latency_ms": [127.75, 252.75]}
    res = CliRunner().invoke(cli, ["live", "--method", "ds-aoi", "--output-gain", "2"])
    assert res.exit_code == 2 and "--output-gain does not apply to --method ds-aoi" in res.output, res.output
    res = CliRunner().invoke(cli, ["live", "--method", "beamformit-aoi", "--angle", "10"])
    assert res.exit_code == 2 and "--angle does not apply to --method beamformit-aoi" in res.output, res.output
