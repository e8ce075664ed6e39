"""The formats bags and their audio come in, as plain constants: what ``vbeam simulate --format`` and
``vbeam extract --audio-format/--rate`` offer, importable without rosbags or numpy (a command's
``--help`` stays fast).  ``vbcli.bag.types`` and ``vbcli.bag.audio`` use them."""

from __future__ import annotations

#: The bag formats vbeam writes and reads.
BAG_FORMATS: tuple[str, ...] = ("ros1", "ros2-sqlite3", "ros2-mcap")

# ROS sample_format -> (numpy dtype of one sample, soundfile subtype, bytes per sample)
SAMPLE_FORMATS: dict[str, tuple[str, str, int]] = {
    "S16LE": ("<i2", "PCM_16", 2),
    "S16BE": (">i2", "PCM_16", 2),
    "S24LE": ("<i4", "PCM_24", 3),
    "S32LE": ("<i4", "PCM_32", 4),
    "S32BE": (">i4", "PCM_32", 4),
    "F32LE": ("<f4", "FLOAT", 4),
    "F32BE": (">f4", "FLOAT", 4),
    "F64LE": ("<f8", "DOUBLE", 8),
}
MAX_RATE = 1_000_000  # Hz: no audio recording samples faster (beyond it a rate is a typo, not a recording)
