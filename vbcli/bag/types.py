"""ROS message types for vbeam's bags: the standard stores plus audio_common_msgs.

Facts: docs/testbed.md (audio_common_msgs definitions, PR2 topics).
"""

from __future__ import annotations

import functools
from typing import Any, Literal

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

BagFormat = Literal["ros1", "ros2-sqlite3", "ros2-mcap"]

AUDIO_MSGS = {
    "audio_common_msgs/msg/AudioData": "uint8[] data\n",
    "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio\n",
    "audio_common_msgs/msg/AudioInfo": (
        "uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\nstring coding_format\n"
    ),
}

AUDIO_DATA = "audio_common_msgs/msg/AudioData"
AUDIO_DATA_STAMPED = "audio_common_msgs/msg/AudioDataStamped"
AUDIO_INFO = "audio_common_msgs/msg/AudioInfo"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
# a message's serialised bytes: a view into the bag's memory map for indexed ROS 1 bags and MCAP
Raw = bytes | memoryview


@functools.cache
def typestore_for(ros: Literal["ros1", "ros2"]) -> Typestore:
    """Noetic (ROS 1) or Humble (ROS 2) typestore with audio_common_msgs registered."""
    store = get_typestore(Stores.ROS1_NOETIC if ros == "ros1" else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in AUDIO_MSGS.items():
        types.update(get_types_from_msg(text, name))
    if TF_MESSAGE not in store.fielddefs:
        types.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", TF_MESSAGE))
    store.register(types)
    return store


def ros_of(fmt: str) -> Literal["ros1", "ros2"]:
    return "ros1" if fmt == "ros1" else "ros2"


class Messages:
    """Builders for the messages a PR2 with a head Kinect records."""

    def __init__(self, store: Typestore, ros: Literal["ros1", "ros2"]) -> None:
        self.store = store
        self.ros = ros
        self._seq = 0

    def _t(self, name: str) -> Any:
        return self.store.types[name]

    def time(self, stamp_ns: int) -> Any:
        return self._t("builtin_interfaces/msg/Time")(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        if self.ros == "ros1":
            self._seq += 1
            return self._t("std_msgs/msg/Header")(seq=self._seq, stamp=self.time(stamp_ns), frame_id=frame_id)
        return self._t("std_msgs/msg/Header")(stamp=self.time(stamp_ns), frame_id=frame_id)

    def audio_data(self, payload: bytes) -> Any:
        import numpy as np

        return self._t(AUDIO_DATA)(data=np.frombuffer(payload, dtype=np.uint8))

    def audio_data_stamped(self, stamp_ns: int, payload: bytes, frame_id: str = "") -> Any:
        return self._t(AUDIO_DATA_STAMPED)(header=self.header(stamp_ns, frame_id), audio=self.audio_data(payload))

    def audio_info(self, channels: int, sample_rate: int, sample_format: str = "S16LE",
                   coding_format: str = "wave", bitrate: int = 0) -> Any:
        return self._t(AUDIO_INFO)(
            channels=channels, sample_rate=sample_rate, sample_format=sample_format,
            bitrate=bitrate, coding_format=coding_format,
        )

    def compressed_image(self, stamp_ns: int, frame_id: str, payload: bytes, fmt: str = "jpeg") -> Any:
        import numpy as np

        return self._t(COMPRESSED_IMAGE)(
            header=self.header(stamp_ns, frame_id), format=fmt, data=np.frombuffer(payload, dtype=np.uint8)
        )

    def image(self, stamp_ns: int, frame_id: str, array: Any, encoding: str) -> Any:
        import numpy as np

        arr = np.ascontiguousarray(array)
        height, width = arr.shape[:2]
        return self._t(IMAGE)(
            header=self.header(stamp_ns, frame_id), height=height, width=width, encoding=encoding,
            is_bigendian=0, step=arr.strides[0], data=arr.view(np.uint8).reshape(-1),
        )

    def camera_info(self, stamp_ns: int, frame_id: str, width: int, height: int, fx: float, fy: float,
                    cx: float, cy: float, distortion: tuple[float, ...] = (0.0,) * 5,
                    distortion_model: str = "plumb_bob") -> Any:
        import numpy as np

        k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=float)
        r = np.eye(3).reshape(-1)
        p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=float)
        roi = self._t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        fields = {"header": self.header(stamp_ns, frame_id), "height": height, "width": width,
                  "distortion_model": distortion_model, "binning_x": 0, "binning_y": 0, "roi": roi}
        if self.ros == "ros1":
            fields.update(D=np.asarray(distortion, float), K=k, R=r, P=p)
        else:
            fields.update(d=np.asarray(distortion, float), k=k, r=r, p=p)
        return self._t(CAMERA_INFO)(**fields)

    def joint_state(self, stamp_ns: int, names: list[str], positions: list[float],
                    velocities: list[float] | None = None) -> Any:
        import numpy as np

        return self._t(JOINT_STATE)(
            header=self.header(stamp_ns, ""), name=list(names),
            position=np.asarray(positions, float),
            velocity=np.asarray(velocities if velocities is not None else [], float),
            effort=np.zeros(0, float),
        )

    def tf(self, stamp_ns: int, parent: str, child: str, x: float, y: float, z: float, yaw: float) -> Any:
        import math

        t = self._t
        transform = t("geometry_msgs/msg/Transform")(
            translation=t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z),
            rotation=t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )
        stamped = t("geometry_msgs/msg/TransformStamped")(
            header=self.header(stamp_ns, parent), child_frame_id=child, transform=transform
        )
        return t(TF_MESSAGE)(transforms=[stamped])
