"""The simulated HRI testbed: room, loudspeakers, robot path and the four conditions.

Room frame (metres): origin at a floor corner, ``x`` along the robot's path,
``y`` toward the target loudspeaker, ``z`` up.  At head pan 0 the robot faces
``+y``, so its left is ``-x`` and the image right is ``+x``.  Azimuths are
counter-clockwise from ``+x``; the MRA azimuth is ``pi/2 + head_pan``.

Every parameter and where it comes from is listed in ``docs/simulation.md``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

TRAIN_SCENE_SCHEMA = "vbeam.train-scene"  # truth/scene.json of vbeam simulate --train
#: The paper's mean |AOI| (section 5), deg: head fixed at 0 deg (the NST conditions) and with visual
#: servoing (VbST).
PAPER_MEAN_ABS_AOI_DEG = {"NST": 15.7, "VbST": 4.5}
PAPER_SERVO_MEAN_ABS_AOI_DEG = 4.5


@dataclass(frozen=True)
class Motion:
    """Periodic sideways base motion P1 -> P3 -> P1 with a trapezoidal velocity profile."""

    vmax_m_s: float = 0.45  # paper, section 2.1
    accel_m_s2: float = 0.5  # PR2 base: accelerations ~0.5 m/s^2 are typical of move_base configs
    dwell_s: float = 0.0  # stop at each end (the paper names none)
    span_m: float = 0.0  # P1-P3 distance; 0 = derive from the paper's mean |AOI|

    def ramp_s(self) -> float:
        return self.vmax_m_s / self.accel_m_s2

    def leg_s(self, span: float) -> float:
        """Duration of one leg P1 -> P3 (s) for a given span (m)."""
        ramp_dist = self.vmax_m_s * self.ramp_s()
        if span >= ramp_dist:
            return 2 * self.ramp_s() + (span - ramp_dist) / self.vmax_m_s
        return 2 * math.sqrt(span / self.accel_m_s2)  # triangular profile

    def offset(self, t: np.ndarray, span: float) -> tuple[np.ndarray, np.ndarray]:
        """Base position relative to P2 (m, +x) and velocity (m/s) at times ``t`` (s).

        The run starts at P1 (``-span/2``) at rest and moves toward P3.
        """
        t = np.asarray(t, dtype=float)
        leg = self.leg_s(span)
        period = 2 * (leg + self.dwell_s)
        tau = np.mod(t, period)
        forward = tau < leg + self.dwell_s
        local = np.where(forward, tau, tau - leg - self.dwell_s)
        local = np.minimum(local, leg)
        s, v = _trapezoid(local, span, self.vmax_m_s, self.accel_m_s2, leg)
        pos = np.where(forward, -span / 2 + s, span / 2 - s)
        vel = np.where(forward, v, -v)
        return pos, vel


def _trapezoid(t: np.ndarray, span: float, vmax: float, accel: float, leg: float) -> tuple[np.ndarray, np.ndarray]:
    """Distance and speed along one leg of a trapezoidal (or triangular) profile."""
    ramp = min(vmax / accel, leg / 2)
    vpeak = accel * ramp
    cruise = leg - 2 * ramp
    s = np.empty_like(t)
    v = np.empty_like(t)
    a = t < ramp
    s[a] = 0.5 * accel * t[a] ** 2
    v[a] = accel * t[a]
    b = (~a) & (t < ramp + cruise)
    s[b] = 0.5 * accel * ramp**2 + vpeak * (t[b] - ramp)
    v[b] = vpeak
    c = ~(a | b)
    rem = np.maximum(leg - t[c], 0.0)
    s[c] = span - 0.5 * accel * rem**2
    v[c] = accel * rem
    return s, v


def mean_abs_aoi_deg(span: float, distance: float, motion: Motion, samples: int = 20001) -> float:
    """Time-average of |AOI| over one period, head fixed at 0 (degrees)."""
    leg = motion.leg_s(span)
    period = 2 * (leg + motion.dwell_s)
    t = np.linspace(0.0, period, samples, endpoint=False)
    x, _ = motion.offset(t, span)
    return float(np.mean(np.degrees(np.abs(np.arctan2(x, distance)))))


def span_for_mean_aoi(target_deg: float, distance: float, motion: Motion) -> float:
    """The P1-P3 span (m) whose head-fixed mean |AOI| is ``target_deg`` (bisection)."""
    lo, hi = 0.01, 20.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mean_abs_aoi_deg(mid, distance, motion) < target_deg:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the room (centre x, y; floor-standing from z0 to z1), RGB colour."""

    name: str
    x: float
    y: float
    w: float  # along x
    d: float  # along y
    z0: float
    z1: float
    rgb: tuple[int, int, int]


@dataclass(frozen=True)
class Scene:
    """Everything fixed about a simulated run except the speech material and the seed."""

    room_m: tuple[float, float, float] = (8.0, 6.0, 3.0)
    rt60_s: float = 0.5
    path_y_m: float = 1.6  # the line the base moves along
    p2_x_m: float = 4.0
    head_height_m: float = 1.3  # Kinect height on the PR2 head (about 1.3-1.4 m; docs/simulation.md)
    pan_axis_to_array_m: float = 0.10  # Kinect sits ~10 cm in front of the pan axis on the PR2 head
    target_distance_m: float = 2.0  # paper, section 2.2: 2 m from P2
    speaker_centre_z_m: float = 1.15  # TANNOY 501a box on a stand, its centre
    speaker_size_m: tuple[float, float, float] = (0.27, 0.27, 0.40)  # w, d, h
    sign_across_flats_m: float = 0.30
    noise1_m: tuple[float, float, float] = (1.3, 4.8, 1.2)
    noise2_m: tuple[float, float, float] = (6.9, 4.3, 1.2)
    robot_noise_offset_m: tuple[float, float, float] = (0.0, -0.15, -0.75)  # from the array: torso/base
    motion: Motion = field(default_factory=Motion)
    head_servo: bool = False
    noise_sources: int = 1
    snr_db: float = 5.0  # paper, section 2.2
    pause_s: float = 5.0  # paper, section 2.2
    lead_in_s: float = 1.0
    tail_s: float = 1.0
    fps: float = 15.0
    jpeg_quality: int = 85
    target_marker: str = "sign"  # "sign" or "aruco"
    speech_level_dbfs: float = -26.0  # active speech at the reference mic
    robot_fan_dbfs: float = -52.0  # robot fans at the reference mic, always on
    robot_motion_dbfs: float = -42.0  # motor whine + wheel rumble at the reference mic at vmax
    robot_noise: bool = True

    @property
    def target_xyz(self) -> tuple[float, float, float]:
        """Centre of the speech loudspeaker."""
        return (self.p2_x_m, self.path_y_m + self.pan_axis_to_array_m + self.target_distance_m,
                self.speaker_centre_z_m)

    @property
    def sign_centre_xyz(self) -> tuple[float, float, float]:
        x, y, _ = self.target_xyz
        top = self.speaker_centre_z_m + self.speaker_size_m[2] / 2
        return (x, y - self.speaker_size_m[1] / 2 + 0.02, top + 0.02 + self.sign_across_flats_m / 2)

    @property
    def span_m(self) -> float:
        if self.motion.span_m > 0:
            return self.motion.span_m
        return span_for_mean_aoi(PAPER_MEAN_ABS_AOI_DEG["NST"], self.target_distance_m, self.motion)

    def noise_positions(self) -> list[tuple[float, float, float]]:
        return [self.noise1_m, self.noise2_m][: self.noise_sources]

    def boxes(self) -> list[Box]:
        """Loudspeaker boxes and clutter for the camera (speech speaker first)."""
        x, y, zc = self.target_xyz
        w, d, h = self.speaker_size_m
        out = [
            Box("speech_speaker", x, y, w, d, zc - h / 2, zc + h / 2, (38, 36, 40)),
            Box("speech_stand", x, y, 0.06, 0.06, 0.0, zc - h / 2, (70, 70, 75)),
        ]
        for i, (nx, ny, nz) in enumerate(self.noise_positions()):
            out.append(Box(f"noise{i + 1}_speaker", nx, ny, w, d, nz - h / 2, nz + h / 2, (30, 30, 34)))
            out.append(Box(f"noise{i + 1}_stand", nx, ny, 0.06, 0.06, 0.0, nz - h / 2, (70, 70, 75)))
        out += [
            Box("table", 2.6, 5.3, 1.2, 0.7, 0.0, 0.74, (120, 84, 52)),
            Box("chair", 5.6, 5.4, 0.45, 0.45, 0.0, 0.9, (60, 90, 140)),
            Box("cabinet", 7.6, 2.6, 0.6, 1.0, 0.0, 1.8, (200, 198, 190)),
            Box("plant", 0.5, 3.0, 0.4, 0.4, 0.0, 1.4, (40, 120, 50)),
            Box("boxes", 5.0, 5.7, 0.6, 0.5, 0.0, 0.5, (170, 140, 95)),
        ]
        return out

    def to_dict(self) -> dict[str, object]:
        data = asdict(self)
        data["derived"] = {
            "span_m": self.span_m,
            "p1_x_m": self.p2_x_m - self.span_m / 2,
            "p3_x_m": self.p2_x_m + self.span_m / 2,
            "leg_s": self.motion.leg_s(self.span_m),
            "head_fixed_mean_abs_aoi_deg": mean_abs_aoi_deg(self.span_m, self.target_distance_m, self.motion),
            "target_xyz_m": list(self.target_xyz),
            "sign_centre_xyz_m": list(self.sign_centre_xyz),
        }
        return data



@dataclass(frozen=True)
class Condition:
    name: str
    head: str  # "fixed" or "servo"
    noise_sources: int
    description: str

    def apply(self, scene: Scene) -> Scene:
        return replace(scene, head_servo=self.head == "servo", noise_sources=self.noise_sources)


CONDITIONS: dict[str, Condition] = {
    "NST-1": Condition("NST-1", "fixed", 1, "head fixed at 0 deg, noise source 1"),
    "NST-2": Condition("NST-2", "fixed", 2, "head fixed at 0 deg, noise sources 1 and 2"),
    "VbST-1": Condition("VbST-1", "servo", 1, "head follows the target by visual servoing, noise source 1"),
    "VbST-2": Condition("VbST-2", "servo", 2, "head follows the target by visual servoing, noise sources 1 and 2"),
}


@dataclass(frozen=True)
class Pose:
    """Robot state at one instant: base offset from P2 along x (m), base speed, head pan (rad)."""

    base_dx_m: float
    base_v_m_s: float
    pan_rad: float
    pan_rate_rad_s: float = 0.0


def array_pose(scene: Scene, base_dx: float | np.ndarray, pan: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Array centre (..., 3) in the room and MRA azimuth (rad, CCW from +x)."""
    base_dx, pan = np.broadcast_arrays(np.asarray(base_dx, dtype=float), np.asarray(pan, dtype=float))
    yaw = np.pi / 2 + pan
    r = scene.pan_axis_to_array_m
    x = scene.p2_x_m + base_dx + r * np.cos(yaw)
    y = scene.path_y_m + r * np.sin(yaw)
    z = np.full_like(x, scene.head_height_m)
    return np.stack([x, y, z], axis=-1), yaw


def mic_positions(scene: Scene, mics_array: np.ndarray, base_dx: float, pan: float) -> np.ndarray:
    """Microphone positions ``(n_mics, 3)`` in the room for one pose."""
    centre, yaw = array_pose(scene, base_dx, pan)
    return array_to_room(centre, float(yaw), mics_array)


def array_to_room(centre: np.ndarray, yaw: float, points: np.ndarray) -> np.ndarray:
    """Points ``(n, 3)`` of the array frame (x = image right, y = MRA, z up) in the room, for an
    array at ``centre`` with MRA azimuth ``yaw``: MRA = (cos yaw, sin yaw), right = (sin yaw, -cos yaw)."""
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    return np.asarray(centre + points[:, :1] * right + points[:, 1:2] * fwd + points[:, 2:3] * up)


def aoi_of(scene: Scene, point: tuple[float, float, float] | np.ndarray, base_dx: np.ndarray | float,
           pan: np.ndarray | float) -> np.ndarray:
    """Horizontal-plane AOI (deg, + = left of the MRA) of a room point, for poses (vectorised)."""
    centre, yaw = array_pose(scene, base_dx, pan)
    p = np.asarray(point, dtype=float)
    az = np.arctan2(p[1] - centre[..., 1], p[0] - centre[..., 0])
    return np.degrees(np.angle(np.exp(1j * (az - yaw))))


@dataclass(frozen=True)
class Preset:
    name: str
    condition: str
    utterances: int
    overrides: dict[str, object]
    description: str


PRESETS: dict[str, Preset] = {
    "sample": Preset(
        "sample", "NST-1", 4, {"pause_s": 3.0, "fps": 8.0, "jpeg_quality": 60, "lead_in_s": 0.5, "tail_s": 0.5},
        "small CI/demo bag: NST-1, 4 utterances, 3 s pauses, 8 fps, JPEG q60, <= 30 s",
    ),
}
