"""Camera frames from bag messages: written as recorded (CompressedImage) or losslessly (Image).

* ``sensor_msgs/CompressedImage``: the bytes are written unchanged
  (``frames/000000.jpg`` or ``.png``, from the data's magic bytes); of
  image_transport's ``compressedDepth`` the PNG behind its 12-byte header.
* ``sensor_msgs/Image``: 8- and 16-bit encodings become binary PPM (colour;
  rgb8 is stored so that ``cv2.imread`` gives the right BGR image) or PGM
  (mono8, mono16, 16UC1, Bayer mosaics, as grey), with alpha PNG; float and
  signed encodings (32FC1 depth, 16SC1...) become TIFF, which keeps float32
  and int16 exactly.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vbcli.bag.framesink import TRANSFORMS, FrameSink, SinkError, write_file
from vbcli.errors import BagError, MessageError
from vbcli.take import FRAMES_DIR, FRAMES_INDEX, TABLES

LOG = logging.getLogger("vbcli.bag")

# ROS image encoding -> (dtype, channels, colour order or "")
RAW_ENCODINGS: dict[str, tuple[str, int, str]] = {
    "rgb8": ("u1", 3, "rgb"), "bgr8": ("u1", 3, "bgr"), "rgba8": ("u1", 4, "rgba"), "bgra8": ("u1", 4, "bgra"),
    "rgb16": ("u2", 3, "rgb"), "bgr16": ("u2", 3, "bgr"),
    "mono8": ("u1", 1, ""), "mono16": ("u2", 1, ""),
    "8UC1": ("u1", 1, ""), "8UC3": ("u1", 3, "bgr"), "8UC4": ("u1", 4, "bgra"),
    "16UC1": ("u2", 1, ""), "16SC1": ("i2", 1, ""), "32SC1": ("i4", 1, ""),
    "32FC1": ("f4", 1, ""), "64FC1": ("f8", 1, ""),
    "bayer_rggb8": ("u1", 1, ""), "bayer_bggr8": ("u1", 1, ""), "bayer_gbrg8": ("u1", 1, ""),
    "bayer_grbg8": ("u1", 1, ""), "bayer_rggb16": ("u2", 1, ""), "bayer_bggr16": ("u2", 1, ""),
    "bayer_gbrg16": ("u2", 1, ""), "bayer_grbg16": ("u2", 1, ""),
}
PNG_FLAGS = [cv2.IMWRITE_PNG_COMPRESSION, 1]


def image_array(msg: Any, where: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` -> ``(height, width[, channels])`` array in OpenCV channel order."""
    enc = str(msg.encoding)
    if enc not in RAW_ENCODINGS:
        raise MessageError(f"{where}: image encoding {enc!r} is not supported",
                       hint=f"supported: {', '.join(RAW_ENCODINGS)}")
    dtype, chans, order = RAW_ENCODINGS[enc]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * chans * dt.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < h * step:
        raise MessageError(f"{where}: {enc} image {w}x{h} with step {step} needs {h * step} bytes, has {data.size}")
    arr = data[: h * step].reshape(h, step)[:, :row].copy().view(dt).astype(dt.newbyteorder("="))
    arr = arr.reshape(h, w, chans) if chans > 1 else arr.reshape(h, w)
    if order == "rgb":
        arr = arr[..., ::-1]
    elif order == "rgba":
        arr = arr[..., [2, 1, 0, 3]]
    return np.ascontiguousarray(arr)


@dataclass(frozen=True)
class _ImageFields:
    """The fields of a ``sensor_msgs/Image`` that :func:`image_array` reads."""

    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: Any


def lossless_format(arr: np.ndarray) -> str:
    """The file format a decoded image is stored in: binary PGM (grey) or PPM (colour) for 8- and
    16-bit images -- the pixels as they are behind a short header, ~40x faster to write than PNG
    (0.27 vs 25 ms for 640x480 colour) and as large as in the bag --, PNG with alpha, TIFF for float
    and signed depth (which keeps them exactly)."""
    if arr.dtype not in (np.uint8, np.uint16):
        return "tiff"
    channels = 1 if arr.ndim == 2 else arr.shape[2]
    return {1: "pgm", 3: "ppm"}.get(channels, "png")


COMPRESSED_DEPTH_HEADER = 12  # image_transport's compressedDepth: int32 format + float32[2] depth quantisation

# (leading bytes, offset, file extension) of the formats OpenCV's imread reads, told apart by content.
_SIGNATURES: tuple[tuple[bytes, int, str], ...] = (
    (b"\xff\xd8\xff", 0, "jpg"), (b"\x89PNG\r\n\x1a\n", 0, "png"), (b"WEBP", 8, "webp"),
    (b"II*\x00", 0, "tiff"), (b"MM\x00*", 0, "tiff"), (b"II+\x00", 0, "tiff"), (b"MM\x00+", 0, "tiff"),
    (b"BM", 0, "bmp"), (b"P1", 0, "pbm"), (b"P4", 0, "pbm"), (b"P2", 0, "pgm"), (b"P5", 0, "pgm"),
    (b"P3", 0, "ppm"), (b"P6", 0, "ppm"), (b"P7", 0, "pam"), (b"PF", 0, "pfm"), (b"Pf", 0, "pfm"),
    (b"\x00\x00\x00\x0cjP  \r\n\x87\n", 0, "jp2"), (b"\xff\x4f\xff\x51", 0, "j2k"),
    (b"\x59\xa6\x6a\x95", 0, "ras"), (b"#?RADIANCE", 0, "hdr"), (b"#?RGBE", 0, "hdr"),
    (b"\x76\x2f\x31\x01", 0, "exr"), (b"GIF87a", 0, "gif"), (b"GIF89a", 0, "gif"),
    (b"ftypavif", 4, "avif"), (b"ftypavis", 4, "avif"),
)
SIGNATURE_BYTES = 16  # enough of a file's start for image_format


def image_format(head: bytes) -> str | None:
    """The file extension of the image format whose signature ``head`` starts with (None: unknown).

    The formats are those OpenCV's ``imread`` reads (whether this build has the codec is
    ``cv2.haveImageReader``'s answer); only the content counts, never a file name.
    """
    for magic, offset, ext in _SIGNATURES:
        if head[offset:offset + len(magic)] != magic:
            continue
        if ext == "webp" and not head.startswith(b"RIFF"):
            continue
        if magic[:1] == b"P" and len(magic) == 2 and head[2:3] not in (b" ", b"\t", b"\n", b"\r"):
            continue  # netpbm: the magic number is followed by white space
        return ext
    return None


def encoding_name(ext: str) -> str:
    """``frames.encoding`` of a frame file extension (``jpg`` -> ``jpeg``, ``tif`` -> ``tiff``)."""
    return {"jpg": "jpeg", "jpe": "jpeg", "tif": "tiff"}.get(ext, ext)


def _compressed_ext(data: np.ndarray, fmt: str, where: str) -> tuple[str, int]:
    """The frame's file format from its magic bytes, and how many leading bytes are not the image."""
    head = bytes(data[:COMPRESSED_DEPTH_HEADER + SIGNATURE_BYTES])
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        if head[COMPRESSED_DEPTH_HEADER:].startswith(b"\x89PNG"):
            return "png", COMPRESSED_DEPTH_HEADER  # a 16-bit PNG of the depth in mm behind the header
        if image_format(head) is None:
            raise MessageError(f"{where}: compressedDepth image ({fmt!r}) that is not PNG (RVL?)",
                           hint="vbeam reads compressedDepth PNG; republish the depth as raw Image or PNG")
    ext = image_format(head)
    if ext is None:
        raise MessageError(f"{where}: compressed image format {fmt!r} is not an image format OpenCV reads "
                       f"(data starts {head[:8].hex()})",
                       hint="vbeam writes CompressedImage bytes as they are and reads JPEG, PNG, WebP, TIFF... "
                       "frames")
    return ext, 0


class FrameWriter:
    """Writes kept frames into ``root/frames`` and indexes them in ``root/frames.csv``.

    Thinning: ``every`` keeps frames 0, N, 2N... of those received;
    ``max_fps`` keeps at most one frame per ``1/max_fps`` slot of stamp time.
    Frames whose stamp does not increase are dropped (the index must be
    strictly increasing) and counted in ``dropped``.
    """

    def __init__(self, root: Path, topic: str, every: int = 1, max_fps: float | None = None,
                 workers: int = 1) -> None:
        self.root = root
        self._root = str(root)
        self.topic = topic
        self.every = max(1, every)
        self.period_ns = int(1e9 / max_fps) if max_fps else 0
        (root / FRAMES_DIR).mkdir(exist_ok=True)
        self.received = 0
        self.count = 0
        self.dropped = 0
        self.width = 0
        self.height = 0
        self.encoding = ""  # the frames' formats, "+"-joined in order of appearance when they differ
        self._encodings: list[str] = []
        self.ros_encoding = ""
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._slot: int | None = None
        # Worker processes hash and write the frames (and stream the index) while the bag is read.
        self._sink = FrameSink(str(root), str(root / FRAMES_INDEX), TABLES["frames"].header_for(), workers)
        self._done = False

    def wants(self, stamp_ns: int) -> bool:
        """Thinning decision for the next received frame (counts it as received)."""
        index = self.received
        self.received += 1
        if index % self.every:
            return False
        if self.period_ns:
            slot = 0 if self.first_ns is None else (stamp_ns - self.first_ns) // self.period_ns
            if self._slot is not None and slot <= self._slot:
                return False
        if self.last_ns is not None and stamp_ns <= self.last_ns:
            self.dropped += 1
            if self.dropped == 1:
                LOG.warning("%s: frame stamp %d ns does not increase (previous %d ns); dropping such frames",
                            self.topic, stamp_ns, self.last_ns)
            return False
        return True

    def add_raw(self, stamp_ns: int, height: int, width: int, encoding: str, bigendian: int, step: int,
                data: Any, where: tuple[str, int] | None = None) -> None:
        """Write a kept ``sensor_msgs/Image`` (its fields; ``data`` a uint8 array) losslessly.

        8-bit grey/colour and 16-bit grey rows without padding become PGM/PPM straight from the
        bytes (``where``: their place in the bag, for the worker to copy from); anything else is
        decoded (:func:`image_array`) and encoded (:meth:`add_array`).
        """
        where_s = f"{self.topic} frame {self.received - 1}"
        dtype, chans, order = RAW_ENCODINGS.get(encoding, ("", 0, ""))
        size = np.dtype(dtype).itemsize if dtype else 0
        direct = (dtype in ("u1", "u2") and chans in (1, 3) and not (size == 2 and chans == 3)
                  and step == width * chans * size and width > 0 and height > 0)
        if not direct:
            msg = _ImageFields(height, width, encoding, bigendian, step, data)
            self.add_array(stamp_ns, image_array(msg, where_s), encoding)
            return
        payload = np.asarray(data, dtype=np.uint8)[: height * step]
        if payload.size < height * step:
            raise MessageError(f"{where_s}: {encoding} image {width}x{height} with step {step} needs "
                           f"{height * step} bytes, has {payload.size}")
        transform = "swap3" if order == "bgr" else "swap16" if size == 2 and not bigendian else ""
        header = f"P{5 if chans == 1 else 6}\n{width} {height}\n{255 if size == 1 else 65535}\n".encode()
        self.add_bytes(stamp_ns, payload.data, "pgm" if chans == 1 else "ppm", (height, width), encoding,
                       where, header, transform)

    def add_compressed(self, stamp_ns: int, payload: Any, fmt: str, where: tuple[str, int] | None = None) -> None:
        """Write a kept CompressedImage's ``data`` (uint8 array or bytes) as it is; ``fmt`` is its ``format``.

        ``where``: ``(file, byte offset)`` of ``payload`` in the bag when it lies there contiguously
        (the writer then reads it back from the file instead of receiving it).
        """
        data = np.asarray(payload, dtype=np.uint8)
        ext, skip = _compressed_ext(data, fmt, f"{self.topic} frame {self.received - 1}")
        if skip:
            data = data[skip:]
            where = None if where is None else (where[0], where[1] + skip)
        self.add_bytes(stamp_ns, data.data, ext, None, fmt, where)

    def add_array(self, stamp_ns: int, arr: np.ndarray, label: str) -> None:
        """Write a decoded image (OpenCV channel order) losslessly: :func:`lossless_format`."""
        ext = lossless_format(arr)
        ok, buf = cv2.imencode(f".{ext}", arr, PNG_FLAGS if ext == "png" else [])
        if not ok:
            raise BagError(f"{self.topic}: cannot encode a {label} image as {ext}")
        self.add_bytes(stamp_ns, buf.tobytes(), ext, arr.shape[:2], label)

    def add_bytes(self, stamp_ns: int, payload: bytes | memoryview, ext: str, shape: tuple[int, ...] | None,
                  label: str, where: tuple[str, int] | None = None, prefix: bytes = b"",
                  transform: str = "") -> None:
        """Write an encoded frame as it is; ``shape`` (height, width) is needed for the first one.

        The file is ``prefix`` + ``payload`` through ``transform`` (``framesink.TRANSFORMS``).
        """
        if not self.encoding:
            if shape is None:
                img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise MessageError(f"{self.topic}: frame {self.count} cannot be decoded as {ext}")
                shape = img.shape[:2]
            self.height, self.width = int(shape[0]), int(shape[1])
            self.ros_encoding = label
        if encoding_name(ext) not in self._encodings:
            self._encodings.append(encoding_name(ext))
            self.encoding = "+".join(self._encodings)
        rel = f"{FRAMES_DIR}/{self.count:06d}.{ext}"
        if where is not None:
            self._sink.add((self.count, stamp_ns, rel, where[0], where[1], len(payload), prefix, transform))
        else:
            if transform:
                payload = TRANSFORMS[transform](memoryview(payload))
            try:
                write_file(os.path.join(self._root, rel), payload, prefix)
            except OSError as exc:
                raise BagError(f"{self.topic}: cannot write frame {self.count} into {self.root / FRAMES_DIR}: "
                               f"{exc.strerror}", hint="check the free space and permissions of the output "
                               "directory") from exc
            self._sink.add((self.count, stamp_ns, rel, "", 0, len(prefix) + len(payload), b"", ""))
        if self.first_ns is None:
            self.first_ns = stamp_ns
        if self.period_ns:
            self._slot = (stamp_ns - self.first_ns) // self.period_ns
        self.last_ns = stamp_ns
        self.count += 1

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Wait for the worker to write the pending frames (raising its failure); frames.csv is complete."""
        if self._done:
            return
        self._done = True
        try:
            written = self._sink.close()
        except SinkError as exc:
            raise BagError(f"{self.topic}: writing frames into {self.root / FRAMES_DIR} failed: {exc.strerror}"
                           + (f" ({exc.filename})" if exc.filename else ""),
                           hint="check the free space and permissions of the output directory") from exc
        if written != self.count:
            raise BagError(f"{self.topic}: the frame writer wrote {written} of {self.count} frames")

    def abort(self) -> None:
        """Stop writing (the take is discarded)."""
        self._done = True
        self._sink.abort()
