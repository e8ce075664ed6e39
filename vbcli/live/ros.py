"""The ROS 1 side of ``vbeam live``: the only module that imports rospy.

Every input is subscribed as ``rospy.AnyMsg`` (the serialised bytes: the node
reads audio_common_msgs, which Debian does not package, from their
definitions, and ``--record`` writes the bytes as received) and handed to the
``Dispatcher``.  Outputs are published from bytes serialised by
``vbcli.live.messages`` through a message class that carries the type's name,
full definition and MD5 (what a typed publisher announces), except the head
command, a ``trajectory_msgs/JointTrajectory`` from Debian's package.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vbcli.errors import LiveError, Terminated
from vbcli.live import messages as m
from vbcli.live.node import Dispatcher, Topics
from vbcli.live.session import Counters, LiveSession

LOG = logging.getLogger("vbcli.live")
NODE = "vbeam_live"


def _ros() -> Any:
    try:
        import rosgraph
        import rospy
    except ImportError as exc:
        raise LiveError(f"ROS 1's Python client library is not importable ({exc})",
                        hint="install ros-core python3-rospy (make install as root does), and make the venv see "
                        "/usr/lib/python3/dist-packages (make install writes a .pth for it)") from exc
    return rospy, rosgraph


@functools.cache
def raw_class(ros1_type: str) -> type:
    """A message class publishing pre-serialised bytes as ``ros1_type`` (its definition and MD5)."""
    import genpy

    text, md5 = m.definition(ros1_type)

    class Raw(genpy.Message):  # type: ignore[misc]
        __slots__ = ["_buff"]
        _type = ros1_type
        _md5sum = md5
        _full_text = text
        _has_header = False  # rospy must not rewrite a header's seq in the bytes

        def __init__(self, buff: bytes = b"") -> None:
            self._buff = buff

        def serialize(self, buff: Any) -> None:
            buff.write(self._buff)

        def deserialize(self, data: bytes) -> Raw:
            self._buff = data
            return self

    Raw.__name__ = ros1_type.replace("/", "_")
    return Raw


@dataclass(frozen=True)
class RosOptions:
    topics: Topics
    head_topic: str = "/head_traj_controller/command"
    audio_out_stamped: bool | None = None  # None: as the input
    timeout_s: float = 10.0  # the audio topic must appear and speak within this
    idle_exit_s: float | None = None  # stop when no audio came for this long (after the first)
    frame_id: str = "kinect"


def check_master(rosgraph: Any) -> str:
    uri = os.environ.get("ROS_MASTER_URI") or "http://localhost:11311"
    try:
        rosgraph.Master(f"/{NODE}", master_uri=uri).getPid()
    except Exception as exc:  # socket errors, refused connections, bad URIs
        raise LiveError(f"no ROS master at {uri} (ROS_MASTER_URI): {exc}",
                        hint="start one with `roscore` (or on the robot: check ROS_MASTER_URI and ROS_IP)") from exc
    return uri


class RosOutputs:
    """The session's outputs as ROS messages: ``~aoi``, ``~audio`` (+ latched ``~audio_info``), the head."""

    def __init__(self, rospy: Any, options: RosOptions, stamped: bool, rate_of: Callable[[], int],
                 extra: Any = None) -> None:
        self.rospy = rospy
        self.rate_of = rate_of
        self.options = options
        self.stamped = stamped
        self.extra = extra  # a Recorder: sees what is published
        audio_type = m.AUDIO_DATA_STAMPED if stamped else m.AUDIO_DATA
        self.aoi_pub = rospy.Publisher("~aoi", raw_class(m.AOI_TYPE), queue_size=100)
        self.audio_pub = rospy.Publisher("~audio", raw_class(audio_type), queue_size=1000)
        self.info_pub = rospy.Publisher("~audio_info", raw_class(m.AUDIO_INFO), queue_size=1, latch=True)
        self.head_pub: Any = None
        self._aoi_class, self._audio_class = raw_class(m.AOI_TYPE), raw_class(audio_type)
        self._seq = 0
        self._rate: int | None = None  # the beam's rate, known (and announced on ~audio_info) at its first block

    def enable_head(self) -> None:
        from trajectory_msgs.msg import JointTrajectory

        self.head_pub = self.rospy.Publisher(self.options.head_topic, JointTrajectory, queue_size=10)

    def aoi(self, row: m.AoiRow) -> None:
        self._seq += 1
        self.aoi_pub.publish(self._aoi_class(m.aoi_bytes(row, self.options.frame_id, self._seq)))
        if self.extra is not None:
            self.extra.aoi(row)

    def beam(self, stamp_ns: int, samples: np.ndarray) -> None:
        if self._rate is None:
            self._rate = self.rate_of()
            self.info_pub.publish(raw_class(m.AUDIO_INFO)(m.audio_info_bytes(1, self._rate)))
        pcm = m.beam_pcm16(samples)
        self.audio_pub.publish(self._audio_class(m.audio_bytes(pcm.tobytes(), self.stamped, stamp_ns,
                                                               self.options.frame_id)))
        if self.extra is not None:
            self.extra.beam(stamp_ns, pcm, self._rate)  # the samples published, as published

    def head(self, stamp_ns: int, position_rad: float, duration_s: float) -> None:
        if self.head_pub is None:
            return
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        msg = JointTrajectory()
        msg.header.stamp = self.rospy.Time(0)  # start now
        msg.joint_names = ["head_pan_joint"]
        point = JointTrajectoryPoint()
        point.positions = [float(position_rad)]
        point.velocities = [0.0]
        point.time_from_start = self.rospy.Duration.from_sec(float(duration_s))
        msg.points = [point]
        self.head_pub.publish(msg)


def _wait_for_topic(rosgraph: Any, topic: str, timeout_s: float, stop: Callable[[], bool]) -> str:
    """The type of ``topic`` once a publisher announces it; a ``LiveError`` naming what is published after
    ``timeout_s``."""
    master = rosgraph.Master(f"/{NODE}")
    deadline = time.monotonic() + timeout_s
    while True:
        published = dict(master.getPublishedTopics("/"))
        if topic in published or stop():
            return str(published.get(topic, ""))
        if time.monotonic() > deadline:
            names = ", ".join(sorted(published)) or "none"
            raise LiveError(f"topic {topic} did not appear within {timeout_s:g} s (--timeout); published: {names}",
                            hint="start the driver (audio_capture, the camera) or give the right --audio-topic")
        time.sleep(0.05)


def run_node(session: LiveSession, options: RosOptions, servo: bool, recorder: Any = None,
             on_start: Callable[[], None] | None = None) -> Counters:
    """Run the node until Ctrl-C, SIGTERM (``Terminated``, re-raised after the flush) or ``idle_exit_s``."""
    rospy, rosgraph = _ros()
    uri = check_master(rosgraph)
    rospy.init_node(NODE, disable_signals=True)
    topics = options.topics
    stop = threading.Event()
    failure: list[BaseException] = []
    last_audio = [0.0]
    state: dict[str, Any] = {"outputs": None}
    dispatcher = Dispatcher(session, topics, recorder)

    def open_outputs(stamped: bool) -> RosOutputs:
        outputs = RosOutputs(rospy, options, stamped, lambda: session.fmt.rate if session.fmt else 16000, recorder)
        if servo:
            outputs.enable_head()
        session.outputs = outputs
        state["outputs"] = outputs
        return outputs

    if options.audio_out_stamped is not None:  # known now: publish from the start (recorders can subscribe)
        open_outputs(options.audio_out_stamped)

    def callback(msg: Any, topic: str) -> None:
        if stop.is_set():
            return
        try:
            receive = rospy.get_rostime()
            msgtype = msg._connection_header["type"]
            if topic == topics.audio:
                if msgtype not in (m.AUDIO_DATA, m.AUDIO_DATA_STAMPED):
                    raise LiveError(f"topic {topics.audio} carries {msgtype}, not audio_common_msgs/AudioData or "
                                    "AudioDataStamped", hint="give the audio topic with --audio-topic")
                if state["outputs"] is None:
                    with dispatcher.lock:
                        if state["outputs"] is None:
                            open_outputs(msgtype == m.AUDIO_DATA_STAMPED)
                while receive.is_zero() and not stop.is_set():  # /clock not yet received (use_sim_time)
                    time.sleep(0.001)
                    receive = rospy.get_rostime()
                last_audio[0] = time.monotonic()
            dispatcher.handle(topic, msgtype, int(receive.to_nsec()), msg._buff)
        except Exception as exc:  # reported by the main thread
            failure.append(exc)
            stop.set()

    # subscribed before the topics exist: nothing a publisher sends once connected is missed
    # frames: a queue of 2 s at 15 fps (a detector slower than the camera drops the oldest, rospy's rule);
    # audio and the small topics: long queues, nothing dropped
    # (inside the try: a Ctrl-C as soon as the master lists the subscriptions is the normal end too)
    subs: list[Any] = []
    terminated: BaseException | None = None
    try:
        for t in topics.inputs(record=recorder is not None):
            subs.append(rospy.Subscriber(t, rospy.AnyMsg, callback, callback_args=t,
                                         queue_size=30 if t == topics.image else 1000, buff_size=1 << 24))
        LOG.info("vbeam_live on %s: %s -> %s/aoi, %s/audio", uri, ", ".join(topics.inputs(recorder is not None)),
                 rospy.get_name(), rospy.get_name())
        if on_start is not None:
            on_start()
        start = time.monotonic()
        _wait_for_topic(rosgraph, topics.audio, options.timeout_s, stop.is_set)
        while not stop.is_set() and not rospy.is_shutdown():
            time.sleep(0.05)
            now = time.monotonic()
            if not last_audio[0] and now - start > options.timeout_s:
                raise LiveError(f"{topics.audio}: no audio message within {options.timeout_s:g} s (--timeout)",
                                hint="is the driver publishing? check with rostopic hz " + topics.audio)
            if options.idle_exit_s is not None and last_audio[0] and now - last_audio[0] > options.idle_exit_s:
                LOG.info("no audio for %.1f s: stopping", options.idle_exit_s)
                break
    except Terminated as exc:
        terminated = exc
    except LiveError:
        rospy.signal_shutdown("error")
        raise
    except KeyboardInterrupt:
        LOG.info("interrupted: stopping")
    finally:
        stop.set()
        for sub in subs:
            sub.unregister()
    if failure:
        rospy.signal_shutdown("error")
        raise failure[0]
    counters = dispatcher.close()
    time.sleep(0.3)  # let the last messages go out before the connections close
    rospy.signal_shutdown("done")
    if terminated is not None:
        raise terminated
    return counters
