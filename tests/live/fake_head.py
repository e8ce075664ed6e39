"""A simulated PR2 head for the servo test (a ROS node; run as a script).

It follows the last ``JointTrajectory`` for ``head_pan_joint`` on the head topic
(moving toward its position at up to 1 rad/s), publishes the pan as
``JointState`` at 50 Hz, a camera frame at 15 fps showing the STOP sign of a
fixed target at azimuth ``--target-deg`` (so the sign appears at bearing
``target - pan``), and 4-channel noise as AudioData; it writes the AOI messages
``vbeam live`` publishes, with the pan at the time, to ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time

import cv2
import numpy as np
import rospy
from sensor_msgs.msg import CompressedImage, JointState
from trajectory_msgs.msg import JointTrajectory

from vbcli.geometry import KINECT_RGB, aoi_to_pixel_u
from vbcli.live import messages as m
from vbcli.live.ros import raw_class
from vbcli.sim.camera import _sign_texture

VMAX = 1.0  # rad/s


def frame(bearing_deg: float, rng: np.random.Generator) -> bytes:
    intr = KINECT_RGB
    img = np.full((intr.height, intr.width, 3), 120, np.uint8)
    img += rng.integers(0, 20, img.shape, dtype=np.uint8)
    tex, mask = _sign_texture(90)
    u = float(aoi_to_pixel_u(bearing_deg, intr))
    x0, y0 = int(round(u - 45)), int(round(intr.cy - 45))
    if -90 < x0 < intr.width:
        a, b = max(0, x0), min(intr.width, x0 + 90)
        sub = img[y0 : y0 + 90, a:b]
        sel = mask[:, a - x0 : b - x0] > 127
        sub[sel] = tex[:, a - x0 : b - x0][sel]
    ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return data.tobytes()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--target-deg", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    rospy.init_node("fake_head")
    lock = threading.Lock()
    state = {"pan": 0.0, "goal": 0.0, "commands": 0}
    seen: list[dict[str, float]] = []

    def on_command(msg: JointTrajectory) -> None:
        if "head_pan_joint" in msg.joint_names and msg.points:
            with lock:
                state["goal"] = float(msg.points[-1].positions[msg.joint_names.index("head_pan_joint")])
                state["commands"] += 1

    def on_aoi(msg: rospy.AnyMsg) -> None:
        row = m.aoi_row(msg._buff)
        with lock:
            seen.append({"t": time.monotonic(), "aoi": row.degrees, "state": row.state, "pan": state["pan"]})

    rospy.Subscriber("/head_traj_controller/command", JointTrajectory, on_command)
    rospy.Subscriber("/vbeam_live/aoi", rospy.AnyMsg, on_aoi)
    joints = rospy.Publisher("/joint_states", JointState, queue_size=10)
    images = rospy.Publisher("/head_mount_kinect/rgb/image_raw/compressed", CompressedImage, queue_size=10)
    audio = rospy.Publisher("/kinect/audio", raw_class(m.AUDIO_DATA), queue_size=100)
    rng = np.random.default_rng(7)
    time.sleep(1.0)  # let vbeam live connect
    start = time.monotonic()
    last = start
    next_frame = next_audio = start
    while time.monotonic() - start < args.seconds and not rospy.is_shutdown():
        now = time.monotonic()
        with lock:
            step = max(-VMAX * (now - last), min(VMAX * (now - last), state["goal"] - state["pan"]))
            state["pan"] += step
            pan = state["pan"]
        last = now
        stamp = rospy.Time.now()
        js = JointState()
        js.header.stamp = stamp
        js.name = ["head_pan_joint"]
        js.position = [pan]
        joints.publish(js)
        if now >= next_frame:
            img = CompressedImage()
            img.header.stamp = stamp
            img.format = "jpeg"
            img.data = frame(args.target_deg - math.degrees(pan), rng)
            images.publish(img)
            next_frame += 1 / 15
        while now >= next_audio:
            pcm = (rng.normal(0, 300, (1024, 4))).astype("<i2").tobytes()
            audio.publish(raw_class(m.AUDIO_DATA)(m.audio_bytes(pcm, False)))
            next_audio += 1024 / 16000
        time.sleep(0.02)
    with lock:
        out = {"seen": seen, "commands": state["commands"], "pan": state["pan"]}
    with open(args.out, "w") as handle:
        json.dump(out, handle)


if __name__ == "__main__":
    main()
