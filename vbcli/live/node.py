"""Serialised ROS 1 messages -> the session: what the node does with each message, without rospy.

``Dispatcher.handle(topic, type, receive_ns, raw)`` is called with the bytes a
subscriber received (or a bag holds: the tests and the benchmark replay bags
through it); it deserialises them with the bag code's definitions
(``vbcli.live.messages``) and calls the session under a lock, except for the
detector, which runs outside it so that audio keeps flowing while a frame is
analysed.  ``Recorder`` sees every message first when ``--record`` is given.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from vbcli.bag.frames import image_array
from vbcli.bag.sinks.camera import intrinsics as camera_info_intrinsics
from vbcli.errors import BagError
from vbcli.geometry import CameraIntrinsics
from vbcli.live import messages as m
from vbcli.live.session import LiveSession

LOG = logging.getLogger("vbcli.live")


@dataclass(frozen=True)
class Topics:
    audio: str = "/kinect/audio"
    audio_info: str = "/kinect/audio_info"
    image: str = "/head_mount_kinect/rgb/image_raw/compressed"
    camera_info: str = "/head_mount_kinect/rgb/camera_info"
    joints: str = "/joint_states"
    tf: str = "/tf"  # only recorded (--record: the take's base pose), not used by the beam or the servo

    def inputs(self, record: bool = False) -> list[str]:
        """The topics to subscribe to; ``tf`` only when the messages are recorded."""
        tf = (self.tf,) if record else ()
        return [t for t in (self.audio, self.audio_info, self.image, self.camera_info, self.joints, *tf) if t]


class MessageLog(Protocol):
    def message(self, topic: str, msgtype: str, receive_ns: int, raw: bytes) -> None: ...


def bgr_image(msgtype: str, msg: Any, where: str) -> np.ndarray:
    """A CompressedImage or Image message -> the BGR picture ``vbeam track`` reads from the take."""
    if msgtype == m.COMPRESSED_IMAGE:
        image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise BagError(f"{where}: the {msg.format!r} image does not decode")
        return np.asarray(image)
    arr = image_array(msg, where)
    if arr.dtype != np.uint8:
        arr = (arr >> 8).astype(np.uint8) if arr.dtype == np.uint16 else cv2.convertScaleAbs(arr)
    if arr.ndim == 2:
        return np.asarray(cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR))
    return np.asarray(arr[..., :3]) if arr.shape[2] == 4 else arr


class Dispatcher:
    """Routes each message to the session by its topic and type."""

    def __init__(self, session: LiveSession, topics: Topics, log: MessageLog | None = None) -> None:
        self.session = session
        self.topics = topics
        self.log = log
        self.lock = threading.Lock()
        self.frames_seen = 0

    def handle(self, topic: str, msgtype: str, receive_ns: int, raw: bytes) -> None:
        if self.log is not None:
            with self.lock:
                self.log.message(topic, msgtype, receive_ns, raw)
        if topic == self.topics.tf:
            return
        if topic == self.topics.image:
            self._image(msgtype, raw, topic)
            return
        msg = m.deserialize(raw, msgtype)
        with self.lock:
            if topic == self.topics.audio:
                header = msgtype == m.AUDIO_DATA_STAMPED and self.session.config.header_stamps
                self.session.audio(m.stamp_of(msg) if header else receive_ns, m.audio_payload(msg, msgtype), topic,
                                   header)
            elif topic == self.topics.audio_info:
                self.session.audio_info(msg, topic)
            elif topic == self.topics.camera_info:
                self.session.camera_info(CameraIntrinsics.from_dict(camera_info_intrinsics(msg)), topic)
            elif topic == self.topics.joints:
                self.session.joints(m.stamp_of(msg), list(msg.name), msg.position)

    def _image(self, msgtype: str, raw: bytes, topic: str) -> None:
        msg = m.deserialize(raw, msgtype)
        self.frames_seen += 1
        where = f"{topic} frame {self.frames_seen}"
        image = bgr_image(msgtype, msg, where)
        dets = self.session.detect(image)
        with self.lock:
            self.session.frame(m.stamp_of(msg), int(image.shape[1]), int(image.shape[0]), dets, where)

    def close(self) -> Any:
        with self.lock:
            return self.session.close()
