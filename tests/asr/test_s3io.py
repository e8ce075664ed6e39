"""Sphinx model files: the sendump reader, the mixture-weights writer and the parameter readers."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from vbcli.asr import s3io
from vbcli.asr.adapt import MIXW_FLOOR, run_tool, tools_available
from vbcli.asr.decoders import DecoderSpec, pocketsphinx_paths
from vbcli.errors import DecoderError

BASE = Path(str(pocketsphinx_paths(DecoderSpec())["hmm"]))
MISSING = tools_available()
needs_tools = pytest.mark.skipif(MISSING is not None, reason=f"SphinxTrain tools missing: {MISSING}")


def slow_sendump(path: Path) -> tuple[list[str], dict[tuple[int, int, int], int], tuple[int, int, int]]:
    """A reference decode, one field at a time: header strings, then byte (stream, density, senone)."""
    raw = path.read_bytes()
    pos = 0
    header = []
    while True:
        (n,) = struct.unpack("<i", raw[pos:pos + 4])
        pos += 4
        if n == 0:
            break
        header.append(raw[pos:pos + n].decode("ascii").rstrip("\0"))
        pos += n
    rows, cols = struct.unpack("<ii", raw[pos:pos + 8])
    pos += 8
    streams = int([h for h in header if h.startswith("feature_count")][0].split()[1])
    rng = np.random.default_rng(5)
    picks = {}
    for _ in range(3000):
        f, d, s = int(rng.integers(streams)), int(rng.integers(rows)), int(rng.integers(cols))
        picks[(f, d, s)] = raw[pos + (f * rows + d) * cols + s]
    return header, picks, (streams, rows, cols)


def test_sendump_matches_a_slow_reference_decode() -> None:
    dump = s3io.read_sendump(BASE / "sendump")
    header, picks, shape = slow_sendump(BASE / "sendump")
    assert dump.quantised.shape == shape == (3, 128, 5126)
    assert list(dump.header) == header
    assert dump.shift == 10
    for (f, d, s), value in picks.items():
        assert dump.quantised[f, d, s] == value


def test_sendump_weights_at_the_interval_centres_renormalised() -> None:
    dump = s3io.read_sendump(BASE / "sendump")
    raw = dump.mixw(renormalise=False)
    assert raw.shape == (5126, 3, 128)
    q = int(dump.quantised[1, 7, 42])
    assert raw[42, 1, 7] == pytest.approx(1.0001 ** (-(q - 0.5) * 1024))
    sums = raw.sum(axis=2)
    assert sums.min() > 0.95 and sums.max() < 1.05  # at the centres; at q * 1024 they would be 0.91-0.99
    norm = dump.mixw()
    np.testing.assert_allclose(norm.sum(axis=2), 1.0, rtol=1e-12)
    np.testing.assert_allclose(norm[42, 1], raw[42, 1] / sums[42, 1])


def _sendump_bytes(order: str, header: list[str], q: np.ndarray) -> bytes:
    out = b""
    for h in header:
        data = h.encode() + b"\0"
        out += struct.pack(f"{order}i", len(data)) + data
    out += struct.pack(f"{order}i", 0) + struct.pack(f"{order}ii", q.shape[1], q.shape[2])
    return out + q.astype(np.uint8).tobytes()


def test_big_endian_sendump_and_its_shift(tmp_path: Path) -> None:
    q = np.random.default_rng(1).integers(0, 256, (2, 4, 6))
    path = tmp_path / "sendump"
    path.write_bytes(_sendump_bytes(">", ["title", "feature_count 2", "mixw_shift 9"], q))
    dump = s3io.read_sendump(path)
    np.testing.assert_array_equal(dump.quantised, q)
    assert dump.shift == 9
    assert dump.mixw(renormalise=False)[5, 1, 3] == pytest.approx(1.0001 ** (-(q[1, 3, 5] - 0.5) * 512))


@pytest.mark.parametrize("damage, words", [
    (lambda b: b[:-2], "bytes, expected"),
    (lambda b: b[:-8], "truncated before the row and column counts"),
    (lambda b: b"\xff\xff\xff\x7f" + b[4:], "not a sendump"),
    (lambda b: _sendump_bytes("<", ["t", "feature_count 1", "cluster_count 16"], np.zeros((1, 2, 2))), "4-bit"),
])
def test_damaged_sendump_is_refused_by_name(tmp_path: Path, damage, words: str) -> None:  # type: ignore[no-untyped-def]
    good = _sendump_bytes("<", ["t", "feature_count 1"], np.zeros((1, 2, 3)))
    path = tmp_path / "sendump"
    path.write_bytes(damage(good))
    with pytest.raises(DecoderError, match=words) as err:
        s3io.read_sendump(path)
    assert str(path) in str(err.value)


def test_mixw_file_round_trip_and_header(tmp_path: Path) -> None:
    w = np.random.default_rng(2).random((7, 3, 5)).astype(np.float32)
    path = tmp_path / "mixture_weights"
    s3io.write_mixw(path, w)
    raw = path.read_bytes()
    end = raw.index(b"endhdr\n") + len(b"endhdr\n")
    assert raw.startswith(b"s3\nversion 1.0\n") and b"chksum0" not in raw[:end]  # bw refuses chksum0 here
    assert end % 4 == 0
    assert struct.unpack_from("<I4i", raw, end) == (0x11223344, 7, 3, 5, 105)
    assert len(raw) == end + 20 + 4 * 105
    np.testing.assert_array_equal(s3io.read_mixw(path), w)


def test_parameter_readers_on_the_bundled_model() -> None:
    means = s3io.read_gaussians(BASE / "means")
    assert [m.shape for m in means] == [(42, 128, 13)] * 3
    raw = (BASE / "means").read_bytes()
    start = raw.index(b"endhdr\n") + 7 + 4 + 4 * 3 + 4 * 3 + 4  # magic, dims, vector lengths, count
    flat = np.frombuffer(raw, "<f4", count=42 * 128 * 39, offset=start)
    assert means[0][0, 0, 0] == flat[0]
    assert means[1][0, 0, 0] == flat[128 * 13]  # within a codebook: stream by stream
    assert means[0][1, 0, 0] == flat[128 * 39]
    assert s3io.read_tmat(BASE / "transition_matrices").shape == (42, 3, 4)


def test_truncated_parameter_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "means"
    path.write_bytes((BASE / "means").read_bytes()[:1000])
    with pytest.raises(DecoderError, match="bytes, expected"):
        s3io.read_gaussians(path)


@needs_tools
def test_mixture_weights_round_trip_to_the_same_sendump(tmp_path: Path) -> None:
    """reader -> writer -> mk_s2sendump gives back the bundled sendump byte for byte."""
    mdef = tmp_path / "mdef.txt"
    run_tool("pocketsphinx_mdef_convert", ["-text", str(BASE / "mdef"), str(mdef)], tmp_path / "convert.log")
    text = s3io.read_text_mdef(mdef)
    assert text.n_tied_states == 5126 and len(text.ciphones) == 42
    assert [text.ciphones[i] for i in text.senone_phone[[0, 5, 6]]] == ["+NSN+", "+SPN+", "AA"]
    assert np.all(text.senone_phone >= 0)
    s3io.write_mixw(tmp_path / "mixw", s3io.read_sendump(BASE / "sendump").mixw().astype(np.float32))
    out = tmp_path / "sendump"
    run_tool("mk_s2sendump", ["-pocketsphinx", "yes", "-moddeffn", str(mdef), "-mixwfn", str(tmp_path / "mixw"),
                              "-mwfloor", repr(MIXW_FLOOR), "-sendumpfn", str(out)], tmp_path / "mk.log")
    np.testing.assert_array_equal(s3io.read_sendump(out).quantised, s3io.read_sendump(BASE / "sendump").quantised)
