"""CameraInfo messages -> ``camera.json`` (the first readable one's intrinsics)."""

from __future__ import annotations

import json
import math
from typing import Any

from vbcli.bag.raw import slow_decoder
from vbcli.bag.sinks import Context, Finished, Sink
from vbcli.bag.types import CAMERA_INFO, Raw
from vbcli.errors import MessageError
from vbcli.fsio import write_text
from vbcli.geometry import CameraIntrinsics
from vbcli.take import CAMERA_FILE, CameraStream, file_ref


def intrinsics(msg: Any) -> dict[str, Any]:
    """A CameraInfo (ROS 1 ``K``/``D`` or ROS 2 ``k``/``d``) as ``camera.json``'s fields."""
    k = getattr(msg, "k", None)
    if k is None:
        k = msg.K
    d = getattr(msg, "d", None)
    if d is None:
        d = msg.D
    intr = CameraIntrinsics(
        width=int(msg.width), height=int(msg.height), fx=float(k[0]), fy=float(k[4]), cx=float(k[2]),
        cy=float(k[5]), distortion_model=str(msg.distortion_model) or "plumb_bob",
        distortion=tuple(float(v) for v in d),
    )
    values = (intr.fx, intr.fy, intr.cx, intr.cy, *intr.distortion)
    if not all(math.isfinite(v) for v in values):
        raise MessageError(f"a CameraInfo message holds non-finite intrinsics (fx {intr.fx}, fy {intr.fy}, "
                           f"cx {intr.cx}, cy {intr.cy}, distortion {list(intr.distortion)})")
    return {**intr.to_dict(), "frame_id": str(msg.header.frame_id)}


class CameraInfoSink(Sink):
    def __init__(self, ctx: Context, topic: str) -> None:
        self.ctx = ctx
        self.camera: dict[str, Any] | None = None
        self.decode = slow_decoder(CAMERA_INFO, ctx.src.deserialize, intrinsics)

    def add(self, stamp_ns: int, raw: Raw) -> None:
        if self.camera is None:
            self.camera = self.decode(raw)

    def finish(self) -> Finished:
        out = Finished()
        if self.camera is not None:
            take = self.ctx.take
            write_text(take / CAMERA_FILE, json.dumps(self.camera, indent=2) + "\n")
            out.streams["camera"] = CameraStream(file_ref(take, CAMERA_FILE), made_by="extract")
        return out
