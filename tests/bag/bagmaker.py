"""Build small ROS bags for the extract tests with vbcli.bag.writer.BagWriter."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vbcli.bag import types as T
from vbcli.bag.writer import BagWriter

T0 = 1_700_000_000_000_000_000  # ROS time of the first audio sample (ns)


@dataclass
class Spec:
    fmt: str = "ros1"
    channels: int = 4
    rate: int = 16000
    sample_format: str = "S16LE"
    chunk: int = 1024  # samples per message
    chunks: int = 40
    drop: tuple[int, ...] = ()  # chunk indices left out of the bag (gaps)
    lane_drop: tuple[tuple[int, int], ...] = ()  # (channel, chunk) left out of one per-channel topic only
    repeat: tuple[int, ...] = ()  # chunk indices written twice (overlap)
    stamped: bool = True  # AudioDataStamped (header) or AudioData (receive time)
    info: bool = True  # write AudioInfo
    info_rate: int | None = None  # the rate the AudioInfo states (default: the real one, ``rate``)
    per_channel: bool = False  # one topic per channel: /audio/channel0..N-1
    frames: int = 0  # camera frames at 10 Hz
    raw_images: str | None = None  # None: CompressedImage jpeg; else an Image encoding
    joints: int = 0  # JointState messages at 50 Hz
    tf: int = 0  # /tf odom->base_link messages at 20 Hz
    stamp_end: bool = False  # stamps mark the chunk's last sample + 1 (driver style)
    seed: int = 0
    audio_topic: str = "/kinect/audio"
    extra: dict = field(default_factory=dict)
    corrupt: tuple[tuple[str, int], ...] = ()  # (kind, index): that message's bytes cut in half (undecodable)
    camera_infos: int = 1  # CameraInfo messages (with frames), the k-th at T0 + k * 100 ms
    chunk_bytes: int | None = None  # ROS 1 / MCAP chunk size (None: the writers' default, 1 MiB)


def signal(spec: Spec) -> np.ndarray:
    """The full (chunks * chunk, channels) signal, before drops: distinct per channel."""
    rng = np.random.default_rng(spec.seed)
    n = spec.chunks * spec.chunk
    if spec.sample_format == "F32LE":
        return rng.uniform(-0.9, 0.9, (n, spec.channels)).astype(np.float32)
    if spec.sample_format == "S32LE":
        return rng.integers(-(2**31), 2**31 - 1, (n, spec.channels), dtype=np.int64).astype(np.int32)
    x = rng.integers(-20000, 20000, (n, spec.channels)).astype(np.int16)
    x[:, :] += (np.arange(spec.channels) * 1000).astype(np.int16)  # channel fingerprint
    return x


def chunk_ns(spec: Spec, i: int) -> int:
    return T0 + round(i * spec.chunk * 1e9 / spec.rate)


def jpeg(i: int, w: int = 64, h: int = 48) -> bytes:
    img = np.full((h, w, 3), (i * 7) % 255, np.uint8)
    cv2.putText(img, str(i), (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 255), 2)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def raw_image(i: int, encoding: str, w: int = 32, h: int = 24) -> np.ndarray:
    rng = np.random.default_rng(i)
    if encoding in ("rgb8", "bgr8"):
        return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    if encoding == "mono8":
        return rng.integers(0, 256, (h, w), dtype=np.uint8)
    if encoding in ("16UC1", "mono16"):
        return rng.integers(0, 65536, (h, w), dtype=np.uint16)
    if encoding == "32FC1":
        return rng.uniform(0, 10, (h, w)).astype(np.float32)
    raise ValueError(encoding)


def write_bag(path: Path, spec: Spec) -> np.ndarray:
    """Write the bag; returns the signal it carries (drops included, as (samples, channels))."""
    sig = signal(spec)
    with BagWriter(path, spec.fmt, overwrite=True) as writer:
        bag = _Corrupting(writer, spec.corrupt)
        if spec.chunk_bytes is not None:
            inner = writer._writer
            getattr(inner, "storage", inner).chunk_threshold = spec.chunk_bytes
        m = writer.msgs
        if spec.info:
            ch = 1 if spec.per_channel else spec.channels
            bag.write("/audio_info", T.AUDIO_INFO, T0 - 1000,
                      m.audio_info(ch, spec.info_rate or spec.rate, spec.sample_format))
        events = []
        for i in range(spec.chunks):
            if i in spec.drop:
                continue
            for _rep in range(2 if i in spec.repeat else 1):
                events.append(("audio", chunk_ns(spec, i), i))
        for k in range(spec.frames):
            events.append(("frame", T0 + k * 100_000_000, k))
        for k in range(spec.joints):
            events.append(("joint", T0 + k * 20_000_000, k))
        for k in range(spec.tf):
            events.append(("tf", T0 + k * 50_000_000, k))
        events.sort(key=lambda e: (e[1], e[0]))
        for k in range(spec.camera_infos if spec.frames else 0):
            bag.write("/camera/rgb/camera_info", T.CAMERA_INFO, T0 + k * 100_000_000,
                      m.camera_info(T0 + k * 100_000_000, "camera_rgb_optical_frame", 64, 48, 525.0, 526.0, 31.5,
                                    23.5, (0.1, -0.2, 0.0, 0.0, 0.01)), ("caminfo", k))
        for kind, t, i in events:
            bag.key = (kind, i)
            if kind == "audio":
                block = sig[i * spec.chunk:(i + 1) * spec.chunk]
                stamp = t + round(spec.chunk * 1e9 / spec.rate) if spec.stamp_end else t
                recv = stamp + 2_000_000
                lanes = [block[:, c:c + 1] for c in range(spec.channels)] if spec.per_channel else [block]
                for c, lane in enumerate(lanes):
                    if (c, i) in spec.lane_drop:
                        continue
                    topic = f"/audio/channel{c}" if spec.per_channel else spec.audio_topic
                    payload = np.ascontiguousarray(lane).tobytes()
                    if spec.stamped:
                        bag.write(topic, T.AUDIO_DATA_STAMPED, recv, m.audio_data_stamped(stamp, payload))
                    else:
                        bag.write(topic, T.AUDIO_DATA, stamp, m.audio_data(payload))
            elif kind == "frame":
                if spec.raw_images:
                    bag.write("/camera/rgb/image_raw", T.IMAGE, t + 5_000_000,
                              m.image(t, "camera_rgb_optical_frame", raw_image(i, spec.raw_images),
                                      spec.raw_images))
                else:
                    bag.write("/camera/rgb/image_raw/compressed", T.COMPRESSED_IMAGE, t + 5_000_000,
                              m.compressed_image(t, "camera_rgb_optical_frame", jpeg(i)))
            elif kind == "joint":
                bag.write("/joint_states", T.JOINT_STATE, t + 1_000_000,
                          m.joint_state(t, ["torso_lift_joint", "head_pan_joint", "head_tilt_joint"],
                                        [0.1, 0.01 * i, -0.002 * i]))
            elif kind == "tf":
                bag.write("/tf", T.TF_MESSAGE, t + 1_000_000, m.tf(t, "odom", "base_link", 0.01 * i, 0.5, 0.0,
                                                                    0.02 * i))
    return sig


class _Corrupting:
    """A BagWriter that cuts the messages named in ``corrupt`` in half (the one at ``key`` by default)."""

    def __init__(self, writer: BagWriter, corrupt: tuple[tuple[str, int], ...]) -> None:
        self.writer, self.corrupt = writer, set(corrupt)
        self.key: tuple[str, int] = ("", -1)

    def write(self, topic: str, msgtype: str, stamp_ns: int, msg: object, key: tuple[str, int] | None = None) -> None:
        data = self.writer.serialize(msg, msgtype)
        if (key or self.key) in self.corrupt:
            data = data[:len(data) // 2]
        self.writer.write_raw(topic, msgtype, stamp_ns, data)


def mp3_packets(pcm: np.ndarray, rate: int, step: int, kbps: int = 64, flush: bool = False) -> list[bytes]:
    """``pcm`` (samples, channels) int16 through LAME (lameenc), one packet per ``step`` input samples.

    Without ``flush`` the stream ends as a live one is cut (the encoder's last frames never come).
    """
    import lameenc

    enc = lameenc.Encoder()
    enc.set_bit_rate(kbps)
    enc.set_in_sample_rate(rate)
    enc.set_channels(pcm.shape[1])
    enc.set_quality(2)
    packets = [bytes(enc.encode(np.ascontiguousarray(pcm[i:i + step]).tobytes())) for i in range(0, len(pcm), step)]
    if flush:
        packets[-1] += bytes(enc.flush())
    return packets


def lame_info_frame(first: bytes, frames: int, delay: int, padding: int, crc_ok: bool = True) -> bytes:
    """A LAME "Info" tag frame (rev 1) for a CBR stream whose first frame header is ``first[:4]``.

    The layout of the LAME tag specification: the Xing header (flags, frame
    and byte counts, TOC, quality) after the side information, then the LAME
    extension with the 12-bit encoder delay and padding, closed by the
    CRC-16 of the frame up to it.
    """
    import struct

    from vbcli.bag.mp3 import crc16, frame_at

    head = bytearray(first[:4])
    head[1] |= 1  # no CRC protection
    head[2] &= 0xFD  # no padding slot
    got = frame_at(bytes(head), 0)
    assert got is not None
    frame = bytearray(got[0])
    frame[:4] = head
    mpeg1, mono = (head[1] >> 3) & 3 == 3, head[3] >> 6 == 3
    at = 4 + ((17 if mono else 32) if mpeg1 else (9 if mono else 17))
    frame[at:at + 8] = b"Info" + struct.pack(">I", 0xF)
    frame[at + 8:at + 16] = struct.pack(">II", frames, frames * got[0])
    frame[at + 16:at + 116] = bytes(range(0, 200, 2))
    frame[at + 116:at + 120] = struct.pack(">I", 57)
    lame = at + 120
    frame[lame:lame + 11] = b"LAME3.100" + bytes([0x01, 70])
    frame[lame + 21:lame + 24] = bytes([delay >> 4, ((delay & 0xF) << 4) | (padding >> 8), padding & 0xFF])
    crc = crc16(bytes(frame[:lame + 34])) ^ (0 if crc_ok else 1)
    frame[lame + 34:lame + 36] = struct.pack(">H", crc)
    return bytes(frame)


def mp3_frames(pcm: np.ndarray, rate: int, vbr_quality: int | None = 2, kbps: int = 128) -> list[bytes]:
    """``pcm`` (samples, channels) int16 through LAME, flushed, cut into its MPEG frames (one per packet).

    ``vbr_quality``: LAME's VBR mode at this quality (0 best .. 9), else CBR at ``kbps``.  LAME's
    buffer API writes no Xing/Info frame, as a live audio_capture stream has none.
    """
    import lameenc

    from vbcli.bag.mp3 import frame_at

    enc = lameenc.Encoder()
    enc.set_in_sample_rate(rate)
    enc.set_channels(pcm.shape[1])
    enc.set_quality(2)
    if vbr_quality is None:
        enc.set_bit_rate(kbps)
    else:
        enc.set_vbr(4)  # vbr_default (mtrh)
        enc.set_vbr_quality(vbr_quality)
    data = bytes(enc.encode(np.ascontiguousarray(pcm).tobytes())) + bytes(enc.flush())
    frames, pos = [], 0
    while pos < len(data):
        head = frame_at(data, pos)
        assert head is not None, f"no frame header at byte {pos}"
        frames.append(data[pos:pos + head[0]])
        pos += head[0]
    return frames
