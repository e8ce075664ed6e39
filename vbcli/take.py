"""The take: one recording as a directory, the interchange format of vbeam.

This module owns the format described in ``docs/format.md``: the manifest
(``take.json``) as small frozen dataclasses, the CSV tables with their
schemas, and reading, creating and updating takes safely (atomic writes, a
lock around manifest updates, schema-version checks).

Times: ROS times are integer nanoseconds (``*_ns``); audio positions are
integer sample indices; seconds appear only in Kaldi ``segments`` files.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import datetime as _dt
import fcntl
import itertools
import json
import os
import sys
import types
import typing
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np

from vbcli import __version__
from vbcli.errors import GeometryError, SchemaVersionError, TakeError, described
from vbcli.fsio import atomic_dir, atomic_open, read_text, sha256_file, write_text
from vbcli.geometry import ArrayGeometry, CameraIntrinsics

SCHEMA_NAME = "vbeam.take"
SCHEMA_VERSION = "1.3"
MANIFEST = "take.json"

T = TypeVar("T")


# --------------------------------------------------------------------------- manifest types


@dataclass(frozen=True)
class Record:
    """Base of every manifest record.  ``unknown`` holds the JSON fields of this record that this
    vbeam does not know (a newer minor version wrote them); ``manifest_to_json`` writes them back,
    so a read-modify-write (``Take.update``) keeps them.  A record a command builds afresh (a new
    beam replacing an old one) starts without them: they described the record it replaced."""

    unknown: dict[str, Any] = field(default_factory=dict, kw_only=True, compare=False, repr=False)


@dataclass(frozen=True)
class FileRef(Record):
    """A file of the take: path relative to the take directory, size and hash."""

    path: str
    sha256: str
    bytes: int


@dataclass(frozen=True)
class SourceFile(Record):
    """An input file: its SHA-256 when it was hashed in full (``None`` otherwise, since 1.2) and,
    since 1.2, its sampled fingerprint (``vbcli.fsio.fingerprint_file``)."""

    path: str
    sha256: str | None
    bytes: int
    fingerprint: str | None = None

    @property
    def identity(self) -> str:
        """The strongest identity recorded: the SHA-256, else the fingerprint."""
        return self.sha256 or self.fingerprint or ""


@dataclass(frozen=True)
class Skipped(Record):
    """Since 1.3: messages of the source that could not be read and were left out of the take.

    One corrupt message (``count`` 1), or what a damaged chunk held: ``count`` messages of ``topic``
    from ``stamp_ns`` on (``None`` where the damage hides it: topic, stamp, index or count unknown).
    ``index`` is the position of the (first) message among its topic's messages in the extracted span.
    """

    topic: str | None
    index: int | None
    stamp_ns: int | None
    reason: str
    count: int | None = 1

    def describe(self) -> str:
        what = self.topic or "messages of unknown topics"
        if self.count != 1:
            what = f"{self.count if self.count is not None else 'the'} messages of {what}" + (
                "" if self.count is not None else " (how many unknown)")
        where = (f" message {self.index}" if self.index is not None and self.count == 1 else
                 f" from message {self.index}" if self.index is not None else "")
        when = f" ({self.stamp_ns} ns)" if self.stamp_ns is not None else ""
        return f"{what}{where}{when}: {self.reason}"


@dataclass(frozen=True)
class Source(Record):
    """Where the take came from."""

    kind: str  # "rosbag", "wav", "simulation", ...
    files: tuple[SourceFile, ...] = ()
    topics: dict[str, str] = field(default_factory=dict)  # role -> topic, e.g. "audio": "/kinect/audio"
    stamps: str = "header"  # "header" (message header stamps), "receive" (bag times) or "none"
    notes: str = ""
    skipped: tuple[Skipped, ...] = ()  # since 1.3: messages left out as unreadable


@dataclass(frozen=True)
class Gap(Record):
    """A stretch of audio that was missing (``gap``, zero-filled) or doubled (``overlap``, trimmed)."""

    kind: Literal["gap", "overlap"]
    start_sample: int  # index in the take's audio where it happened
    length_samples: int
    stamp_ns: int  # ROS time of the packet that revealed it
    channel: str | None = None  # since 1.2: the one channel it is in (a channel_names entry); None: all


@dataclass(frozen=True)
class AudioStream(Record):
    file: FileRef
    sample_rate_hz: int
    channels: int
    samples: int
    sample_format: str  # soundfile subtype: PCM_16, PCM_24, PCM_32, FLOAT, DOUBLE
    start_ns: int  # ROS time of sample 0
    channel_names: tuple[str, ...] = ()
    gaps: tuple[Gap, ...] = ()
    made_by: str = ""

    @property
    def duration_s(self) -> float:
        return self.samples / self.sample_rate_hz


@dataclass(frozen=True)
class FramesStream(Record):
    index: FileRef  # frames.csv, schema FRAMES_TABLE
    directory: str
    count: int
    width: int
    height: int
    encoding: str  # "jpeg", "png", ...
    made_by: str = ""


@dataclass(frozen=True)
class CameraStream(Record):
    file: FileRef  # camera.json: CameraIntrinsics.to_dict() plus "frame_id"
    made_by: str = ""


@dataclass(frozen=True)
class TableStream(Record):
    """A CSV timeline (joints, base pose, AOI, truth...) with its schema name."""

    file: FileRef
    table: str  # key of TABLES
    rows: int
    columns: tuple[str, ...]
    made_by: str = ""


@dataclass(frozen=True)
class BeamStream(Record):
    """An enhanced (beamformed) signal with its JSON sidecar."""

    method: str
    audio: FileRef
    sidecar: FileRef
    sample_rate_hz: int
    samples: int
    sample_format: str
    extra_files: tuple[FileRef, ...] = ()  # e.g. BeamformIt's .del/.del2/.weat
    made_by: str = ""


@dataclass(frozen=True)
class ReferencesStream(Record):
    """Kaldi-style references: ``text`` plus optional ``segments`` and ``utt2spk``."""

    text: FileRef
    utterances: int
    segments: FileRef | None = None
    utt2spk: FileRef | None = None
    made_by: str = ""


@dataclass(frozen=True)
class TruthStream(Record):
    """Ground truth (from the simulator): true AOI, source positions, clean speech image."""

    aoi: TableStream | None = None
    positions: TableStream | None = None
    clean: AudioStream | None = None  # reverberant speech image at the reference microphone
    clean_early: AudioStream | None = None  # since 1.1: its direct path + first 50 ms (eval reference)
    clean_direct: AudioStream | None = None  # since 1.3: its direct path alone (eval reference)
    scene: FileRef | None = None
    made_by: str = ""


@dataclass(frozen=True)
class ScoreStream(Record):
    file: FileRef  # scores/<system>.json
    system: str
    wer: float
    words: int
    made_by: str = ""


@dataclass(frozen=True)
class Streams(Record):
    audio: AudioStream | None = None
    frames: FramesStream | None = None
    camera: CameraStream | None = None
    joints: TableStream | None = None
    base_pose: TableStream | None = None
    aoi: TableStream | None = None
    references: ReferencesStream | None = None
    truth: TruthStream | None = None
    beams: dict[str, BeamStream] = field(default_factory=dict)
    scores: dict[str, ScoreStream] = field(default_factory=dict)


@dataclass(frozen=True)
class ProvenanceEntry(Record):
    command: str
    argv: tuple[str, ...]
    vbeam_version: str
    parameters: dict[str, Any]
    inputs: dict[str, str]  # path -> sha256
    time: str  # ISO 8601, UTC


@dataclass(frozen=True)
class Manifest(Record):
    schema: str
    version: str
    time_base_ns: int  # the take's start as ROS time: audio sample 0 when there is audio
    geometry: dict[str, Any]  # ArrayGeometry.to_dict()
    source: Source
    streams: Streams = field(default_factory=Streams)
    provenance: tuple[ProvenanceEntry, ...] = ()

    @property
    def array(self) -> ArrayGeometry:
        return self.array_of(MANIFEST)

    def array_of(self, where: str) -> ArrayGeometry:
        """The array geometry (``where``: the manifest's path for messages); a ``TakeError`` (the
        take's data, not the user's request) when it is not valid."""
        try:
            return ArrayGeometry.from_dict(self.geometry, origin=f"{where} geometry")
        except GeometryError as exc:
            raise TakeError(exc.message, hint=exc.hint) from exc

    def with_streams(self, **changes: Any) -> Manifest:
        return dataclasses.replace(self, streams=dataclasses.replace(self.streams, **changes))

    def with_provenance(self, entry: ProvenanceEntry) -> Manifest:
        return dataclasses.replace(self, provenance=self.provenance + (entry,))


def new_manifest(geometry: ArrayGeometry, source: Source, time_base_ns: int) -> Manifest:
    return Manifest(
        schema=SCHEMA_NAME,
        version=SCHEMA_VERSION,
        time_base_ns=int(time_base_ns),
        geometry=geometry.to_dict(),
        source=source,
    )


def provenance(
    command: str,
    parameters: dict[str, Any] | None = None,
    inputs: Iterable[str | os.PathLike[str]] = (),
    argv: Sequence[str] | None = None,
) -> ProvenanceEntry:
    """A provenance entry for the running command (hashes its input files)."""
    hashes = {}
    for item in inputs:
        path = Path(item)
        if path.is_file():
            hashes[str(path)] = sha256_file(path)
    return ProvenanceEntry(
        command=command,
        argv=tuple(sys.argv if argv is None else argv),
        vbeam_version=__version__,
        parameters=_jsonable(parameters or {}),
        inputs=hashes,
        time=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    )


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


# --------------------------------------------------------------------------- (de)serialisation


UNKNOWN = "unknown"  # the field of Record that holds a record's unknown JSON fields
# The least value a manifest field may hold, by field name in every record that has it (a rate of
# 0 Hz or -1 samples is refused when read, as a wrong type is); every integer fits in 64 bits.
FIELD_MIN = {"sample_rate_hz": 1, "channels": 1, "samples": 0, "bytes": 0, "count": 0, "width": 0, "height": 0,
             "rows": 0, "utterances": 0, "words": 0}
INT64 = 1 << 63


def to_dict(obj: Any) -> Any:
    """A manifest dataclass tree -> JSON-ready dicts and lists."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if not isinstance(obj, Record):
            return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        out = {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.name != UNKNOWN}
        out.update((k, v) for k, v in obj.unknown.items() if k not in out)
        return out
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


def from_dict(cls: type[T], data: Any, where: str = "") -> T:
    """Build dataclass ``cls`` from JSON data, checking every field's type."""
    return typing.cast(T, _convert(cls, data, where or cls.__name__))


def _convert(tp: Any, data: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return data
    if origin in (typing.Union, types.UnionType):
        return _convert_union(args, data, where)
    if origin is Literal:
        if data not in args:
            raise TakeError(f"{where}: {data!r} is not one of {list(args)}")
        return data
    if origin is tuple:
        if not isinstance(data, list):
            raise TakeError(f"{where}: expected a list, found {type(data).__name__}")
        item = args[0]
        return tuple(_convert(item, v, f"{where}[{i}]") for i, v in enumerate(data))
    if origin is dict:
        if not isinstance(data, dict):
            raise TakeError(f"{where}: expected an object, found {type(data).__name__}")
        return {str(k): _convert(args[1], v, f"{where}.{k}") for k, v in data.items()}
    if dataclasses.is_dataclass(tp):
        return _convert_dataclass(tp, data, where)
    return _convert_scalar(tp, data, where)


def _convert_union(args: tuple[Any, ...], data: Any, where: str) -> Any:
    if data is None and type(None) in args:
        return None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return _convert(arg, data, where)
        except TakeError as exc:
            errors.append(str(exc))
    raise TakeError("; ".join(errors))


def _convert_dataclass(tp: Any, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise TakeError(f"{where}: expected an object, found {type(data).__name__}")
    hints = typing.get_type_hints(tp)
    kwargs: dict[str, Any] = {}
    known = {f.name for f in dataclasses.fields(tp)} - {UNKNOWN}
    if isinstance(tp, type) and issubclass(tp, Record):
        # kept verbatim for the writer (a newer minor version's fields; "unknown" itself included)
        kwargs[UNKNOWN] = {str(k): v for k, v in data.items() if k not in known}
    for f in dataclasses.fields(tp):
        if f.name == UNKNOWN:
            continue
        if f.name in data:
            kwargs[f.name] = value = _convert(hints[f.name], data[f.name], f"{where}.{f.name}")
            least = FIELD_MIN.get(f.name)
            if least is not None and isinstance(value, int) and value < least:
                raise TakeError(f"{where}.{f.name}: {value!r} is out of range, expected at least {least}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise TakeError(f"{where}: missing field {f.name!r}")
    if tp is FileRef:
        _check_ref_path(kwargs["path"], f"{where}.path")
    return typing.cast(Any, tp)(**kwargs)


def _convert_scalar(tp: Any, data: Any, where: str) -> Any:
    if tp is float:
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise TakeError(f"{where}: expected a number, found {data!r}")
        return float(data)
    if tp is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise TakeError(f"{where}: expected an integer, found {data!r}")
        if not -INT64 <= data < INT64:
            raise TakeError(f"{where}: {data!r} is out of range (a 64-bit integer)")
        return data
    if tp is str:
        if not isinstance(data, str):
            raise TakeError(f"{where}: expected a string, found {data!r}")
        return data
    if tp is bool:
        if not isinstance(data, bool):
            raise TakeError(f"{where}: expected true or false, found {data!r}")
        return data
    raise TakeError(f"{where}: unsupported type {tp!r}")  # pragma: no cover


def _check_ref_path(path: str, where: str) -> None:
    """A file of the take is named by a path relative to it, inside it."""
    parts = Path(path).parts
    if not parts or Path(path).is_absolute() or ".." in parts:
        raise TakeError(f"{where}: {path!r} is not the path of a file inside the take",
                        hint="file paths in take.json are relative to the take directory, e.g. audio.wav")


def manifest_to_json(manifest: Manifest) -> str:
    return json.dumps(to_dict(manifest), indent=2, sort_keys=False) + "\n"


def parse_version(text: str, where: str = MANIFEST) -> tuple[int, int]:
    try:
        major, minor = text.split(".")
        return int(major), int(minor)
    except ValueError as exc:
        raise TakeError(f"{where}: schema version {text!r} is not of the form MAJOR.MINOR") from exc


def manifest_from_json(text: str, where: str = MANIFEST) -> Manifest:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TakeError(
            f"{where}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})",
            hint="the manifest is corrupt; restore it or recreate the take with vbeam extract",
        ) from exc
    if not isinstance(data, dict):
        raise TakeError(f"{where}: expected a JSON object")
    schema = data.get("schema")
    if schema != SCHEMA_NAME:
        raise TakeError(f"{where}: schema is {schema!r}, expected {SCHEMA_NAME!r}")
    version = data.get("version")
    if not isinstance(version, str):
        raise TakeError(f"{where}: missing schema version")
    major, minor = parse_version(version, where)
    ours = parse_version(SCHEMA_VERSION)
    if major > ours[0]:
        raise SchemaVersionError(
            f"{where}: take schema {version} is newer than this vbeam {__version__} reads "
            f"({SCHEMA_NAME} {ours[0]}.x)",
            hint=f"upgrade vbeam to a release that reads schema {major}.x",
        )
    if major < ours[0]:
        raise SchemaVersionError(f"{where}: take schema {version} is older than {SCHEMA_VERSION}")
    # Minor versions only add optional fields: unknown keys are kept (Record.unknown) and written back.
    return from_dict(Manifest, data, where)


# --------------------------------------------------------------------------- CSV tables


@dataclass(frozen=True)
class Column:
    name: str
    kind: type  # int, float or str
    doc: str = ""
    bounds: tuple[float, float] | None = None  # the values a reader accepts (NaN aside)


@dataclass(frozen=True)
class TableSchema:
    """Columns of a CSV timeline; ``extra`` admits further columns by unit suffix.

    With ``optional`` column names (a reading schema: ``read_table``), the header may list the
    columns in any order and leave the optional ones out; a blank field of an optional column
    reads as NaN (float) or ``""`` (text).  Without, the header starts with every column in order.
    """

    name: str
    columns: tuple[Column, ...]
    extra_suffixes: tuple[str, ...] = ()
    extra_kind: type = float
    monotonic: str | None = "stamp_ns"
    optional: tuple[str, ...] = ()

    def header_for(self, extra: Sequence[str] = ()) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns) + tuple(extra)


TABLES: dict[str, TableSchema] = {
    "frames": TableSchema(
        "frames",
        (
            Column("index", int, "frame number, from 0"),
            Column("stamp_ns", int, "ROS time of the frame (ns)"),
            Column("file", str, "image file, relative to the take"),
            Column("sha256", str, "hash of the image file"),
        ),
    ),
    "joints": TableSchema(
        "joints",
        (Column("stamp_ns", int, "ROS time (ns)"),),
        extra_suffixes=("_rad", "_m", "_pos"),
    ),
    "base_pose": TableSchema(
        "base_pose",
        (
            Column("stamp_ns", int, "ROS time (ns)"),
            Column("x_m", float, "base_link x in odom (m)"),
            Column("y_m", float, "base_link y in odom (m)"),
            Column("yaw_rad", float, "base_link yaw in odom (rad, CCW)"),
        ),
    ),
    "aoi": TableSchema(
        "aoi",
        (
            Column("stamp_ns", int, "ROS time of the frame (ns)"),
            Column("aoi_deg", float, "AOI (deg, + = left of the MRA); NaN when lost"),
            Column("confidence", float, "0..1", bounds=(0.0, 1.0)),
            Column("state", str, "tracked | coasting | lost"),
            Column("box_x_px", float, "detection box left (px); NaN without detection"),
            Column("box_y_px", float, "detection box top (px)"),
            Column("box_w_px", float, "detection box width (px)"),
            Column("box_h_px", float, "detection box height (px)"),
        ),
        extra_suffixes=("_deg", "_rad", "_px"),
    ),
    "truth_aoi": TableSchema(
        "truth_aoi",
        (
            Column("stamp_ns", int, "ROS time (ns)"),
            Column("aoi_deg", float, "true AOI of the target (deg, + = left of the MRA)"),
            Column("head_pan_rad", float, "head pan (rad, + = left)"),
            Column("in_view", int, "1 when the target sign is inside the image"),
        ),
        extra_suffixes=("_deg", "_rad", "_m"),
    ),
    "positions": TableSchema(
        "positions",
        (
            Column("stamp_ns", int, "ROS time (ns)"),
            Column("array_x_m", float, "array centre x in the room (m)"),
            Column("array_y_m", float, "array centre y in the room (m)"),
            Column("array_z_m", float, "array centre z in the room (m)"),
            Column("array_yaw_rad", float, "MRA azimuth in the room (rad, CCW from +x)"),
        ),
        extra_suffixes=("_m", "_rad"),
    ),
}

AOI_STATES = ("tracked", "coasting", "lost")

# Standard file names inside a take (docs/format.md, "Layout").
AUDIO_FILE = "audio.wav"
FRAMES_DIR = "frames"
FRAMES_INDEX = "frames.csv"
CAMERA_FILE = "camera.json"
JOINTS_FILE = "joints.csv"
BASE_POSE_FILE = "base_pose.csv"
AOI_FILE = "aoi.csv"
REFS_DIR = "refs"
TRUTH_DIR = "truth"
BEAMS_DIR = "beams"
SCORES_DIR = "scores"

# The simulator writes references and ground truth beside each bag, in
# ``<bag stem>.truth/`` with these names; extract picks them up (docs/format.md).
TRUTH_FILES = {
    "segments": "segments",
    "text": "text",
    "utt2spk": "utt2spk",
    "aoi": "truth_aoi.csv",
    "positions": "positions.csv",
    "clean": "clean.wav",
    "clean_early": "clean_early.wav",
    "clean_direct": "clean_direct.wav",
    "scene": "scene.json",
}


def truth_dir_for(bag: str | os.PathLike[str]) -> Path:
    """``run/NST-1.bag`` -> ``run/NST-1.truth``; a ROS 2 bag directory ``run/x`` -> ``run/x.truth``."""
    path = Path(bag)
    stem = path.stem if path.suffix in (".bag", ".mcap", ".db3") else path.name
    return path.parent / f"{stem}.truth"


def write_table(
    path: str | os.PathLike[str],
    schema: TableSchema,
    data: dict[str, Sequence[Any] | np.ndarray],
    overwrite: bool = False,
) -> int:
    """Write a CSV table atomically (``-``: stdout); returns the number of rows."""
    fixed = [c.name for c in schema.columns]
    missing = [name for name in fixed if name not in data]
    if missing:
        raise TakeError(f"table {schema.name}: missing columns {missing}")
    extra = [name for name in data if name not in fixed]
    for name in extra:
        if not name.endswith(schema.extra_suffixes) or not schema.extra_suffixes:
            raise TakeError(
                f"table {schema.name}: column {name!r} is not allowed",
                hint=f"extra columns must end with one of {list(schema.extra_suffixes)}",
            )
    header = schema.header_for(extra)
    lengths = {len(data[name]) for name in header}
    if len(lengths) > 1:
        raise TakeError(f"table {schema.name}: columns have different lengths {sorted(lengths)}")
    n = lengths.pop() if lengths else 0
    kinds = {c.name: c.kind for c in schema.columns}
    with atomic_open(path, "w", overwrite) as handle:
        writer = csv.writer(handle, lineterminator="\n")  # type: ignore[arg-type]
        writer.writerow(header)
        cols = [data[name] for name in header]
        fmts = [_formatter(kinds.get(name, schema.extra_kind)) for name in header]
        for i in range(n):
            writer.writerow([fmt(col[i]) for fmt, col in zip(fmts, cols, strict=True)])
    return n


def _formatter(kind: type) -> Callable[[Any], str]:
    if kind is int:
        return lambda v: str(int(v))
    if kind is float:
        return lambda v: "nan" if v is None or v != v else repr(float(v))
    return str


def read_table(
    path: str | os.PathLike[str], schema: TableSchema, check_monotonic: bool = True, text: str | None = None
) -> dict[str, np.ndarray]:
    """Read and check a CSV table (``-``: stdin); returns column arrays.

    ``text``: the table's content, already read (``path`` then only names it).
    Raises ``TakeError`` naming the file when it is not UTF-8 text, the header
    differs from the schema, a value does not parse, or the stamps go backwards.
    """
    name = "<stdin>" if str(path) == "-" else str(path)
    if text is None:
        try:
            text = read_text(path, f"a {schema.name} table (CSV)", TakeError)
        except FileNotFoundError as exc:
            raise TakeError(f"{name}: file not found") from exc
        except OSError as exc:
            raise TakeError(f"{name}: cannot read: {exc.strerror or exc}") from exc
    lines = text.splitlines()
    rows = csv.reader(lines)
    expected = [c.name for c in schema.columns]
    header = next(rows, None)
    if header is None:
        raise TakeError(f"{name}: empty file, expected the header {','.join(expected)}")
    _check_header(name, header, schema)
    kinds = {c.name: c.kind for c in schema.columns}
    blank: dict[str, Any] = {c.name: (np.nan if c.kind is float else "") for c in schema.columns
                             if c.name in schema.optional and c.kind is not int}
    parsers = {col: _int64 if kinds.get(col, schema.extra_kind) is int else kinds.get(col, schema.extra_kind)
               for col in header}
    parts: dict[str, list[np.ndarray]] = {col: [] for col in header}
    first = 0  # index of the chunk's first body row (line first + 2)
    # Parsed in chunks of rows so that a long timeline does not hold every row as Python strings.
    while body := list(itertools.islice(rows, 4096)):
        for j, col in enumerate(header):
            kind = kinds.get(col, schema.extra_kind)
            values = []
            for i, row in enumerate(body, start=first):
                if len(row) != len(header):
                    raise TakeError(f"{name}: line {i + 2} has {len(row)} fields, expected {len(header)}")
                try:
                    values.append(blank[col] if col in blank and not row[j].strip() else parsers[col](row[j]))
                except ValueError as exc:
                    raise TakeError(
                        f"{name}: line {i + 2}, column {col}: {row[j]!r} is not "
                        f"{ {int: 'a (64-bit) integer', float: 'a number'}.get(kind, kind.__name__)}"
                    ) from exc
            dtype = {int: np.int64, float: np.float64}.get(kind, object)
            parts[col].append(np.array(values, dtype=dtype))
        first += len(body)
    out: dict[str, np.ndarray] = {}
    for col in header:
        dtype = {int: np.int64, float: np.float64}.get(kinds.get(col, schema.extra_kind), object)
        out[col] = np.concatenate(parts[col]) if parts[col] else np.array([], dtype=dtype)
    for c in schema.columns:
        if c.bounds is not None and c.name in out:
            low, high = c.bounds
            outside = np.flatnonzero((out[c.name] < low) | (out[c.name] > high))
            if outside.size:
                i = int(outside[0])
                more = f" (and {outside.size - 1} more rows)" if outside.size > 1 else ""
                raise TakeError(f"{name}: line {i + 2}, column {c.name}: {float(out[c.name][i]):g} is outside "
                                f"{low:g}..{high:g}{more}", hint=f"the {c.name} column holds {c.doc}")
    if check_monotonic and schema.monotonic and schema.monotonic in out:
        stamps = out[schema.monotonic]
        back = np.flatnonzero(np.diff(stamps) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise TakeError(
                f"{name}: {schema.monotonic} goes backwards at line {i + 2} "
                f"({stamps[i - 1]} -> {stamps[i]})"
            )
    return out


def _int64(text: str) -> int:
    """An integer cell (``ValueError`` beyond 64 bits, as for one that is no integer)."""
    value = int(text)
    if not -INT64 <= value < INT64:
        raise ValueError(f"{text!r} does not fit in 64 bits")
    return value


def _check_header(name: str, header: list[str], schema: TableSchema) -> None:
    expected = [c.name for c in schema.columns]

    def is_extra(h: str) -> bool:
        return bool(schema.extra_suffixes) and h.endswith(schema.extra_suffixes) and h not in expected

    allowed = f" (then columns ending in {', '.join(schema.extra_suffixes)})" if schema.extra_suffixes else ""
    if not schema.optional:
        if header[: len(expected)] != expected or not all(is_extra(h) for h in header[len(expected) :]):
            raise TakeError(
                f"{name}: wrong header {','.join(header)!r}",
                hint=f"a {schema.name} table starts with {','.join(expected)}{allowed}",
            )
        return
    required = [c for c in expected if c not in schema.optional]
    missing = [c for c in required if c not in header]
    stray = [h for h in header if h not in expected and not is_extra(h)]
    twice = sorted({h for h in header if header.count(h) > 1})
    if missing or stray or twice:
        why = "; ".join(part for part in (
            f"missing {', '.join(missing)}" if missing else "",
            f"unknown column(s) {', '.join(stray)}" if stray else "",
            f"repeated {', '.join(twice)}" if twice else "",
        ) if part)
        raise TakeError(
            f"{name}: wrong header {','.join(header)!r}: {why}",
            hint=f"a {schema.name} table has the columns {','.join(required)} and, optionally and in any "
                 f"order, {','.join(c for c in expected if c in schema.optional)}{allowed}",
        )


# --------------------------------------------------------------------------- the take


class Take:
    """An opened take directory with its manifest."""

    def __init__(self, path: Path, manifest: Manifest) -> None:
        self.path = path
        self.manifest = manifest

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Take:
        root = Path(path)
        if not root.is_dir():
            raise TakeError(
                f"{root}: not a take directory" + (" (it is a file)" if root.exists() else " (not found)"),
                hint="make one with: vbeam extract BAG -o TAKE",
            )
        mpath = root / MANIFEST
        try:
            text = mpath.read_text(encoding="utf-8")
        except FileNotFoundError as exc:
            raise TakeError(
                f"{mpath}: manifest missing",
                hint="a take directory holds take.json; make one with: vbeam extract BAG -o TAKE",
            ) from exc
        except (OSError, UnicodeDecodeError) as exc:
            raise TakeError(f"{mpath}: cannot read the manifest: {exc}") from exc
        return cls(root, manifest_from_json(text, str(mpath)))

    def file(self, rel: str) -> Path:
        return self.path / rel

    def ref(self, rel: str) -> FileRef:
        """Hash and size a file of the take into a ``FileRef``."""
        return file_ref(self.path, rel)

    @property
    def geometry(self) -> ArrayGeometry:
        return self.manifest.array_of(str(self.path / MANIFEST))

    def intrinsics(self) -> CameraIntrinsics | None:
        cam = self.manifest.streams.camera
        if cam is None:
            return None
        try:
            data = json.loads(self.file(cam.file.path).read_text(encoding="utf-8"))
            return CameraIntrinsics.from_dict(data)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise TakeError(f"{self.file(cam.file.path)}: not valid camera intrinsics: {described(exc)}") from exc

    def read_table(self, stream: TableStream) -> dict[str, np.ndarray]:
        schema = TABLES.get(stream.table)
        if schema is None:
            raise TakeError(f"{self.path / MANIFEST}: {stream.file.path} is listed as a table of kind "
                            f"{stream.table!r}, not one of {', '.join(TABLES)}")
        return read_table(self.file(stream.file.path), schema)

    def require(self, stream: str, made_by_hint: str) -> Any:
        value = getattr(self.manifest.streams, stream)
        if value is None or value == {}:
            raise TakeError(f"{self.path}: the take has no {stream} stream", hint=made_by_hint)
        return value

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Exclusive lock for a read-modify-write of the manifest."""
        lock_path = self.path / ".take.lock"
        with open(lock_path, "a+") as lock:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock.fileno(), fcntl.LOCK_UN)

    def update(self, change: Callable[[Manifest], Manifest], entry: ProvenanceEntry | None = None) -> Manifest:
        """Apply ``change`` to the current manifest under the lock and save it atomically.

        The manifest is re-read under the lock so that concurrent commands
        adding different streams to one take do not lose each other's work.
        """
        with self.locked():
            current = Take.open(self.path).manifest
            updated = change(current)
            if entry is not None:
                updated = updated.with_provenance(entry)
            write_text(self.path / MANIFEST, manifest_to_json(updated), overwrite=True)
            self.manifest = updated
        return updated


def file_ref(root: str | os.PathLike[str], rel: str) -> FileRef:
    path = Path(root) / rel
    return FileRef(path=rel, sha256=sha256_file(path), bytes=path.stat().st_size)


@contextlib.contextmanager
def create_take(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Build a new take in a temporary directory; it appears at ``path`` only when complete.

    The caller writes the stream files and finally ``take.json`` (with
    ``write_manifest``) into the yielded directory.  A take without a
    manifest at the end is an error and nothing is moved into place.
    """
    with atomic_dir(path, overwrite) as tmp:
        yield tmp
        if not (tmp / MANIFEST).is_file():
            raise TakeError(f"{path}: internal error: take built without a manifest")


def write_manifest(root: str | os.PathLike[str], manifest: Manifest) -> None:
    write_text(Path(root) / MANIFEST, manifest_to_json(manifest), overwrite=True)


def is_take(path: str | os.PathLike[str]) -> bool:
    return (Path(path) / MANIFEST).is_file()
