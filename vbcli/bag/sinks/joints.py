"""JointState messages -> ``joints.csv`` (the chosen joints' positions, a row per message)."""

from __future__ import annotations

import math
from typing import Any

from vbcli.bag.raw import decoder
from vbcli.bag.sinks import Context, Finished, Sink, Table, header_ns
from vbcli.bag.types import Raw
from vbcli.errors import BagError
from vbcli.take import JOINTS_FILE

HEAD_JOINTS = ("head_pan_joint", "head_tilt_joint")
# JointState does not say which joints slide: these PR2 joints do (metres), these turn (radians); the
# positions of any other joint are written as `<joint>_pos`, in the units of its type.
PRISMATIC_JOINTS = frozenset({"torso_lift_joint", "l_gripper_joint", "r_gripper_joint"})
REVOLUTE_JOINTS = frozenset({
    "head_pan_joint", "head_tilt_joint", "laser_tilt_mount_joint",
    *(f"{side}_{joint}_joint" for side in "lr" for joint in (
        "shoulder_pan", "shoulder_lift", "upper_arm_roll", "elbow_flex", "forearm_roll", "wrist_flex", "wrist_roll",
        "gripper_l_finger", "gripper_r_finger", "gripper_l_finger_tip", "gripper_r_finger_tip")),
})


def joint_column(name: str) -> str:
    """``<joint>_rad`` for the revolute joints vbeam knows, ``_m`` for its prismatic ones, ``_pos`` for the
    rest (JointState positions are radians or metres by the joint's type, which the message does not say)."""
    if name in PRISMATIC_JOINTS:
        return f"{name}_m"
    return f"{name}_rad" if name in REVOLUTE_JOINTS else f"{name}_pos"


def choose_joints(option: str | None, names: list[str], topic: str) -> list[str]:
    if option is None:
        head = [n for n in HEAD_JOINTS if n in names]
        return head or names
    if option.strip().lower() == "all":
        return names
    wanted = [n.strip() for n in option.split(",") if n.strip()]
    missing = [n for n in wanted if n not in names]
    if missing:
        raise BagError(f"{topic}: joints {', '.join(missing)} are not in the JointState messages; they have: "
                       f"{', '.join(names)}", hint="choose from them with --joints NAME,NAME or --joints all")
    return wanted


def _fields(msg: Any) -> tuple[Any, ...]:
    return header_ns(msg), msg.name, msg.position


class JointsSink(Sink):
    """The joints (``--joints``; default the head joints) of the first message, a row per message."""

    def __init__(self, ctx: Context, topic: str) -> None:
        self.ctx, self.topic = ctx, topic
        src = ctx.src
        self.decode = decoder(src.typestore, src.fmt, ctx.msgtype(topic), src.deserialize, _fields)
        self.table: Table | None = None
        self.names: list[str] = []
        self.last_names: list[str] | None = None
        self.picks: list[int] = []

    def add(self, stamp_ns: int, raw: Raw) -> None:
        stamp, names, pos = self.decode(raw)
        if self.table is None:
            self.names = choose_joints(self.ctx.opts.joints, [str(n) for n in names], self.topic)
            self.table = Table(self.ctx.take / JOINTS_FILE, "joints", [joint_column(n) for n in self.names],
                               self.topic)
            self.ctx.stack.callback(self.table.close)
        if names != self.last_names:  # the name -> position index changes rarely: cache it
            self.last_names = list(names)
            index = {n: i for i, n in enumerate(self.last_names)}
            self.picks = [index.get(n, -1) for n in self.names]
        values = [float(pos[i]) if 0 <= i < len(pos) else math.nan for i in self.picks]
        self.table.add(stamp if self.ctx.frame_header else stamp_ns, values)

    def finish(self) -> Finished:
        if self.table is None:
            return Finished()
        self.table.close()
        return Finished({"joints": self.table.stream(self.ctx.take)}, first_ns=self.table.first)
