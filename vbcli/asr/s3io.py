"""Sphinx acoustic-model files: the Sphinx-3 binary parameter files and PocketSphinx's ``sendump``.

**Sphinx-3 binary parameter files** (``means``, ``variances``,
``mixture_weights``, ``transition_matrices``): the line ``s3``, then
``key value`` lines (``version 1.0``, optionally ``chksum0 yes``), then a
line ending in ``endhdr`` (padded with spaces so that the binary part
starts on a 4-byte boundary), then the 32-bit byte-order mark
``0x11223344`` in the file's byte order, then int32 dimensions, the int32
count of float32 values, the float32 values in C order and, with
``chksum0``, a uint32 checksum.  The dimensions are

* mixture weights: ``n_senones, n_streams, n_densities``;
* Gaussians (means, variances): ``n_codebooks, n_streams, n_densities``,
  then one vector length per stream;
* transition matrices: ``n_matrices, n_emitting_states, n_states``.

``write_mixw`` writes mixture weights in the form SphinxTrain's ``bw``
reads back: no ``chksum0`` line (bw 1.0.8 fails to initialise on a mixture
weights file that declares one) and so no checksum.  The checksum of files
read is skipped, not verified (their size is).

**sendump** (PocketSphinx's quantised mixture weights): length-prefixed
NUL-terminated header strings (int32 length, then the bytes) until a length
of 0; the strings may set ``feature_count``, ``mixture_count``,
``model_count``, ``cluster_count``, ``cluster_bits`` and ``mixw_shift``.
Without clusters the int32 row and column counts (densities, senones)
follow, then for every stream and density one byte per senone: the weight
``w`` as ``-log_1.0001(w) >> mixw_shift`` (default shift 10), 255 for
weights too small to tell apart.  The byte order is the one in which the
first length is a plausible string length (1..999).  The 4-bit clustered
variant is refused.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vbcli.errors import DecoderError
from vbcli.fsio import write_bytes

S3_MAGIC = 0x11223344
LOG_BASE = 1.0001  # the log base of Sphinx's integer log domain
DEFAULT_MIXW_SHIFT = 10


@dataclass(frozen=True)
class S3File:
    """A parsed Sphinx-3 binary parameter file."""

    attributes: dict[str, str]
    dims: tuple[int, ...]
    data: np.ndarray  # float32, flat
    vector_lengths: tuple[int, ...] = ()  # Gaussian files only


def _bad(path: str | os.PathLike[str], what: str) -> DecoderError:
    return DecoderError(f"{path}: not a valid Sphinx model file: {what}",
                        hint="the acoustic model directory is damaged or of another kind; reinstall or re-make it")


def _parse(path: str | os.PathLike[str], n_dims: int, gaussian: bool = False) -> S3File:
    raw = Path(path).read_bytes()
    if not raw.startswith(b"s3\n"):
        raise _bad(path, "it does not start with the line 's3'")
    end = raw.find(b"endhdr\n")
    if end < 0:
        raise _bad(path, "no 'endhdr' line")
    attributes: dict[str, str] = {}
    for line in raw[3:end].decode("ascii", "replace").splitlines():
        key, _, value = line.strip().partition(" ")
        if key:
            attributes[key] = value.strip()
    pos = end + len(b"endhdr\n")
    if len(raw) < pos + 4:
        raise _bad(path, "truncated after the header")
    magic = struct.unpack_from("<I", raw, pos)[0]
    if magic == S3_MAGIC:
        order = "<"
    elif magic == struct.unpack(">I", struct.pack("<I", S3_MAGIC))[0]:
        order = ">"
    else:
        raise _bad(path, f"byte-order mark {magic:#010x}, expected 0x11223344")
    pos += 4

    def ints(n: int) -> tuple[int, ...]:
        nonlocal pos
        if len(raw) < pos + 4 * n:
            raise _bad(path, "truncated in the dimensions")
        vals = struct.unpack_from(f"{order}{n}i", raw, pos)
        pos += 4 * n
        return tuple(int(v) for v in vals)

    dims = ints(n_dims)
    lengths = ints(dims[1]) if gaussian else ()
    (count,) = ints(1)
    per = dims[0] * dims[2] * sum(lengths) if gaussian else math.prod(dims)
    if min(dims, default=0) <= 0 or count != per:
        raise _bad(path, f"dimensions {dims} {lengths or ''} do not give its value count {count}")
    tail = len(raw) - pos - 4 * count
    expected_tail = 4 if "chksum0" in attributes else 0
    if tail != expected_tail:
        raise _bad(path, f"{len(raw)} bytes, expected {pos + 4 * count + expected_tail} for dimensions {dims}")
    data = np.frombuffer(raw, dtype=f"{order}f4", count=count, offset=pos).astype(np.float32)
    return S3File(attributes, dims, data, lengths)


def _header(attributes: dict[str, str]) -> bytes:
    head = "s3\n" + "".join(f"{k} {v}\n" for k, v in attributes.items())
    pad = -(len(head) + len("endhdr\n")) % 4
    return (head + " " * pad + "endhdr\n").encode("ascii")


def read_mixw(path: str | os.PathLike[str]) -> np.ndarray:
    """Mixture weights ``(n_senones, n_streams, n_densities)`` float32."""
    f = _parse(path, 3)
    return f.data.reshape(f.dims)


def mixw_bytes(mixw: np.ndarray) -> bytes:
    """The Sphinx-3 mixture-weights file of ``mixw`` ``(n_senones, n_streams, n_densities)``, little endian."""
    w = np.asarray(mixw, dtype="<f4")
    if w.ndim != 3 or min(w.shape) == 0:
        raise ValueError(f"mixture weights must be (senones, streams, densities), got shape {w.shape}")
    dims = struct.pack("<I4i", S3_MAGIC, *w.shape, w.size)
    return _header({"version": "1.0"}) + dims + w.tobytes()


def write_mixw(path: str | os.PathLike[str], mixw: np.ndarray, overwrite: bool = False) -> None:
    write_bytes(path, mixw_bytes(mixw), overwrite=overwrite)


def read_gaussians(path: str | os.PathLike[str]) -> list[np.ndarray]:
    """Means or variances: one ``(n_codebooks, n_densities, vector_length)`` float32 array per stream."""
    f = _parse(path, 3, gaussian=True)
    n_cb, n_streams, n_dens = f.dims
    blocks = f.data.reshape(n_cb, n_dens * sum(f.vector_lengths))
    # within a codebook the values are stream by stream, density by density
    out = []
    start = 0
    for length in f.vector_lengths:
        stop = start + n_dens * length
        out.append(blocks[:, start:stop].reshape(n_cb, n_dens, length))
        start = stop
    if n_streams != len(out):
        raise _bad(path, "stream count and vector lengths disagree")
    return out


def read_tmat(path: str | os.PathLike[str]) -> np.ndarray:
    """Transition matrices ``(n_matrices, n_emitting_states, n_states)`` float32."""
    f = _parse(path, 3)
    return f.data.reshape(f.dims)


@dataclass(frozen=True)
class Sendump:
    """PocketSphinx's quantised mixture weights."""

    header: tuple[str, ...]  # the header strings, NULs removed
    quantised: np.ndarray  # uint8 (n_streams, n_densities, n_senones): -log_1.0001(w) >> shift
    shift: int

    @property
    def n_senones(self) -> int:
        return int(self.quantised.shape[2])

    def mixw(self, renormalise: bool = True) -> np.ndarray:
        """Mixture weights ``(n_senones, n_streams, n_densities)`` float64.

        PocketSphinx quantises ``-log_1.0001(w)`` by truncation, so byte ``q`` stands for
        ``((q - 1) 2^shift, q 2^shift]``: each weight is taken at the centre of its interval.
        With ``renormalise`` each senone's weights per stream then sum to one (at the centres
        the sums are 0.96-1.04 for the bundled en-us model; at ``q 2^shift`` they would be 0.91-0.99).
        """
        log_w = -((self.quantised.astype(np.float64) - 0.5) * float(1 << self.shift)) * math.log(LOG_BASE)
        w = np.exp(np.transpose(log_w, (2, 0, 1)))
        if renormalise:
            w /= w.sum(axis=2, keepdims=True)
        return w


def read_sendump(path: str | os.PathLike[str]) -> Sendump:
    raw = Path(path).read_bytes()
    if len(raw) < 4:
        raise _bad(path, "shorter than one header length")
    order = "<"
    first = struct.unpack_from("<i", raw, 0)[0]
    if not 1 <= first <= 999:
        order = ">"
        first = struct.unpack_from(">i", raw, 0)[0]
        if not 1 <= first <= 999:
            raise _bad(path, "its first header length is not 1..999 in either byte order (not a sendump)")
    pos = 0
    header: list[str] = []
    fields: dict[str, int] = {}
    while True:
        if len(raw) < pos + 4:
            raise _bad(path, "truncated in the header")
        n = struct.unpack_from(f"{order}i", raw, pos)[0]
        pos += 4
        if n == 0:
            break
        if n < 0 or len(raw) < pos + n:
            raise _bad(path, f"header string length {n} at byte {pos - 4}")
        text = raw[pos:pos + n].rstrip(b"\0").decode("ascii", "replace")
        pos += n
        header.append(text)
        key, _, value = text.partition(" ")
        if key in ("feature_count", "mixture_count", "model_count", "cluster_count", "cluster_bits", "mixw_shift"):
            try:
                fields[key] = int(value)
            except ValueError as exc:
                raise _bad(path, f"header {text!r} has no integer") from exc
    if fields.get("cluster_count", 0) != 0 or fields.get("cluster_bits", 8) != 8:
        raise _bad(path, "4-bit clustered mixture weights are not supported (only 8-bit sendump files)")
    if len(raw) < pos + 8:
        raise _bad(path, "truncated before the row and column counts")
    rows, cols = struct.unpack_from(f"{order}2i", raw, pos)
    pos += 8
    n_streams = fields.get("feature_count", 1)
    if rows <= 0 or cols <= 0 or n_streams <= 0:
        raise _bad(path, f"{rows} densities x {cols} senones x {n_streams} streams")
    size = n_streams * rows * cols
    if len(raw) != pos + size:
        raise _bad(path, f"{len(raw)} bytes, expected {pos + size} for {n_streams} streams x {rows} densities "
                         f"x {cols} senones")
    q = np.frombuffer(raw, dtype=np.uint8, count=size, offset=pos).reshape(n_streams, rows, cols).copy()
    return Sendump(tuple(header), q, fields.get("mixw_shift", DEFAULT_MIXW_SHIFT))


@dataclass(frozen=True)
class TextMdef:
    """What vbeam needs of a text model definition (``pocketsphinx_mdef_convert -text``)."""

    ciphones: tuple[str, ...]  # in codebook order (PTM: codebook i belongs to CI phone i)
    n_tied_states: int
    n_tied_ci_states: int
    senone_phone: np.ndarray  # (n_tied_states,) index into ciphones of each senone's base phone


def read_text_mdef(path: str | os.PathLike[str]) -> TextMdef:
    """The line ``0.3``, lines ``N n_base`` ... then one line per phone: ``base left right position attribute tmat
    state-ids... N`` (CI phones first, with ``-`` for the context)."""
    counts: dict[str, int] = {}
    phones: list[str] = []
    index: dict[str, int] = {}
    senone_phone: np.ndarray | None = None
    lines = Path(path).read_text(encoding="ascii", errors="replace").splitlines()
    if not lines or lines[0].strip() != "0.3":
        raise _bad(path, "a text model definition starts with its version line 0.3")
    for line in lines[1:]:
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) == 2 and parts[1].startswith("n_"):
            counts[parts[1]] = int(parts[0])
            continue
        if len(parts) < 8 or "n_tied_state" not in counts:
            raise _bad(path, f"unexpected line {line.strip()!r}")
        if senone_phone is None:
            senone_phone = np.full(counts["n_tied_state"], -1, dtype=np.int32)
        if parts[1:4] == ["-", "-", "-"]:
            index[parts[0]] = len(phones)
            phones.append(parts[0])
        if parts[0] not in index:
            raise _bad(path, f"phone {parts[0]!r} has no context-independent line before it")
        try:
            states = [int(v) for v in parts[6:-1]]
        except ValueError as exc:
            raise _bad(path, f"state ids of {line.strip()!r}") from exc
        if any(not 0 <= st < len(senone_phone) for st in states):
            raise _bad(path, f"a state id beyond n_tied_state in {line.strip()!r}")
        senone_phone[states] = index[parts[0]]
    if "n_base" not in counts or len(phones) != counts["n_base"] or senone_phone is None:
        raise _bad(path, f"a text model definition with n_base CI phones (found {len(phones)} of "
                         f"{counts.get('n_base')})")
    return TextMdef(tuple(phones), counts["n_tied_state"], counts.get("n_tied_ci_state", 0), senone_phone)
