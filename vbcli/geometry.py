"""Array and camera geometry, and the one angle convention of vbeam.

Frames
------
* **Array frame** (metres): origin at the array's middle, ``x`` along the
  array toward the right of the camera image, ``y`` forward along the main
  response axis (MRA, broadside, = the camera's optical axis on a Kinect),
  ``z`` up.
* **Camera optical frame** (OpenCV): ``x`` right in the image, ``y`` down,
  ``z`` forward.

Angle of incidence (AOI)
------------------------
Degrees, measured from the MRA, **positive counter-clockwise seen from
above**, i.e. a target to the *left* of the MRA (left of the image centre)
has a positive AOI.  This is the ROS (REP 103) sense, the same as the PR2's
``head_pan_joint`` (positive pan = left), so ``head_pan + AOI`` is the target's
azimuth in the robot's base frame.  For a target out of the horizontal plane
the AOI is the cone angle that fixes the delays of a linear array:
``sin(AOI) = -d_x / |d|`` for a direction ``d`` in the array frame.

Delays
------
For a far-field (planar) source at AOI ``theta`` the arrival direction in the
array frame is ``u = (-sin theta, cos theta, 0)`` and microphone ``n`` hears
the wavefront ``tau_n = -(p_n - p_ref) . u / c`` seconds after the reference
microphone (positive: ``n`` lags the reference).  On a line array along ``x``
this is the paper's ``tau_n = Delta_n sin(theta) / c`` with
``Delta_n = x_n - x_ref``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vbcli.errors import GeometryError, described
from vbcli.fsio import read_text

DEFAULT_SPEED_OF_SOUND = 343.0


@dataclass(frozen=True)
class CameraMount:
    """Pose of the camera in the array frame.

    ``yaw_deg`` turns the optical axis counter-clockwise (left) from the MRA,
    ``pitch_deg`` tilts it up, ``roll_deg`` rolls the image clockwise as seen
    from behind the camera.  Default: co-located and aligned, as on a Kinect.
    """

    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def array_from_camera(self) -> np.ndarray:
        """3x3 rotation taking camera-optical-frame vectors to the array frame."""
        axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
        yaw, pitch, roll = (math.radians(a) for a in (self.yaw_deg, self.pitch_deg, self.roll_deg))
        rz = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1.0]]
        )
        rx = np.array(
            [[1.0, 0, 0], [0, math.cos(pitch), -math.sin(pitch)], [0, math.sin(pitch), math.cos(pitch)]]
        )
        ry = np.array(
            [[math.cos(roll), 0, math.sin(roll)], [0, 1.0, 0], [-math.sin(roll), 0, math.cos(roll)]]
        )
        return rz @ rx @ ry @ axes


NO_ARRAY_NAME = "none"  # the geometry of a take without audio: no microphones


@dataclass(frozen=True)
class ArrayGeometry:
    """Microphone positions (metres, array frame) in channel order (none: ``NO_ARRAY``, a take
    without audio or frames)."""

    name: str
    mics_m: tuple[tuple[float, float, float], ...]
    channel_names: tuple[str, ...]
    reference: int = 0
    speed_of_sound_m_s: float = DEFAULT_SPEED_OF_SOUND
    camera: CameraMount = field(default_factory=CameraMount)
    note: str = ""

    def __post_init__(self) -> None:
        if self.name == NO_ARRAY_NAME and not self.mics_m and not self.channel_names:
            return  # a take without audio (joints, poses only): no array to describe
        if len(self.mics_m) < 1:
            raise GeometryError(f"geometry {self.name!r} has no microphones")
        if len(self.channel_names) != len(self.mics_m):
            raise GeometryError(
                f"geometry {self.name!r}: {len(self.channel_names)} channel names for "
                f"{len(self.mics_m)} microphones"
            )
        if not 0 <= self.reference < len(self.mics_m):
            raise GeometryError(
                f"geometry {self.name!r}: reference microphone {self.reference} is not one of "
                f"0..{len(self.mics_m) - 1}"
            )
        if not self.speed_of_sound_m_s > 0:
            raise GeometryError(
                f"geometry {self.name!r}: speed of sound {self.speed_of_sound_m_s} m/s must be > 0"
            )

    @property
    def n_mics(self) -> int:
        return len(self.mics_m)

    @property
    def positions(self) -> np.ndarray:
        """``(n_mics, 3)`` positions in metres."""
        return np.asarray(self.mics_m, dtype=float)

    def reordered(self, order: list[int]) -> ArrayGeometry:
        """The same array with channels taken in ``order`` (0-based indices)."""
        if sorted(order) != list(range(self.n_mics)):
            raise GeometryError(
                f"channel order {[i + 1 for i in order]} is not a permutation of "
                f"1..{self.n_mics}",
                hint="give every channel number once, e.g. --channel-order 4,3,2,1",
            )
        return replace(
            self,
            mics_m=tuple(self.mics_m[i] for i in order),
            channel_names=tuple(self.channel_names[i] for i in order),
            reference=order.index(self.reference),
        )

    def with_speed_of_sound(self, c: float | None) -> ArrayGeometry:
        return self if c is None else replace(self, speed_of_sound_m_s=float(c))

    def to_dict(self) -> dict[str, object]:
        return {
            "name": self.name,
            "mics_m": [list(p) for p in self.mics_m],
            "channel_names": list(self.channel_names),
            "reference": self.reference,
            "speed_of_sound_m_s": self.speed_of_sound_m_s,
            "camera": {
                "translation_m": list(self.camera.translation_m),
                "yaw_deg": self.camera.yaw_deg,
                "pitch_deg": self.camera.pitch_deg,
                "roll_deg": self.camera.roll_deg,
            },
            "note": self.note,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], origin: str = "geometry") -> ArrayGeometry:
        try:
            mics = tuple(_triple(p) for p in _mapping(data, "the geometry")["mics_m"])
            names = tuple(str(n) for n in data.get("channel_names") or [f"ch{i + 1}" for i in range(len(mics))])
            cam = _mapping(data.get("camera") or {}, "camera")
            mount = CameraMount(
                translation_m=_triple(cam.get("translation_m", (0.0, 0.0, 0.0))),
                yaw_deg=_number(cam.get("yaw_deg", 0.0), "camera.yaw_deg"),
                pitch_deg=_number(cam.get("pitch_deg", 0.0), "camera.pitch_deg"),
                roll_deg=_number(cam.get("roll_deg", 0.0), "camera.roll_deg"),
            )
            return cls(
                name=str(data.get("name", origin)),
                mics_m=mics,
                channel_names=names,
                reference=_integer(data.get("reference", 0), "reference"),
                speed_of_sound_m_s=_number(data.get("speed_of_sound_m_s", DEFAULT_SPEED_OF_SOUND),
                                           "speed_of_sound_m_s"),
                camera=mount,
                note=str(data.get("note", "")),
            )
        except GeometryError as exc:
            raise GeometryError(f"{origin}: {exc.message}", hint=exc.hint) from exc
        except (KeyError, TypeError, ValueError) as exc:
            raise GeometryError(
                f"{origin}: not a valid array geometry ({described(exc)})",
                hint='expected {"mics_m": [[x, y, z], ...], "channel_names": [...], ...} in metres; '
                "see docs/format.md",
            ) from exc


def _mapping(value: Any, what: str) -> Any:
    if not isinstance(value, dict):
        raise TypeError(f"{what} is {type(value).__name__}, expected an object")
    return value


def _number(value: Any, what: str, finite: bool = True) -> float:
    """A (finite) number of a user's geometry or intrinsics (``ValueError`` naming ``what`` otherwise)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ValueError(f"{what} is {value!r}, expected a number")
    try:
        number = float(value)
    except ValueError:
        raise ValueError(f"{what} is {value!r}, expected a number") from None
    if finite and not math.isfinite(number):
        raise ValueError(f"{what} is {value!r}, expected a finite number")
    return number


def _integer(value: Any, what: str) -> int:
    number = _number(value, what)
    if number != int(number):
        raise ValueError(f"{what} is {value!r}, expected a whole number")
    return int(number)


def _triple(value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"position {value!r} is not a list of 2 or 3 coordinates")
    seq = list(value)
    if len(seq) == 2:
        seq.append(0.0)
    if len(seq) != 3:
        raise ValueError(f"position {value!r} does not have 2 or 3 coordinates")
    return (_number(seq[0], "x"), _number(seq[1], "y"), _number(seq[2], "z"))


KINECT = ArrayGeometry(
    name="kinect",
    mics_m=(
        (0.113, 0.02, 0.0),
        (-0.036, 0.02, 0.0),
        (-0.076, 0.02, 0.0),
        (-0.113, 0.02, 0.0),
    ),
    channel_names=("ch1", "ch2", "ch3", "ch4"),
    reference=0,
    note=(
        "Microsoft Kinect v1, libfreenect channel order; x toward the right of the RGB image "
        "(ch1, the lone microphone, on the image-right end), y along the optical axis (MRA)"
    ),
)

NO_ARRAY = ArrayGeometry(name=NO_ARRAY_NAME, mics_m=(), channel_names=(),
                         note="the take has no audio and no frames: no microphone array or camera is described")

PRESETS: dict[str, ArrayGeometry] = {"kinect": KINECT}


def load_geometry(spec: str | os.PathLike[str]) -> ArrayGeometry:
    """A preset name (``kinect``) or the path of a geometry JSON file."""
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.exists():
        raise GeometryError(
            f"geometry {text!r} is neither a preset nor an existing file",
            hint=f"use one of {', '.join(sorted(PRESETS))} or the path of a JSON file",
        )
    try:
        data = json.loads(read_text(path, "an array geometry (JSON)", GeometryError))
    except (OSError, json.JSONDecodeError) as exc:
        raise GeometryError(f"{path}: cannot read geometry JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise GeometryError(f"{path}: geometry JSON must be an object")
    return ArrayGeometry.from_dict(data, origin=str(path))


def parse_channel_order(text: str, n: int) -> list[int]:
    """``"4,3,2,1"`` (1-based) -> ``[3, 2, 1, 0]``."""
    try:
        order = [int(part) - 1 for part in text.split(",")]
    except ValueError as exc:
        raise GeometryError(f"channel order {text!r} is not a comma-separated list of numbers") from exc
    if sorted(order) != list(range(n)):
        raise GeometryError(f"channel order {text!r} is not a permutation of 1..{n}")
    return order


def arrival_direction(aoi_deg: np.ndarray | float) -> np.ndarray:
    """Unit vectors toward far-field sources at ``aoi_deg``: shape ``(..., 3)``."""
    theta = np.deg2rad(np.asarray(aoi_deg, dtype=float))
    return np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)], axis=-1)


def planar_delays(geometry: ArrayGeometry, aoi_deg: np.ndarray | float, c: float | None = None) -> np.ndarray:
    """Far-field arrival delays relative to the reference microphone.

    Args:
        geometry: the array.
        aoi_deg: AOI in degrees (vbeam convention), scalar or shape ``(T,)``.
        c: speed of sound in m/s (default: the geometry's).

    Returns:
        Seconds, shape ``(n_mics,)`` or ``(T, n_mics)``; positive = lags the
        reference microphone.
    """
    speed = geometry.speed_of_sound_m_s if c is None else c
    rel = geometry.positions - geometry.positions[geometry.reference]
    u = arrival_direction(aoi_deg)
    return -(u @ rel.T) / speed


def direction_to_aoi(direction: np.ndarray) -> np.ndarray:
    """AOI in degrees of direction vectors ``(..., 3)`` in the array frame."""
    d = np.asarray(direction, dtype=float)
    norm = np.linalg.norm(d, axis=-1)
    return np.rad2deg(np.arcsin(np.clip(-d[..., 0] / norm, -1.0, 1.0)))


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics (pixels) and distortion, as in sensor_msgs/CameraInfo."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = ()

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def horizontal_fov_deg(self) -> float:
        return math.degrees(2 * math.atan2(self.width / 2, self.fx))

    def to_dict(self) -> dict[str, object]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion_model": self.distortion_model,
            "distortion": list(self.distortion),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraIntrinsics:
        """Intrinsics from JSON data; ``ValueError``, ``KeyError`` or ``TypeError`` naming the field
        when one is missing or not a number (the image size: a whole one).  Values no camera has
        (fx <= 0, NaN) are for the caller to judge (``vbcli.vision.pipeline.check_intrinsics``)."""
        _mapping(data, "the intrinsics")
        distortion = data.get("distortion", ()) or ()
        if not isinstance(distortion, (list, tuple)):
            raise ValueError(f"distortion is {distortion!r}, expected a list of numbers")
        return cls(
            width=_integer(data["width"], "width"),
            height=_integer(data["height"], "height"),
            **{k: _number(data[k], k, finite=False) for k in ("fx", "fy", "cx", "cy")},
            distortion_model=str(data.get("distortion_model", "plumb_bob")),
            distortion=tuple(_number(v, "distortion", finite=False) for v in distortion),
        )


KINECT_RGB = CameraIntrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)


def pixel_to_ray(u: np.ndarray | float, v: np.ndarray | float, intr: CameraIntrinsics) -> np.ndarray:
    """Undistorted pixel coordinates -> rays ``(..., 3)`` in the camera optical frame."""
    uu = np.asarray(u, dtype=float)
    vv = np.asarray(v, dtype=float)
    return np.stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)], axis=-1)


def pixel_to_aoi(
    u: np.ndarray | float, v: np.ndarray | float, intr: CameraIntrinsics, mount: CameraMount | None = None
) -> np.ndarray:
    """AOI in degrees of undistorted pixels, through the camera mount."""
    rays = pixel_to_ray(u, v, intr)
    rot = (mount or CameraMount()).array_from_camera()
    return direction_to_aoi(rays @ rot.T)


def aoi_to_pixel_u(aoi_deg: np.ndarray | float, intr: CameraIntrinsics) -> np.ndarray:
    """Image column of a horizontal-plane target at ``aoi_deg`` (aligned mount)."""
    return intr.cx - intr.fx * np.tan(np.deg2rad(np.asarray(aoi_deg, dtype=float)))


def robot_azimuth_deg(aoi_deg: np.ndarray | float, head_pan_rad: np.ndarray | float) -> np.ndarray:
    """Target azimuth in the base frame (degrees, CCW from the base's x axis)."""
    return np.asarray(aoi_deg, dtype=float) + np.rad2deg(np.asarray(head_pan_rad, dtype=float))
