"""What ``vbeam extract`` takes from a bag and how (``ExtractOptions``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from vbcli.bag.audio import Clock, StampAt

NONE = "none"  # a topic option set to this skips the stream


@dataclass(frozen=True)
class ExtractOptions:
    """What to take from the bag and how; ``None`` topics are auto-detected."""

    audio_topic: str | None = None  # a topic, or a glob matching one topic per channel
    audio_info_topic: str | None = None
    image_topic: str | None = None
    camera_info_topic: str | None = None
    joint_topic: str | None = None
    tf_topic: str | None = None
    joints: str | None = None  # comma list, "all", or None (head joints when present)
    start_s: float | None = None  # seconds from the bag's start
    end_s: float | None = None
    audio_format: str | None = None  # S16LE, S32LE, F32LE..., or mp3
    channels: int | None = None
    rate: int | None = None
    mp3_delay: int | None = None  # MP3 codec delay to remove (samples); None: the LAME tag's or LAME's standard
    audio_stamp: StampAt = "first"  # which sample a chunk's stamp marks
    stamps: Literal["auto", "header", "receive"] = "auto"
    clock: Clock = "stamps"  # what places the audio chunks: their stamps, or (samples) the sample count alone
    gap_tolerance_ms: float | None = None  # default: half a chunk
    every: int = 1
    max_fps: float | None = None
    geometry: str | None = None  # preset name or file; default kinect for 4 channels
    channel_order: str | None = None
    refs: Path | None = None
    truth: Path | None = None
    allow_truncated: bool = False
    source_hash: Literal["fingerprint", "full"] = "fingerprint"  # how the bag files are identified

    def parameters(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(self).items()}
