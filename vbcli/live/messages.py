"""The node's message types, from their definitions: (de)serialised with rosbags, as in bags.

audio_common_msgs is not packaged in Debian: its types are known from their
definitions (``vbcli.bag.types.AUDIO_MSGS``), as the bag code knows them, so
the node reads the bytes a real ``audio_capture`` sends and publishes bytes
that real subscribers accept (same definition, same MD5).  ``vbeam_msgs/AOI``
is vbeam's own type (docs/live.md).  ``definition(type)`` gives a ROS 1 type's
full text and MD5 (as genmsg computes them), which is what a publisher
announces.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys import get_types_from_msg

from vbcli.bag.types import typestore_for

AOI_TYPE = "vbeam_msgs/AOI"
AOI_DEFINITION = """\
# The target's angle of incidence (AOI) at the microphone array, from one camera frame.
# header.stamp: the camera frame's time; header.frame_id: the array's name (geometry).
std_msgs/Header header
# degrees from the array's main response axis, + = left (counter-clockwise seen from above); NaN when lost
float64 degrees
# the tracker's confidence, 0..1
float32 confidence
# tracked (a detection was used), coasting (predicted) or lost
string state
"""

AUDIO_DATA = "audio_common_msgs/AudioData"
AUDIO_DATA_STAMPED = "audio_common_msgs/AudioDataStamped"
AUDIO_INFO = "audio_common_msgs/AudioInfo"
JOINT_STATE = "sensor_msgs/JointState"
COMPRESSED_IMAGE = "sensor_msgs/CompressedImage"
IMAGE = "sensor_msgs/Image"
CAMERA_INFO = "sensor_msgs/CameraInfo"
TF_MESSAGE = "tf2_msgs/TFMessage"


def beam_pcm16(samples: np.ndarray) -> np.ndarray:
    """Float beam samples (full scale 1.0) -> the little-endian 16-bit PCM ``~audio`` carries."""
    return np.clip(np.rint(samples * 32768.0), -32768, 32767).astype("<i2")


def store_name(ros1_type: str) -> str:
    """``pkg/Type`` -> rosbags' ``pkg/msg/Type``."""
    pkg, _, name = ros1_type.partition("/")
    return f"{pkg}/msg/{name}"


@functools.cache
def _store() -> Any:
    store = typestore_for("ros1")
    if store_name(AOI_TYPE) not in store.fielddefs:
        store.register(get_types_from_msg(AOI_DEFINITION, store_name(AOI_TYPE)))
    return store


@functools.cache
def definition(ros1_type: str) -> tuple[str, str]:
    """(full message text with its dependencies, MD5) of a ROS 1 type."""
    text, md5 = _store().generate_msgdef(store_name(ros1_type))
    return str(text), str(md5)


def deserialize(raw: bytes | memoryview, ros1_type: str) -> Any:
    return _store().deserialize_ros1(bytes(raw), store_name(ros1_type))


def serialize(msg: Any, ros1_type: str) -> bytes:
    return bytes(_store().serialize_ros1(msg, store_name(ros1_type)))


def _t(name: str) -> Any:
    return _store().types[store_name(name)]


def stamp_of(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _header(stamp_ns: int, frame_id: str, seq: int) -> Any:
    time = _store().types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                                          nanosec=int(stamp_ns % 1_000_000_000))
    return _t("std_msgs/Header")(seq=seq, stamp=time, frame_id=frame_id)


@dataclass(frozen=True)
class AoiRow:
    """One row of the AOI timeline (a camera frame), as ``vbeam track`` writes it and the node publishes it."""

    stamp_ns: int
    degrees: float
    confidence: float
    state: str


def aoi_bytes(row: AoiRow, frame_id: str, seq: int = 0) -> bytes:
    msg = _t(AOI_TYPE)(header=_header(row.stamp_ns, frame_id, seq), degrees=float(row.degrees),
                       confidence=float(row.confidence), state=row.state)
    return serialize(msg, AOI_TYPE)


def aoi_row(raw: bytes | memoryview) -> AoiRow:
    msg = deserialize(raw, AOI_TYPE)
    return AoiRow(stamp_of(msg), float(msg.degrees), float(msg.confidence), str(msg.state))


def audio_bytes(payload: bytes, stamped: bool, stamp_ns: int = 0, frame_id: str = "", seq: int = 0) -> bytes:
    data = _t(AUDIO_DATA)(data=np.frombuffer(payload, dtype=np.uint8))
    if not stamped:
        return serialize(data, AUDIO_DATA)
    return serialize(_t(AUDIO_DATA_STAMPED)(header=_header(stamp_ns, frame_id, seq), audio=data), AUDIO_DATA_STAMPED)


def audio_info_bytes(channels: int, rate: int, sample_format: str = "S16LE", coding: str = "wave") -> bytes:
    msg = _t(AUDIO_INFO)(channels=channels, sample_rate=rate, sample_format=sample_format, bitrate=0,
                         coding_format=coding)
    return serialize(msg, AUDIO_INFO)


def audio_payload(msg: Any, ros1_type: str) -> np.ndarray:
    """The chunk's bytes of an AudioData or AudioDataStamped message."""
    return np.asarray(msg.audio.data if ros1_type == AUDIO_DATA_STAMPED else msg.data, dtype=np.uint8)

