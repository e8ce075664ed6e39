"""TFMessage messages -> ``base_pose.csv`` (the first odom -> base_link pair's x, y and yaw)."""

from __future__ import annotations

import math
from typing import Any

from vbcli.bag.raw import misfit
from vbcli.bag.sinks import LOG, Context, Finished, Sink, Table, header_ns
from vbcli.bag.types import TF_MESSAGE, Raw
from vbcli.take import BASE_POSE_FILE

ODOM_FRAMES = ("odom", "odom_combined")
BASE_FRAMES = ("base_link", "base_footprint")


def yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class TfSink(Sink):
    def __init__(self, ctx: Context, topic: str) -> None:
        self.ctx, self.topic = ctx, topic
        self.table: Table | None = None
        self.pair: tuple[str, str] | None = None

    def add(self, stamp_ns: int, raw: Raw) -> None:
        msg = self.ctx.src.deserialize(raw, TF_MESSAGE)
        try:
            self._add(stamp_ns, msg)
        except (AttributeError, TypeError) as exc:
            raise misfit(TF_MESSAGE, exc) from exc

    def _add(self, stamp_ns: int, msg: Any) -> None:
        for tr in msg.transforms:
            parent = str(tr.header.frame_id).lstrip("/")
            child = str(tr.child_frame_id).lstrip("/")
            if self.pair is None and parent in ODOM_FRAMES and child in BASE_FRAMES:
                self.pair = (parent, child)
                self.table = Table(self.ctx.take / BASE_POSE_FILE, "base_pose", [], f"{self.topic} {parent}->{child}")
                self.ctx.stack.callback(self.table.close)
            if self.table is not None and (parent, child) == self.pair:
                tt = tr.transform
                self.table.add(header_ns(tr) if self.ctx.frame_header else stamp_ns,
                               [float(tt.translation.x), float(tt.translation.y), yaw(tt.rotation)])

    def finish(self) -> Finished:
        if self.table is None:
            LOG.info("%s: no odom -> base_link transform; no base pose", self.topic)
            return Finished()
        self.table.close()
        return Finished({"base_pose": self.table.stream(self.ctx.take)}, first_ns=self.table.first)
