"""AudioInfo messages during the pass: a changed format is refused (one take, one format), a changed
bitrate noted."""

from __future__ import annotations

from typing import Any

from vbcli.bag.audio import info_fields
from vbcli.bag.raw import misfit
from vbcli.bag.sinks import Context, Finished, Sink
from vbcli.bag.types import AUDIO_INFO, Raw
from vbcli.errors import AudioFormatError


class AudioInfoSink(Sink):
    """``msg``: the AudioInfo in effect when the audio starts (the format the take is read with)."""

    def __init__(self, ctx: Context, topic: str, msg: Any) -> None:
        self.ctx, self.topic = ctx, topic
        self.current = info_fields(msg)
        self.notes: list[str] = []

    @staticmethod
    def describe(key: dict[str, Any]) -> str:
        return (f"{key['coding']}{', ' + key['format'] if key['coding'] != 'mp3' else ''}, {key['channels']} ch, "
                f"{key['rate']} Hz")

    def add(self, stamp_ns: int, raw: Raw) -> None:
        msg = self.ctx.src.deserialize(raw, AUDIO_INFO)
        try:
            new = info_fields(msg)
        except (AttributeError, TypeError, ValueError) as exc:
            raise misfit(AUDIO_INFO, exc) from exc
        if new == self.current:
            return
        at = (stamp_ns - self.ctx.src.start_ns) / 1e9
        if any(new[k] != self.current[k] for k in ("coding", "channels", "rate", "format")):
            raise AudioFormatError(
                f"{self.topic}: the AudioInfo changes at {stamp_ns} ns ({at:.3f} s into the bag) from "
                f"{self.describe(self.current)} to {self.describe(new)}: one take's audio has one format",
                hint=f"extract the parts before and after the change into separate takes (--end {at:.3f} and "
                f"--start {at:.3f})",
            )
        self.notes.append(f"{self.topic}: AudioInfo bitrate {self.current['bitrate']} -> {new['bitrate']} bit/s "
                          f"at {stamp_ns} ns")
        self.current = new

    def finish(self) -> Finished:
        return Finished(notes=self.notes)
