"""``vbeam live --record`` without ROS: the sample bag's messages through the dispatcher and the recorder."""

import numpy as np
import pytest

from tests.live.replay import messages
from vbcli.audio import read_audio
from vbcli.errors import OutputExistsError
from vbcli.live import messages as m
from vbcli.live.node import Dispatcher, Topics
from vbcli.live.record import Recorder
from vbcli.live.session import LiveConfig, LiveSession
from vbcli.take import TABLES, Take, read_table


class ToRecorder:
    """The node's outputs as RosOutputs hands them to the recorder (without publishing)."""

    def __init__(self):
        self.recorder = None
        self.session = None

    def aoi(self, row):
        self.recorder.aoi(row)

    def beam(self, stamp_ns, samples):
        self.recorder.beam(stamp_ns, m.beam_pcm16(samples), self.session.rate)  # as RosOutputs does

    def head(self, stamp_ns, position_rad, duration_s):
        pass


def record(bag, out, topics):
    outputs = ToRecorder()
    session = LiveSession(LiveConfig(method="ds-aoi", max_wait_s=1.0), outputs)
    outputs.session = session
    recorder = Recorder(out, False, session, topics)
    outputs.recorder = recorder
    dispatcher = Dispatcher(session, topics, recorder)
    subscribed = set(topics.inputs(record=True))
    for topic, msgtype, t, raw in messages(bag):
        if topic in subscribed:
            dispatcher.handle(topic, msgtype, t, raw)
    return recorder.finish(dispatcher.close())


def test_the_recorded_take_has_the_base_pose_extract_makes_of_the_bag(sample, tmp_path):
    bag, take = sample
    rec = Take.open(record(bag, tmp_path / "rec", Topics()))
    assert rec.manifest.streams.base_pose is not None
    want = read_table(take / "base_pose.csv", TABLES["base_pose"])
    got = read_table(tmp_path / "rec" / "base_pose.csv", TABLES["base_pose"])
    assert len(want["stamp_ns"]) > 100
    for column in want:
        np.testing.assert_array_equal(got[column], want[column])
    # the rest of the take is the live session's: its beam and AOI, the audio as extract reads it
    assert set(rec.manifest.streams.beams) == {"live-ds-aoi"}
    offline, offline_rate = read_audio(take / "beams" / "ds-aoi.wav")
    live, live_rate = read_audio(tmp_path / "rec" / "beams" / "live-ds-aoi.wav")
    assert live_rate == offline_rate
    assert live.size == offline.size
    assert np.max(np.abs(live - offline)) <= 1.0 / 32768  # the same beam, as 16-bit PCM
    assert (tmp_path / "rec.bag").is_file()


def test_without_the_tf_topic_the_take_has_no_base_pose_and_tf_is_not_subscribed(sample, tmp_path):
    bag, _ = sample
    topics = Topics(tf="")
    assert "/tf" not in topics.inputs(record=True)
    assert "/tf" not in Topics().inputs() and "/tf" in Topics().inputs(record=True)
    rec = Take.open(record(bag, tmp_path / "rec", topics))
    assert rec.manifest.streams.base_pose is None
    assert rec.manifest.streams.audio is not None


def test_tf_messages_reach_only_the_recorder(sample):
    """A TFMessage the node cannot even decode is recorded as received and never decoded."""

    class Log:
        def __init__(self):
            self.seen = []

        def message(self, topic, msgtype, receive_ns, raw):
            self.seen.append((topic, raw))

    log = Log()
    dispatcher = Dispatcher(LiveSession(LiveConfig(method="ds-aoi"), ToRecorder()), Topics(), log)
    dispatcher.handle("/tf", "tf2_msgs/TFMessage", 1, b"\x01\x02")
    assert log.seen == [("/tf", b"\x01\x02")]


def test_an_existing_record_folder_is_not_written_over(sample, tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "mine.txt").write_text("keep")
    with pytest.raises(OutputExistsError):
        Recorder(tmp_path / "rec", False, LiveSession(LiveConfig(), ToRecorder()), Topics())
    assert (tmp_path / "rec" / "mine.txt").read_text() == "keep"
