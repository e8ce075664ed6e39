"""Image messages (CompressedImage, Image) -> ``frames/`` and ``frames.csv`` (``vbcli.bag.frames``)."""

from __future__ import annotations

from typing import Any

from vbcli.bag.frames import FrameWriter
from vbcli.bag.raw import decoder
from vbcli.bag.sinks import LOG, Context, Finished, Sink, header_ns
from vbcli.bag.types import COMPRESSED_IMAGE, Raw
from vbcli.take import FRAMES_DIR, FRAMES_INDEX, FramesStream, file_ref


def _compressed(msg: Any) -> tuple[Any, ...]:
    return header_ns(msg), str(msg.format), msg.data


def _raw(msg: Any) -> tuple[Any, ...]:
    return (header_ns(msg), int(msg.height), int(msg.width), str(msg.encoding), int(msg.is_bigendian),
            int(msg.step), msg.data)


class FramesSink(Sink):
    """Every kept frame written as it comes (``--every``, ``--max-fps`` thin them)."""

    def __init__(self, ctx: Context, topic: str) -> None:
        self.ctx, self.topic = ctx, topic
        self.compressed = ctx.msgtype(topic) == COMPRESSED_IMAGE
        src = ctx.src
        self.decode = decoder(src.typestore, src.fmt, ctx.msgtype(topic), src.deserialize,
                              _compressed if self.compressed else _raw)
        self.frames = ctx.stack.enter_context(FrameWriter(ctx.take, topic, ctx.opts.every, ctx.opts.max_fps,
                                                          ctx.jobs))
        self.first_ns: int | None = None

    def add(self, stamp_ns: int, raw: Raw) -> None:
        stamp, *content = self.decode(raw)
        stamp = stamp if self.ctx.frame_header else stamp_ns
        frames = self.frames
        if not frames.wants(stamp):
            return
        locate = self.ctx.src.locate
        if self.compressed:
            frames.add_compressed(stamp, content[1], content[0], locate(content[1]))
        else:
            height, width, encoding, bigendian, step, data = content
            frames.add_raw(stamp, height, width, encoding, bigendian, step, data, locate(data))
        self.first_ns = stamp if self.first_ns is None else self.first_ns

    def finish(self) -> Finished:
        frames, take = self.frames, self.ctx.take
        frames.close()
        out = Finished(first_ns=self.first_ns)
        if not frames.count:
            LOG.warning("%s: no frames in the extracted span", self.topic)
            return out
        out.streams["frames"] = FramesStream(
            index=file_ref(take, FRAMES_INDEX), directory=FRAMES_DIR, count=frames.count,
            width=frames.width, height=frames.height, encoding=frames.encoding, made_by="extract",
        )
        out.notes.append(f"frames: {frames.count} of {frames.received} from {self.topic} ({frames.ros_encoding})")
        if frames.dropped:
            out.notes.append(f"frames: {frames.dropped} dropped (stamp not increasing)")
        return out
