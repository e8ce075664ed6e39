"""Pixels -> AOI through the camera intrinsics, lens distortion and mount.

AOI convention (``vbcli.geometry``): degrees from the array's main response
axis, positive = target left of the MRA (left of the image centre).
"""

from __future__ import annotations

import cv2
import numpy as np

from vbcli.geometry import CameraIntrinsics, CameraMount, pixel_to_aoi, robot_azimuth_deg


def has_distortion(intr: CameraIntrinsics) -> bool:
    return any(abs(k) > 0 for k in intr.distortion)


def undistort_pixels(u: np.ndarray, v: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Distorted (recorded) pixels -> the pixels an ideal pinhole camera would see.

    ``plumb_bob``/``rational_polynomial`` coefficients (k1 k2 p1 p2 [k3 ...])
    go to ``cv2.undistortPoints``; ``equidistant`` (fisheye k1..k4) to
    ``cv2.fisheye.undistortPoints``.  Without distortion the pixels are returned.
    """
    uu = np.asarray(u, dtype=np.float64).ravel()
    vv = np.asarray(v, dtype=np.float64).ravel()
    if not has_distortion(intr) or uu.size == 0:
        return uu, vv
    pts = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
    k = intr.matrix
    coeffs = np.asarray(intr.distortion, dtype=np.float64)
    if intr.distortion_model in ("equidistant", "fisheye"):
        out = cv2.fisheye.undistortPoints(pts, k, coeffs[:4].reshape(4, 1), P=k)
    else:
        out = cv2.undistortPoints(pts, k, coeffs, P=k)
    out = np.asarray(out).reshape(-1, 2)
    return out[:, 0], out[:, 1]


def pixels_to_aoi(
    u: np.ndarray, v: np.ndarray, intr: CameraIntrinsics, mount: CameraMount | None = None
) -> np.ndarray:
    """AOI in degrees of recorded pixels ``(N,)`` (distortion removed first)."""
    uu, vv = undistort_pixels(u, v, intr)
    return np.asarray(pixel_to_aoi(uu, vv, intr, mount), dtype=float)


def azimuth_at(
    stamps_ns: np.ndarray, aoi_deg: np.ndarray, joint_stamps_ns: np.ndarray, head_pan_rad: np.ndarray
) -> np.ndarray:
    """Target azimuth in the robot's base frame (deg, CCW): ``AOI + head pan`` at each stamp.

    The head pan is linearly interpolated to ``stamps_ns`` (held at the ends).
    """
    t0 = int(joint_stamps_ns[0]) if len(joint_stamps_ns) else 0
    pan = np.interp(
        (np.asarray(stamps_ns) - t0).astype(float),
        (np.asarray(joint_stamps_ns) - t0).astype(float),
        np.asarray(head_pan_rad, dtype=float),
    )
    return np.asarray(robot_azimuth_deg(aoi_deg, pan), dtype=float)
