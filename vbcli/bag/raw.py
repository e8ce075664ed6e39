"""Fast decoders for the few fixed-layout messages that make up most of a bag.

The extract pass needs only a handful of fields of its bulk messages: the
header stamp, a CompressedImage's ``format`` and ``data``, an audio chunk's
``data``, a JointState's ``name`` and ``position``.  rosbags' ``deserialize``
builds the whole message object (header, nested dataclasses, every array);
these decoders slice the raw bytes at the offsets the standard definitions
fix instead, for ROS 1 and little-endian CDR (ROS 2) serialisation.

:func:`decoder` returns, for one message type, a callable ``raw -> tuple``.
It is the fast path only when the bag's definition of the type (and of every
type nested in it) is the standard one (the stock Noetic/Humble typestore
with audio_common_msgs); otherwise, and for any message the fast path cannot
read (big-endian CDR, a length running past the end), it is the given slow
function applied to rosbags' ``deserialize`` -- both give the same tuple.

Tuples (``stamp_ns`` = header stamp in ns, 0 for a type without header):

* CompressedImage: ``(stamp_ns, format, data)``
* Image: ``(stamp_ns, height, width, encoding, is_bigendian, step, data)``
* AudioData / AudioDataStamped: ``(stamp_ns, data)``
* JointState: ``(stamp_ns, names, positions)``

``data`` is a ``uint8`` array viewing the raw bytes (no copy), ``positions``
a ``float64`` array.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from rosbags.typesys.store import Typestore

from vbcli.bag.types import (
    AUDIO_DATA,
    AUDIO_DATA_STAMPED,
    COMPRESSED_IMAGE,
    IMAGE,
    JOINT_STATE,
    Raw,
    typestore_for,
)
from vbcli.errors import MessageError

Decoded = tuple[Any, ...]
Decoder = Callable[[Raw], Decoded]
T = TypeVar("T")

_U32 = struct.Struct("<I")
_ROS1_HEADER = struct.Struct("<III")  # seq, secs, nsecs
_CDR_STAMP = struct.Struct("<iI")  # sec, nanosec
_CDR_LE = (b"\x00\x01",)  # plain little-endian CDR (XCDR1), what rmw writes; others: slow path
_CDR_START = 4  # CDR alignment counts from after the 4-byte encapsulation header


class _Unreadable(Exception):
    """The fast path cannot read this message (the slow path decides what it is)."""


def _u32(raw: Raw, pos: int, cdr: bool) -> tuple[int, int]:
    """A uint32 at ``pos`` (CDR: aligned to 4) -> (value, position after it)."""
    if cdr:
        pos += -(pos - _CDR_START) % 4
    if pos + 4 > len(raw):
        raise _Unreadable
    return _U32.unpack_from(raw, pos)[0], pos + 4


def _skip(raw: Raw, pos: int, cdr: bool) -> int:
    """Position after the string (or ``uint8[]``) at ``pos``."""
    size, pos = _u32(raw, pos, cdr)
    if pos + size > len(raw):
        raise _Unreadable
    return pos + size


def _string(raw: Raw, pos: int, cdr: bool) -> tuple[str, int]:
    """A string (ROS 1: length + bytes; CDR: length with the NUL + bytes + NUL)."""
    size, pos = _u32(raw, pos, cdr)
    end = pos + size
    if end > len(raw):
        raise _Unreadable
    return str(raw[pos:end - 1] if cdr and size else raw[pos:end], "utf-8"), end


def _header(raw: Raw, cdr: bool) -> tuple[int, int]:
    """``std_msgs/Header`` at the start of the message -> (stamp in ns, position after it)."""
    if cdr:
        if raw[:2] not in _CDR_LE or len(raw) < _CDR_START + 8:
            raise _Unreadable
        sec, nsec = _CDR_STAMP.unpack_from(raw, _CDR_START)
        pos = _CDR_START + 8
    else:
        if len(raw) < 12:
            raise _Unreadable
        _seq, sec, nsec = _ROS1_HEADER.unpack_from(raw, 0)
        pos = 12
    return sec * 1_000_000_000 + nsec, _skip(raw, pos, cdr)  # frame_id is not needed


def _bytes(raw: Raw, pos: int, cdr: bool) -> tuple[np.ndarray, int]:
    """A ``uint8[]`` -> (view of its bytes, position after it)."""
    size, pos = _u32(raw, pos, cdr)
    if pos + size > len(raw):
        raise _Unreadable
    return np.frombuffer(raw, np.uint8, size, pos), pos + size


def _strings(raw: Raw, pos: int, cdr: bool, memo: dict[str, Any]) -> tuple[list[str], int]:
    """A ``string[]`` -> (list, position after it).

    The encoding is self-delimiting, so the same bytes at the same position
    (CDR alignment) read as the same list: ``memo`` keeps the last one, as a
    JointState's names repeat message after message.
    """
    last = memo.get("strings")
    if last is not None and last[0] == pos and raw[pos:pos + len(last[1])] == last[1]:
        return list(last[2]), pos + len(last[1])
    start = pos
    count, pos = _u32(raw, pos, cdr)
    out = []
    for _ in range(count):
        text, pos = _string(raw, pos, cdr)
        out.append(text)
    memo["strings"] = (start, bytes(raw[start:pos]), out)
    return list(out), pos


def _doubles(raw: Raw, pos: int, cdr: bool) -> tuple[np.ndarray, int]:
    """A ``float64[]`` -> (array, position after it); CDR aligns the elements to 8."""
    count, pos = _u32(raw, pos, cdr)
    if cdr and count:
        pos += -(pos - _CDR_START) % 8
    end = pos + 8 * count
    if end > len(raw):
        raise _Unreadable
    return np.frombuffer(raw, "<f8", count, pos), end


def _start(raw: Raw, cdr: bool) -> int:
    """Position of the first field of a message without header."""
    if cdr and raw[:2] not in _CDR_LE:
        raise _Unreadable
    return _CDR_START if cdr else 0


def _compressed_image(raw: Raw, cdr: bool, memo: dict[str, Any]) -> Decoded:
    stamp, pos = _header(raw, cdr)
    fmt, pos = _string(raw, pos, cdr)
    data, _ = _bytes(raw, pos, cdr)
    return stamp, fmt, data


def _image(raw: Raw, cdr: bool, memo: dict[str, Any]) -> Decoded:
    stamp, pos = _header(raw, cdr)
    height, pos = _u32(raw, pos, cdr)
    width, pos = _u32(raw, pos, cdr)
    encoding, pos = _string(raw, pos, cdr)
    if pos + 1 > len(raw):
        raise _Unreadable
    bigendian = raw[pos]
    step, pos = _u32(raw, pos + 1, cdr)
    data, _ = _bytes(raw, pos, cdr)
    return stamp, height, width, encoding, bigendian, step, data


def _audio_data_stamped(raw: Raw, cdr: bool, memo: dict[str, Any]) -> Decoded:
    stamp, pos = _header(raw, cdr)
    data, _ = _bytes(raw, pos, cdr)
    return stamp, data


def _audio_data(raw: Raw, cdr: bool, memo: dict[str, Any]) -> Decoded:
    data, _ = _bytes(raw, _start(raw, cdr), cdr)
    return 0, data


def _joint_state(raw: Raw, cdr: bool, memo: dict[str, Any]) -> Decoded:
    stamp, pos = _header(raw, cdr)
    names, pos = _strings(raw, pos, cdr, memo)
    position, _ = _doubles(raw, pos, cdr)
    return stamp, names, position


FAST: dict[str, Callable[[Raw, bool, dict[str, Any]], Decoded]] = {
    COMPRESSED_IMAGE: _compressed_image,
    IMAGE: _image,
    AUDIO_DATA_STAMPED: _audio_data_stamped,
    AUDIO_DATA: _audio_data,
    JOINT_STATE: _joint_state,
}


def is_standard(store: Typestore, msgtype: str, ros: str) -> bool:
    """The bag's definition of ``msgtype`` and of all types nested in it equal the stock ones."""
    stock = typestore_for("ros1" if ros == "ros1" else "ros2").fielddefs
    todo, seen = [msgtype], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        mine = store.fielddefs.get(name)
        if mine is None or mine != stock.get(name):
            return False
        todo.extend(_nested(mine))
    return True


def _nested(fielddefs: Any) -> list[str]:
    """Names of the message types a type's fields refer to (directly or as array elements)."""
    out = []
    for _name, (node, detail) in fielddefs[1]:
        while isinstance(detail, tuple) and detail and isinstance(detail[0], tuple):
            node, detail = detail[0]  # array/sequence: look at the element type
        if isinstance(detail, str):
            out.append(detail)
    return out


def misfit(msgtype: str, exc: Exception) -> MessageError:
    """A decoded message without the fields vbeam reads (the bag's definition of its type is damaged
    or not the standard one)."""
    return MessageError(f"a {msgtype} message lacks the fields vbeam reads ({exc}): the bag's definition of "
                        f"{msgtype} is damaged or not the standard one")


def slow_decoder(msgtype: str, deserialize: Callable[[Raw, str], Any], slow: Callable[[Any], T]) -> Callable[[Raw], T]:
    """``raw -> slow(deserialize(raw))`` for ``msgtype``; a message without the fields ``slow``
    reads is a ``misfit``."""

    def slow_path(raw: Raw) -> T:
        msg = deserialize(raw, msgtype)
        try:
            return slow(msg)
        except (AttributeError, TypeError, IndexError, ValueError) as exc:
            raise misfit(msgtype, exc) from exc

    return slow_path


def decoder(store: Typestore, fmt: str, msgtype: str, deserialize: Callable[[Raw, str], Any],
            slow: Callable[[Any], Decoded]) -> Decoder:
    """``raw -> tuple`` for ``msgtype``: the fast path where it applies, else ``slow(deserialize(raw))``."""
    slow_path = slow_decoder(msgtype, deserialize, slow)
    fast = FAST.get(msgtype)
    if fast is None or not is_standard(store, msgtype, fmt):
        return slow_path
    cdr = fmt != "ros1"
    memo: dict[str, Any] = {}  # state one decoder keeps between messages (see _strings)

    def fast_path(raw: Raw) -> Decoded:
        try:
            return fast(raw, cdr, memo)
        except (_Unreadable, UnicodeDecodeError, ValueError):
            return slow_path(raw)

    return fast_path
