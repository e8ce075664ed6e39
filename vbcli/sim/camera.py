"""The head Kinect's RGB camera: the room projected through the intrinsics and the head pose.

Rendering (OpenCV only): textured floor, walls and ceiling by homography
(``warpPerspective``) at half resolution, clipped at the near plane; boxes
(loudspeakers, stands, clutter) as flat-shaded polygons in back-to-front
order; the target sign (red octagon, white rim, white ``STOP``) or an ArUco
marker warped at full resolution; then horizontal motion blur from the head
and base motion, sensor noise and JPEG compression.

Camera frame: OpenCV optical frame; the camera is co-located with the array
centre and aligned with the MRA (azimuth ``yaw`` in the room, CCW from +x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vbcli.geometry import KINECT_RGB, CameraIntrinsics
from vbcli.sim.scene import Box, Scene

NEAR = 0.05
SIGN_BGR = (32, 16, 200)  # the sign plate's face, RGB (200, 16, 32); the tests' frames draw it too


def world_to_camera(yaw: float) -> np.ndarray:
    """Rotation taking room vectors to the optical frame for an MRA azimuth ``yaw`` (rad)."""
    s, c = math.sin(yaw), math.cos(yaw)
    return np.array([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])


def project(points: np.ndarray, centre: np.ndarray, yaw: float, intr: CameraIntrinsics = KINECT_RGB) -> np.ndarray:
    """Pixel ``(u, v)`` and depth of room points ``(n, 3)`` -> ``(n, 3)``."""
    pc = (np.asarray(points, float) - centre) @ world_to_camera(yaw).T
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * pc[:, 0] / z + intr.cx
        v = intr.fy * pc[:, 1] / z + intr.cy
    return np.stack([u, v, z], axis=1)


def _clip_near(poly_c: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon ``(n, 3)`` against ``z >= NEAR``."""
    out = []
    n = len(poly_c)
    for i in range(n):
        a, b = poly_c[i], poly_c[(i + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _sign_texture(size: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """BGR texture and alpha mask of the STOP-like octagon (flats horizontal and vertical)."""
    img = np.zeros((size, size, 3), np.uint8)
    mask = np.zeros((size, size), np.uint8)
    c = (size - 1) / 2
    r_out = (size / 2) / math.cos(math.pi / 8)
    ang = math.pi / 8 + np.arange(8) * math.pi / 4
    outer = np.stack([c + r_out * np.cos(ang), c + r_out * np.sin(ang)], 1)
    inner = np.stack([c + 0.92 * r_out * np.cos(ang), c + 0.92 * r_out * np.sin(ang)], 1)
    cv2.fillPoly(img, [np.round(outer * 16).astype(np.int32)], (245, 245, 245), cv2.LINE_AA, 4)
    cv2.fillPoly(mask, [np.round(outer * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
    cv2.fillPoly(img, [np.round(inner * 16).astype(np.int32)], SIGN_BGR, cv2.LINE_AA, 4)
    font, thick = cv2.FONT_HERSHEY_SIMPLEX, max(2, size // 30)
    scale = 1.0
    (tw, th), _ = cv2.getTextSize("STOP", font, scale, thick)
    scale = 0.68 * size / tw
    (tw, th), _ = cv2.getTextSize("STOP", font, scale, thick)
    cv2.putText(img, "STOP", (int(c - tw / 2), int(c + th / 2)), font, scale, (245, 245, 245), thick, cv2.LINE_AA)
    return img, mask


def _aruco_texture(size: int = 300) -> tuple[np.ndarray, np.ndarray]:
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    inner = cv2.aruco.generateImageMarker(dictionary, 0, int(size * 0.75))
    img = np.full((size, size), 255, np.uint8)
    o = (size - inner.shape[0]) // 2
    img[o:o + inner.shape[0], o:o + inner.shape[1]] = inner
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), np.full((size, size), 255, np.uint8)


def _tiles(rng: np.random.Generator, w: int, h: int, tile: int, base: tuple[int, int, int], jitter: int,
           grout: tuple[int, int, int]) -> np.ndarray:
    ny, nx = h // tile + 1, w // tile + 1
    cols = np.clip(np.array(base)[None, None, :] + rng.integers(-jitter, jitter + 1, (ny, nx, 1)), 0, 255)
    img = np.repeat(np.repeat(cols.astype(np.uint8), tile, 0), tile, 1)[:h, :w].copy()
    img[::tile, :] = grout
    img[:, ::tile] = grout
    speck = rng.integers(-10, 11, (h // 4 + 1, w // 4 + 1, 1))
    speck = np.repeat(np.repeat(speck, 4, 0), 4, 1)[:h, :w]
    return np.clip(img.astype(np.int16) + speck, 0, 255).astype(np.uint8)


@dataclass
class Plane:
    """A textured rectangle: origin corner, unit axes along texture u and v, size in metres."""

    origin: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    size_m: tuple[float, float]
    texture: np.ndarray
    gain: float

    def corners(self) -> np.ndarray:
        w, h = self.size_m
        o, u, v = self.origin, self.u_axis * w, self.v_axis * h
        return np.array([o, o + u, o + u + v, o + v])


class CameraRenderer:
    """Renders JPEG frames of the scene for a camera centre and MRA azimuth."""

    def __init__(self, scene: Scene, intr: CameraIntrinsics = KINECT_RGB, jpeg_quality: int = 85,
                 noise_sigma: float = 2.5, exposure_s: float = 0.015) -> None:
        self.scene = scene
        self.intr = intr
        self.jpeg_quality = jpeg_quality
        self.exposure_s = exposure_s
        rng = np.random.default_rng(20261214)  # the room's look, the same for every run
        lx, ly, lz = scene.room_m
        self.planes = self._room_planes(rng, lx, ly, lz)
        self.boxes = scene.boxes()
        tex, mask = _aruco_texture() if scene.target_marker == "aruco" else _sign_texture()
        self.sign_tex, self.sign_mask = tex, mask
        side = scene.sign_across_flats_m if scene.target_marker != "aruco" else 0.24
        sx, sy, sz = scene.sign_centre_xyz
        self.sign_plane = Plane(np.array([sx - side / 2, sy, sz + side / 2]), np.array([1.0, 0, 0]),
                                np.array([0, 0, -1.0]), (side, side), tex, 1.0)
        self.noise_bank = [rng.normal(0, noise_sigma, (intr.height, intr.width, 3)).astype(np.float32)
                           for _ in range(3)]

    def _room_planes(self, rng: np.random.Generator, lx: float, ly: float, lz: float) -> list[Plane]:
        floor = _tiles(rng, 1600, 1200, 60, (150, 160, 170), 12, (90, 95, 100))
        front = _tiles(rng, 1600, 600, 200, (205, 215, 222), 4, (190, 198, 205))
        front[420:600] = (120, 140, 160)  # wainscot
        for k in range(3):  # posters
            x0 = 250 + 450 * k
            front[150:330, x0:x0 + 140] = rng.integers(60, 220, 3)
        side = _tiles(rng, 1200, 600, 200, (200, 208, 196), 4, (185, 192, 180))
        side[420:600] = (110, 130, 120)
        ceil = np.full((60, 80, 3), 235, np.uint8)
        z = np.array([0, 0, -1.0])
        return [
            Plane(np.array([0, ly, 0.0]), np.array([1.0, 0, 0]), np.array([0, -1.0, 0]), (lx, ly), floor, 1.0),
            Plane(np.array([0, ly, lz]), np.array([1.0, 0, 0]), z, (lx, lz), front, 1.0),
            Plane(np.array([0, 0, lz]), np.array([0, 1.0, 0]), z, (ly, lz), side, 0.85),
            Plane(np.array([lx, ly, lz]), np.array([0, -1.0, 0]), z, (ly, lz), side, 0.8),
            Plane(np.array([lx, 0, lz]), np.array([-1.0, 0, 0]), z, (lx, lz), front, 0.9),
            Plane(np.array([0, 0, lz]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), (lx, ly), ceil, 0.95),
        ]

    def _warp_plane(self, canvas: np.ndarray, plane: Plane, centre: np.ndarray, rot: np.ndarray,
                    k: np.ndarray, mask_tex: np.ndarray | None = None, roi: bool = False) -> None:
        corners_c = (plane.corners() - centre) @ rot.T
        clipped = _clip_near(corners_c)
        if len(clipped) < 3:
            return
        th, tw = plane.texture.shape[:2]
        us = plane.u_axis * plane.size_m[0] / tw
        vs = plane.v_axis * plane.size_m[1] / th
        h = k @ np.stack([rot @ us, rot @ vs, rot @ (plane.origin - centre)], axis=1)
        pts = clipped[:, :2] / clipped[:, 2:3]
        pix = (k[:2, :2] @ pts.T).T + k[:2, 2]
        hgt, wid = canvas.shape[:2]
        x0, y0 = 0, 0
        x1, y1 = wid, hgt
        if roi:
            x0 = int(max(0, math.floor(pix[:, 0].min()) - 1))
            y0 = int(max(0, math.floor(pix[:, 1].min()) - 1))
            x1 = int(min(wid, math.ceil(pix[:, 0].max()) + 2))
            y1 = int(min(hgt, math.ceil(pix[:, 1].max()) + 2))
            if x1 <= x0 or y1 <= y0:
                return
        shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]])
        hh = shift @ h
        size = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(plane.texture, hh, size, flags=cv2.INTER_LINEAR)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        poly = np.round((pix - [x0, y0]) * 16).astype(np.int32)
        cv2.fillPoly(mask, [poly], 255, cv2.LINE_8, 4)
        if mask_tex is not None:
            mask = cv2.min(mask, cv2.warpPerspective(mask_tex, hh, size, flags=cv2.INTER_LINEAR))
        region = canvas[y0:y1, x0:x1]
        if plane.gain != 1.0:
            warped = cv2.convertScaleAbs(warped, alpha=plane.gain)
        if mask_tex is None:
            cv2.copyTo(warped, mask, region)
        else:
            a = (mask.astype(np.float32) / 255.0)[..., None]
            region[:] = (warped * a + region * (1 - a)).astype(np.uint8)

    def _draw_box(self, canvas: np.ndarray, box: Box, centre: np.ndarray, rot: np.ndarray, k: np.ndarray) -> None:
        x0, x1 = box.x - box.w / 2, box.x + box.w / 2
        y0, y1 = box.y - box.d / 2, box.y + box.d / 2
        z0, z1 = box.z0, box.z1
        faces = [  # corners, outward normal, shade
            ([(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)], (0, 0, 1), 1.0),
            ([(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)], (0, -1, 0), 0.8),
            ([(x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)], (0, 1, 0), 0.7),
            ([(x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)], (-1, 0, 0), 0.65),
            ([(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)], (1, 0, 0), 0.6),
        ]
        bgr = np.array(box.rgb[::-1], float)
        for corners, normal, shade in faces:
            pts = np.array(corners, float)
            if np.dot(np.array(normal, float), centre - pts.mean(axis=0)) <= 0:
                continue
            clipped = _clip_near((pts - centre) @ rot.T)
            if len(clipped) < 3:
                continue
            pix = (k[:2, :2] @ (clipped[:, :2] / clipped[:, 2:3]).T).T + k[:2, 2]
            colour = tuple(float(c) for c in np.clip(bgr * shade, 0, 255))
            cv2.fillPoly(canvas, [np.round(pix * 16).astype(np.int32)], colour, cv2.LINE_AA, 4)

    def render(self, centre: np.ndarray, yaw: float, angular_rate: float, frame_index: int,
               rng: np.random.Generator) -> np.ndarray:
        """One BGR frame (uint8 HxWx3) for a camera at ``centre`` with MRA azimuth ``yaw``."""
        rot = world_to_camera(yaw)
        k = self.intr.matrix
        half = np.diag([0.5, 0.5, 1.0]) @ k
        half[0, 2] = (self.intr.cx + 0.5) / 2 - 0.5
        half[1, 2] = (self.intr.cy + 0.5) / 2 - 0.5
        small = np.zeros((self.intr.height // 2, self.intr.width // 2, 3), np.uint8)
        for plane in self.planes:
            self._warp_plane(small, plane, centre, rot, half)
        frame = cv2.resize(small, (self.intr.width, self.intr.height), interpolation=cv2.INTER_LINEAR)
        order = sorted(self.boxes, key=lambda b: -float(np.hypot(b.x - centre[0], b.y - centre[1])))
        for box in order:
            self._draw_box(frame, box, centre, rot, k)
            if box.name == "speech_speaker":
                self._warp_plane(frame, self.sign_plane, centre, rot, k, self.sign_mask, roi=True)
        blur = int(round(self.intr.fx * abs(angular_rate) * self.exposure_s))
        if blur >= 2:
            frame = cv2.blur(frame, (blur, 1))
        noise = self.noise_bank[frame_index % len(self.noise_bank)]
        dy, dx = int(rng.integers(0, 8)), int(rng.integers(0, 8))
        noisy = cv2.add(frame.astype(np.float32), np.roll(noise, (dy, dx), axis=(0, 1)))
        return np.clip(noisy, 0, 255).astype(np.uint8)

    def encode(self, frame: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:  # pragma: no cover
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()

    def in_view(self, centre: np.ndarray, yaw: float) -> bool:
        u, v, z = project(np.array([self.scene.sign_centre_xyz]), centre, yaw, self.intr)[0]
        return bool(z > NEAR and 0 <= u < self.intr.width and 0 <= v < self.intr.height)
