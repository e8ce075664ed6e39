"""Pieces of the take fuzz suite: a small complete take, random damage to its files, and a command runner.

* :func:`build_base` makes, once, a work directory: a take with every stream
  (2 s of 4-channel audio, 5 small frames, camera, joints, base pose, AOI,
  refs, truth with a scene, a beam and two real scores) beside a hypothesis
  file, an STM file and the CSV tables ``vbeam report`` and ``vbeam
  experiment`` wrote of it (``results/``).
* :class:`Damage` is one change to one file of it (a CSV cell, a JSON field,
  a WAV header, a frame...), made by the strategies :func:`csv_damage`,
  :func:`json_damage`, :func:`wav_damage`, :func:`frame_damage` and
  :func:`lines_damage`; ``names`` are what a message about it may name (the
  file, the field or the value put there).
* :func:`run` runs a vbeam command in-process (click's ``CliRunner``) and
  checks what every command owes damaged input: no traceback, exit 0, 1 or 2,
  a message on failure.  :func:`tree` snapshots a directory (files by hash,
  directories) to check what a run changed.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import struct
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile as sf
from click.testing import CliRunner, Result
from hypothesis import strategies as st

from tests.conftest import FS, T0, build_full_take
from vbcli.audio import write_audio
from vbcli.cli import cli
from vbcli.fsio import is_partial_name
from vbcli.geometry import KINECT_RGB
from vbcli.take import TABLES, CameraStream, FileRef, TableStream, Take, write_table

TAKE = "take"
HYP = "hyp.txt"
STM = "refs.stm"
REPORT = "results/report/report.csv"
TRACKING = "results/tracking.csv"
EVAL = "results/eval.csv"
HYP_TEXT = "slt-x-0001 hello robot\nslt-x-0002 go right\n"
STM_TEXT = ";; two utterances of one recording\nrec 1 slt 0.10 0.90 <o,f0,female> hello robot\nrec 1 slt 1.00 1.80 go left\n"
COMMAND_DECODER = "sh -c 'echo hello robot' {wav}"  # prints the same words for every utterance
FAST = ("--bootstrap", "100")  # the fewest resamples score, compare and report take


# --------------------------------------------------------------------------- running commands


def run(*args: object, input: bytes | str | None = None) -> Result:
    """``vbeam ARGS`` in-process; fails the test on a traceback or an exit status other than 0, 1 and 2."""
    shown = "vbeam " + " ".join(map(str, args))
    res = CliRunner().invoke(cli, [str(a) for a in args], input=input)
    exc = res.exception
    if exc is not None and not isinstance(exc, SystemExit):
        trace = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        raise AssertionError(f"{shown}: uncaught {exc!r}\n{res.output}\n{trace}")
    assert res.exit_code in (0, 1, 2), f"{shown}: exit status {res.exit_code}\n{res.output}"
    assert "Traceback" not in res.output, f"{shown}:\n{res.output}"
    if res.exit_code:
        assert res.output.strip(), f"{shown}: exit {res.exit_code} without a message"
    return res


def tree(root: Path) -> dict[str, str]:
    """Relative path -> SHA-256 of every file under ``root``, ``"dir"`` for every directory."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = "link:" + str(p.readlink())
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def partials(root: Path) -> list[str]:
    """The temporary outputs (``.NAME.partial-*`` ...) anywhere under ``root``."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if is_partial_name(p.name))


def open_figures() -> list[int]:
    """The pyplot figures still open (a command that drew one closes it, however it ends)."""
    import sys

    plt = sys.modules.get("matplotlib.pyplot")
    return list(plt.get_fignums()) if plt is not None else []


# --------------------------------------------------------------------------- the base


def build_base(root: Path) -> Path:
    """The work directory the suite damages copies of (see the module docstring); every command
    the suite runs succeeds on it."""
    root.mkdir(parents=True)
    take = build_full_take(root / TAKE, seed=1, seconds=2.0)
    opened = Take.open(take)
    stamps = [T0 + i * 66_666_667 for i in range(5)]
    base_pose = {"stamp_ns": stamps, "x_m": [0.0, 0.01, 0.02, 0.03, 0.04], "y_m": [0.0] * 5,
                 "yaw_rad": [0.0, 0.001, 0.002, 0.003, 0.004]}
    write_table(take / "base_pose.csv", TABLES["base_pose"], base_pose)
    camera = {**KINECT_RGB.to_dict(), "width": 64, "height": 48, "fx": 52.5, "fy": 52.5, "cx": 31.5, "cy": 23.5}
    (take / "camera.json").write_text(json.dumps({**camera, "frame_id": "cam"}))  # the frames' size
    (take / "truth/scene.json").write_text(json.dumps({"scene": {"snr_db": 5.0}, "results": {"snr_db": 5.0}}))
    direct = sf.read(str(take / "truth/clean_early.wav"), always_2d=True)[0].T
    write_audio(take / "truth/clean_direct.wav", 0.8 * direct, FS, "PCM_16")
    pose = TableStream(opened.ref("base_pose.csv"), "base_pose", 5, tuple(base_pose))
    truth = opened.manifest.streams.truth
    assert truth is not None and truth.clean_early is not None
    direct_stream = replace(truth.clean_early, file=opened.ref("truth/clean_direct.wav"))

    def add(m: Any) -> Any:
        t = replace(m.streams.truth, scene=opened.ref("truth/scene.json"), clean_direct=direct_stream)
        return m.with_streams(base_pose=pose, truth=t, camera=CameraStream(opened.ref("camera.json")))

    opened.update(add)
    (root / HYP).write_text(HYP_TEXT)
    (root / STM).write_text(STM_TEXT)
    for args in (
        ("score", take, "--beam", "ref", "--decoder", "hyp", "--hyp", root / HYP, "--system", "ref", "--overwrite"),
        ("score", take, "--channel", "1", "--decoder", "hyp", "--hyp", root / HYP, "--system", "ch1"),
        ("report", take, "--baseline", "ref", "-o", root / "results/report"),
        ("experiment", "aoi", take, "-o", root / TRACKING),
        ("experiment", "eval", take, "-o", root / EVAL),
    ):
        res = run(*args, *(FAST if args[0] in ("score", "report") else ()))
        assert res.exit_code == 0, res.output
    return root


# --------------------------------------------------------------------------- damage


@dataclass(frozen=True)
class Damage:
    """One change to the file ``target`` (relative to the work directory): ``op`` with ``args``."""

    target: str
    op: str
    args: tuple[Any, ...] = ()

    def apply(self, root: Path) -> None:
        """Make the damage; a structured one (a CSV cell, a JSON field...) to a file an earlier
        damage left unparsable, or to a file no longer there, is not made."""
        path = root / self.target
        if not path.is_file():
            return
        with contextlib.suppress(ValueError):  # not UTF-8 or not JSON any more
            APPLY[self.kind](path, self.op, self.args)

    @property
    def kind(self) -> str:
        return self.target_kind(self.target)

    @staticmethod
    def target_kind(target: str) -> str:
        name = Path(target).name
        if target.endswith(".csv"):
            return "csv"
        if target.endswith(".json"):
            return "json"
        if target.endswith(".wav"):
            return "wav"
        if target.endswith(".png"):
            return "frame"
        if name in ("text", "segments", "utt2spk") or target.endswith((".txt", ".stm", ".md")):
            return "lines"
        return "bytes"

    @property
    def names(self) -> tuple[str, ...]:
        """What a message about this damage may name: the file (as in the take, ``aoi.csv``,
        ``truth/clean.wav``), a field or value of a JSON damage."""
        inside = self.target.split("/", 1)[1] if self.target.startswith(TAKE + "/") else self.target
        out = [inside, Path(self.target).name]
        if self.target.endswith("take.json"):
            out.append("the take has no")  # a stream deleted or nulled: the message names the stream
        if self.kind == "json" and self.op in ("set", "delete", "unknown"):
            keys = [k for k in self.args[0] if isinstance(k, str)]
            out += keys[-1:]
            if self.op == "set" and isinstance(self.args[1], str) and self.args[1].strip():
                out.append(self.args[1])
        return tuple(out)

    def __repr__(self) -> str:
        return f"Damage({self.target!r}, {self.op!r}, {self.args!r})"


def _cut(data: bytes, at: int) -> bytes:
    return data[: at % (len(data) + 1)]


def _flip(data: bytes, flips: Sequence[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for at, mask in flips:
        if out:
            out[at % len(out)] ^= mask
    return bytes(out)


BINARY = b"\x89PNG\r\n\x1a\n\x00\xff\xfe\x80 binary"


def bytes_op(data: bytes, op: str, args: tuple[Any, ...]) -> bytes | None:
    """The byte-level damages every file kind shares (None: ``op`` is not one of them)."""
    if op == "cut":
        return _cut(data, args[0])
    if op == "flip":
        return _flip(data, args[0])
    if op == "empty":
        return b""
    if op == "binary":
        return BINARY
    if op == "text":
        return b"not this kind of file\n"
    return None


BYTE_OPS = st.one_of(
    st.tuples(st.just("cut"), st.tuples(st.integers(0, 1 << 16))),
    st.tuples(st.just("flip"), st.tuples(st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(1, 255)),
                                                  min_size=1, max_size=4).map(tuple))),
    st.tuples(st.sampled_from(["empty", "binary", "text"]), st.just(())),
)


def _bytes_file(path: Path, op: str, args: tuple[Any, ...]) -> None:
    data = bytes_op(path.read_bytes(), op, args)
    assert data is not None, op
    path.write_bytes(data)


# ---- CSV tables

HOSTILE_CELLS = (
    "", " ", "nan", "NaN", "inf", "-inf", "1e309", "-1", "0", "-0", "1.5", "1e18", "9223372036854775807",
    "9223372036854775808", "-9223372036854775809", "99999999999999999999999999", "abc", "tracked", "lost",
    "coasting", "flying", "\x00", "é", '"', "1,2", "0x10", " 3 ", "1_000", "\u0661\u0662", "True", "-1e300",
    "frames/000001.png", "../take.json", "/dev/null", "frames", "0" * 64,
)
CELL = st.one_of(st.sampled_from(HOSTILE_CELLS), st.text(max_size=6), st.integers().map(str),
                 st.floats().map(repr))


def csv_op(text: str, op: str, args: tuple[Any, ...]) -> str:
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        rows = [[]]
    body = rows[1:]
    pick = (lambda k: k % len(body)) if body else (lambda k: 0)
    if op == "cell" and body:
        r = body[pick(args[0])]
        if r:
            r[args[1] % len(r)] = args[2]
    elif op == "header":
        if rows[0]:
            rows[0][args[0] % len(rows[0])] = args[1]
    elif op == "drop_row" and body:
        del body[pick(args[0])]
    elif op == "dup_row" and body:
        i = pick(args[0])
        body.insert(i, list(body[i]))
    elif op == "swap_rows" and len(body) > 1:
        i, j = pick(args[0]), pick(args[1])
        body[i], body[j] = body[j], body[i]
    elif op == "drop_col" and rows[0]:
        j = args[0] % len(rows[0])
        rows = [r[:j] + r[j + 1:] for r in rows]
        body = rows[1:]
    elif op == "add_col":
        rows = [rows[0] + [args[0]]] + [r + [args[1]] for r in body]
        body = rows[1:]
    elif op == "extra_field" and body:
        body[pick(args[0])].append(args[1])
    elif op == "missing_field" and body:
        r = body[pick(args[0])]
        if r:
            r.pop()
    elif op == "header_only":
        body = []
    elif op == "reverse":
        body = body[::-1]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(rows[0])
    writer.writerows(body)
    text_out = out.getvalue()
    if op == "blank_line":
        lines = text_out.splitlines(keepends=True)
        lines.insert(args[0] % (len(lines) + 1), "\n")
        text_out = "".join(lines)
    return text_endings(text_out, op)


def text_endings(text: str, op: str) -> str:
    """The damages to a text file's line ends and start that every text kind shares."""
    if op == "crlf":
        return text.replace("\n", "\r\n")
    if op == "bom":
        return "\ufeff" + text
    if op == "tabs":
        return text.replace(" ", "\t")
    return text


def text_file(op_of: Callable[[str, str, tuple[Any, ...]], str]) -> Callable[[Path, str, tuple[Any, ...]], None]:
    """A file damager: the byte damages, else ``op_of`` on the file's text."""

    def damage(path: Path, op: str, args: tuple[Any, ...]) -> None:
        data = bytes_op(path.read_bytes(), op, args)
        if data is None:
            data = op_of(path.read_text(encoding="utf-8"), op, args).encode("utf-8")
        path.write_bytes(data)

    return damage


ROW = st.integers(0, 100)
CSV_OPS = st.one_of(
    st.tuples(st.just("cell"), st.tuples(ROW, st.integers(0, 20), CELL)),
    st.tuples(st.just("header"), st.tuples(st.integers(0, 20), CELL)),
    st.tuples(st.sampled_from(["drop_row", "dup_row", "missing_field"]), st.tuples(ROW)),
    st.tuples(st.just("swap_rows"), st.tuples(ROW, ROW)),
    st.tuples(st.just("drop_col"), st.tuples(st.integers(0, 20))),
    st.tuples(st.just("add_col"), st.tuples(st.sampled_from(["extra", "x_deg", "stamp_ns", "aoi_deg", ""]), CELL)),
    st.tuples(st.just("extra_field"), st.tuples(ROW, CELL)),
    st.tuples(st.just("blank_line"), st.tuples(ROW)),
    st.tuples(st.sampled_from(["header_only", "reverse", "crlf", "bom", "tabs"]), st.just(())),
    BYTE_OPS,
)


def csv_damage(targets: Sequence[str]) -> st.SearchStrategy[Damage]:
    return st.builds(lambda t, oa: Damage(t, oa[0], oa[1]), st.sampled_from(list(targets)), CSV_OPS)


# ---- JSON files (take.json, score files, camera.json, sidecars)

HOSTILE_JSON: tuple[Any, ...] = (
    None, True, False, 0, -1, 1, 3, 2**63, 10**30, -(10**30), 0.5, -0.5, math.nan, math.inf, -math.inf, 1e308,
    "", "x", "../../outside.wav", "/dev/null", "take.json", "audio.wav", "frames", ".", [], {}, [1, 2],
    {"a": 1}, "2.0", "1.99", "0.9", "1", "vbeam.take", "vbeam.score", "f" * 64, "PCM_16", "lost",
)
JSON_VALUE = st.one_of(st.sampled_from(HOSTILE_JSON), st.integers(), st.floats(), st.text(max_size=6))


def _walk(doc: Any, steps: Sequence[int]) -> list[Any]:
    """A path of keys / indices into ``doc`` chosen by ``steps`` (each taken modulo the choices)."""
    path: list[Any] = []
    node = doc
    for k in steps:
        if isinstance(node, dict) and node:
            key = sorted(node)[k % len(node)]
        elif isinstance(node, list) and node:
            key = k % len(node)
        else:
            break
        path.append(key)
        node = node[key]
    return path


def json_op(doc: Any, op: str, args: tuple[Any, ...]) -> Any:
    keys = list(args[0]) if args else []
    if not keys and op in ("set", "delete"):
        return args[1] if op == "set" else {}
    node = doc
    try:
        for k in keys[:-1]:
            node = node[k]
        last = keys[-1] if keys else None
        if op == "set":
            if isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int) and last < len(node)):
                node[last] = args[1]
        elif op == "delete":
            if isinstance(node, dict):
                node.pop(last, None)
            elif isinstance(node, list) and isinstance(last, int) and last < len(node):
                del node[last]
        elif op == "unknown":
            target = node[last] if last is not None else node
            if isinstance(target, dict):
                target["zz_unknown_field"] = args[1]
    except (KeyError, IndexError, TypeError):
        pass
    return doc


def _json_file(path: Path, op: str, args: tuple[Any, ...]) -> None:
    data = bytes_op(path.read_bytes(), op, args)
    if data is None:
        if op == "walk":  # a random path into the document, resolved against its content
            doc = json.loads(path.read_text(encoding="utf-8"))
            sub, steps, value = args
            keys = _walk(doc, steps)
            doc = json_op(doc, sub, (keys, value))
        else:
            doc = json_op(json.loads(path.read_text(encoding="utf-8")), op, args)
        data = json.dumps(doc, indent=2).encode("utf-8")
    path.write_bytes(data)


# Fields of take.json worth aiming at (each a path of keys); the walk reaches the rest.
MANIFEST_FIELDS: tuple[tuple[Any, ...], ...] = (
    ("schema",), ("version",), ("time_base_ns",), ("geometry",), ("geometry", "mics_m"), ("geometry", "mics_m", 0),
    ("geometry", "reference"), ("geometry", "speed_of_sound_m_s"), ("geometry", "name"), ("source",),
    ("streams",), ("streams", "audio"), ("streams", "audio", "sample_rate_hz"), ("streams", "audio", "channels"),
    ("streams", "audio", "samples"), ("streams", "audio", "start_ns"), ("streams", "audio", "sample_format"),
    ("streams", "audio", "channel_names"), ("streams", "audio", "gaps"), ("streams", "audio", "file", "path"),
    ("streams", "audio", "file", "sha256"), ("streams", "audio", "file", "bytes"), ("streams", "frames", "count"),
    ("streams", "frames", "directory"), ("streams", "frames", "width"), ("streams", "frames", "index", "path"),
    ("streams", "camera", "file", "path"), ("streams", "aoi", "rows"), ("streams", "aoi", "table"),
    ("streams", "aoi", "columns"), ("streams", "aoi", "file", "path"), ("streams", "aoi", "file", "sha256"),
    ("streams", "joints", "table"), ("streams", "base_pose", "file", "path"), ("streams", "references", "utterances"),
    ("streams", "references", "segments"), ("streams", "references", "text", "path"),
    ("streams", "truth", "aoi", "file", "path"), ("streams", "truth", "clean", "sample_rate_hz"),
    ("streams", "truth", "clean", "samples"), ("streams", "truth", "clean_early", "file", "path"),
    ("streams", "truth", "scene", "path"), ("streams", "beams"), ("streams", "beams", "ref", "samples"),
    ("streams", "beams", "ref", "sample_rate_hz"), ("streams", "beams", "ref", "audio", "path"),
    ("streams", "beams", "ref", "method"), ("streams", "scores", "ref", "wer"), ("streams", "scores", "ref", "words"),
    ("streams", "scores", "ref", "file", "path"), ("provenance",), ("provenance", 0, "parameters"),
)
SCORE_FIELDS: tuple[tuple[Any, ...], ...] = (
    ("schema",), ("version",), ("system",), ("condition",), ("totals",), ("totals", "wer_percent"),
    ("totals", "words"), ("utterances",), ("utterances", 0), ("utterances", 0, "id"), ("utterances", 0, "errors"),
    ("utterances", 0, "n"), ("utterances", 1, "n"), ("ci",), ("ci", "low_percent"), ("reliable",), ("speakers",),
)
CAMERA_FIELDS: tuple[tuple[Any, ...], ...] = (
    ("fx",), ("fy",), ("cx",), ("cy",), ("width",), ("height",), ("hfov_deg",), ("frame_id",),
)
GAPS = st.lists(st.fixed_dictionaries({
    "kind": st.sampled_from(["gap", "overlap", "other"]), "start_sample": JSON_VALUE, "length_samples": JSON_VALUE,
    "stamp_ns": st.just(T0)}), min_size=1, max_size=2)


def json_damage(target: str, fields: Sequence[tuple[Any, ...]] = ()) -> st.SearchStrategy[Damage]:
    """Damage to a JSON file: a field set to a hostile value, deleted, or an unknown field added
    (aimed at ``fields``, or at a random path), or its bytes cut or flipped."""
    aimed = st.sampled_from(list(fields)) if fields else st.nothing()
    walk = st.lists(st.integers(0, 30), min_size=1, max_size=5)
    return st.one_of(
        st.builds(lambda p, v: Damage(target, "set", (p, v)), aimed, JSON_VALUE),
        st.builds(lambda p: Damage(target, "delete", (p,)), aimed),
        st.builds(lambda p, v: Damage(target, "unknown", (p[:-1], v)), aimed, JSON_VALUE),
        st.builds(lambda s, w, v: Damage(target, "walk", (s, tuple(w), v)),
                  st.sampled_from(["set", "delete", "unknown"]), walk, JSON_VALUE),
        st.builds(lambda g: Damage(target, "set", (("streams", "audio", "gaps"), g)), GAPS)
        if target.endswith("take.json") else st.nothing(),
        st.builds(lambda oa: Damage(target, oa[0], oa[1]), BYTE_OPS),
    )


# ---- WAV files

def wav_header_op(data: bytes, fld: str, value: int) -> bytes:
    """``data`` (a RIFF WAV) with one field of its fmt or data chunk header set to ``value``."""
    out = bytearray(data)
    pos = 12
    while pos + 8 <= len(out):
        cid, size = out[pos:pos + 4], struct.unpack_from("<I", out, pos + 4)[0]
        if cid == b"fmt " and fld in FMT_FIELDS:
            offset, fmt = FMT_FIELDS[fld]
            struct.pack_into(fmt, out, pos + 8 + offset, value % (1 << (8 * struct.calcsize(fmt))))
            return bytes(out)
        if cid == b"data" and fld == "data_size":
            struct.pack_into("<I", out, pos + 4, value % (1 << 32))
            return bytes(out)
        pos += 8 + size + (size & 1)
    if fld == "riff_size" and len(out) >= 8:
        struct.pack_into("<I", out, 4, value % (1 << 32))
    return bytes(out)


FMT_FIELDS = {"format_tag": (0, "<H"), "channels": (2, "<H"), "rate": (4, "<I"), "byte_rate": (8, "<I"),
              "block_align": (12, "<H"), "bits": (14, "<H")}
FILLS = ("noise", "zeros", "nan", "inf", "loud")


def _wav_file(path: Path, op: str, args: tuple[Any, ...]) -> None:
    data = path.read_bytes()
    out = bytes_op(data, op, args)
    if out is None and op == "header":
        out = wav_header_op(data, args[0], args[1])
    if out is None and op == "replace":
        channels, rate, samples, subtype, fill = args
        rng = np.random.default_rng(samples)
        x = 0.1 * rng.standard_normal((channels, samples))
        if fill == "zeros":
            x[:] = 0
        elif fill in ("nan", "inf"):
            x[:, :: max(1, samples // 7)] = math.nan if fill == "nan" else math.inf
        elif fill == "loud":
            x *= 100
        path.unlink()
        sf.write(str(path), x.T, rate, subtype=subtype, format="WAV")
        return
    assert out is not None, op
    path.write_bytes(out)


WAV_OPS = st.one_of(
    st.tuples(st.just("header"), st.tuples(st.sampled_from([*FMT_FIELDS, "data_size", "riff_size"]),
                                           st.sampled_from([0, 1, 2, 3, 7, 8, 16, 44100, 65535, 2**31, 2**32 - 1]))),
    st.tuples(st.just("replace"), st.tuples(st.sampled_from([1, 2, 4, 5]), st.sampled_from([8000, 16000, 44100]),
                                            st.sampled_from([0, 1, 100, 16000, 32000, 40000]),
                                            st.sampled_from(["PCM_16", "FLOAT", "DOUBLE", "PCM_U8"]),
                                            st.sampled_from(FILLS))),
    BYTE_OPS,
)


def wav_damage(targets: Sequence[str]) -> st.SearchStrategy[Damage]:
    return st.builds(lambda t, oa: Damage(t, oa[0], oa[1]), st.sampled_from(list(targets)), WAV_OPS)


# ---- frames (images)


def _frame_file(path: Path, op: str, args: tuple[Any, ...]) -> None:
    if op == "delete":
        path.unlink()
        return
    if op == "directory":
        path.unlink()
        path.mkdir()
        return
    out = bytes_op(path.read_bytes(), op, args)
    if out is None:
        h, w = args[0], args[1]
        img: np.ndarray
        if op == "gray":
            img = np.full((h, w), 128, np.uint8)
        elif op == "deep":
            img = np.full((h, w, 3), 40000, np.uint16)
        else:  # "resize"
            img = np.full((h, w, 3), 90, np.uint8)
        ok, buf = cv2.imencode(".png", img)
        assert ok
        out = buf.tobytes()
    path.write_bytes(out)


FRAME_OPS = st.one_of(
    st.tuples(st.sampled_from(["delete", "directory"]), st.just(())),
    st.tuples(st.sampled_from(["resize", "gray", "deep"]), st.tuples(st.sampled_from([1, 2, 48, 480]),
                                                                     st.sampled_from([1, 3, 64, 640]))),
    BYTE_OPS,
)


def frame_damage(root: Path) -> st.SearchStrategy[Damage]:
    frames = sorted(str(p.relative_to(root)) for p in (root / TAKE / "frames").glob("*.png"))
    return st.builds(lambda t, oa: Damage(t, oa[0], oa[1]), st.sampled_from(frames), FRAME_OPS)


# ---- line files (Kaldi text/segments/utt2spk, STM, hypotheses)

HOSTILE_TOKENS = (
    "", "-1", "0", "nan", "inf", "-inf", "1e309", "abc", "99999", "0.95", "1.0", "2.5", "\x00", ";;", "<o,f0,male>",
    "ignore_time_segment_in_scoring", "é", "(slt-x-0001)", "slt-x-0001", "slt-x-0002", "rec", "other", "\t",
)
TOKEN = st.one_of(st.sampled_from(HOSTILE_TOKENS), st.text(max_size=5), st.floats().map(repr))


def lines_op(text: str, op: str, args: tuple[Any, ...]) -> str:
    lines = text.splitlines()
    pick = (lambda k: k % len(lines)) if lines else (lambda k: 0)
    if op == "token" and lines:
        i = pick(args[0])
        parts = lines[i].split(" ")
        parts[args[1] % len(parts)] = args[2]
        lines[i] = " ".join(parts)
    elif op == "drop_token" and lines:
        i = pick(args[0])
        parts = lines[i].split(" ")
        del parts[args[1] % len(parts)]
        lines[i] = " ".join(parts)
    elif op == "drop" and lines:
        del lines[pick(args[0])]
    elif op == "dup" and lines:
        lines.insert(pick(args[0]), lines[pick(args[0])])
    elif op == "insert":
        lines.insert(args[0] % (len(lines) + 1), args[1])
    elif op == "swap" and len(lines) > 1:
        i, j = pick(args[0]), pick(args[1])
        lines[i], lines[j] = lines[j], lines[i]
    return text_endings("\n".join(lines) + ("\n" if lines else ""), op)


LINE = st.one_of(st.sampled_from(["", " ", "x", "slt-x-0003 rec 0.1 0.2", "rec 1 slt 0.1", "slt-x-0001",
                                  "rec 1 slt 2.5 3.0 words", ";; comment", "a b c d e f g"]),
                 st.lists(TOKEN, max_size=6).map(" ".join))
LINE_OPS = st.one_of(
    st.tuples(st.sampled_from(["token", "drop_token"]), st.tuples(ROW, st.integers(0, 10), TOKEN)),
    st.tuples(st.sampled_from(["drop", "dup"]), st.tuples(ROW)),
    st.tuples(st.just("swap"), st.tuples(ROW, ROW)),
    st.tuples(st.just("insert"), st.tuples(ROW, LINE)),
    st.tuples(st.sampled_from(["crlf", "bom", "tabs"]), st.just(())),
    BYTE_OPS,
)


def lines_damage(targets: Sequence[str]) -> st.SearchStrategy[Damage]:
    return st.builds(lambda t, oa: Damage(t, oa[0], oa[1]), st.sampled_from(list(targets)), LINE_OPS)


APPLY: dict[str, Callable[[Path, str, tuple[Any, ...]], None]] = {
    "csv": text_file(csv_op), "json": _json_file, "wav": _wav_file, "frame": _frame_file, "lines": text_file(lines_op),
    "bytes": _bytes_file,
}


def rehash(take: Path) -> None:
    """Record every listed file's present size and SHA-256 in take.json (a damaged file the manifest
    agrees with: only its content can tell); a take.json that does not parse is left alone."""
    try:
        doc = json.loads((take / "take.json").read_text(encoding="utf-8"))
    except ValueError:
        return

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if set(FileRef.__dataclass_fields__) - {"unknown"} <= set(node) and isinstance(node.get("path"), str):
                p = take / node["path"]
                if p.is_file():
                    node["bytes"] = p.stat().st_size
                    node["sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(doc)
    (take / "take.json").write_text(json.dumps(doc, indent=2))
