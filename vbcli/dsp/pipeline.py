"""A take's array audio -> a beam stored in the take; the beams scored against the take's truth.

``beamform_take`` is the whole step of ``vbeam beamform`` for one take: it
opens the take, checks its audio against the manifest, loads the AOI timeline
for a method steered by one (the take's ``aoi.csv``, ``--aoi FILE`` or a fixed
``--angle``), runs the method and registers the beam and its provenance in
``take.json``.  ``beamform_takes`` runs it over several takes in worker
processes (failures returned, not raised); a cluster runner can call
``beamform_take`` per take instead.  ``evaluate_take`` scores a take's beams
(SI-SDR, PESQ, STOI) against its clean speech images.  Progress is a callable
(``vbcli.progress.Progress``) in seconds of audio, as ``vision.pipeline.track_take``'s.
"""

from __future__ import annotations

import logging
import re
import shutil
import sys
import tempfile
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vbcli.audio import iter_blocks, read_audio
from vbcli.dsp.aoi import AOI_INPUT, AoiTrack, LostPolicy
from vbcli.dsp.beamformers import (
    BEAMFORMERS,
    DEFAULT_EVAL_REFERENCES,
    EVAL_REFERENCES,
    SAMPLE_FORMATS,
    STEERING,
)
from vbcli.dsp.methods import BeamJob, BeamOutput, BeamParams, run_beamformer
from vbcli.dsp.metrics import Scores, score
from vbcli.errors import BeamformError, UsageError, VbeamError
from vbcli.fsio import STDIO
from vbcli.geometry import load_geometry
from vbcli.kaldi import read_segments
from vbcli.progress import Progress
from vbcli.take import BEAMS_DIR, BeamStream, Take, file_ref, provenance, read_table
from vbcli.takecheck import check_audio_file

LOG = logging.getLogger("vbcli.beamform")
_STEERING = {o.name for o in STEERING}


@dataclass(frozen=True)
class BeamformRequest:
    """One beamforming of a take: the method with its options, and where the beam goes."""

    method: str
    options: Mapping[str, Any] = field(default_factory=dict)  # the method's own (its registry entry's)
    params: BeamParams = field(default_factory=BeamParams)
    aoi: str | None = None  # AOI methods: a timeline file or "-" (stdin text already read into aoi_text)
    aoi_text: str | None = None
    angle: float | None = None  # AOI methods: one known angle (deg) instead of a timeline
    output: str | None = None  # None: beams/<name>.wav in the take; "-": stdout
    name: str | None = None
    geometry: str | None = None
    c: float | None = None
    sample_format: str | None = None  # a key of SAMPLE_FORMATS; None: the method's default
    overwrite: bool = False


def request_from_options(method: str, given: Mapping[str, Any], postfilter: bool = False,
                         **fields: Any) -> BeamformRequest:
    """The request for ``method`` from the command-line options of the registry (``given``: by option
    name, None = not given): the method's own go to the method, the ``STEERING`` ones (AOI methods)
    to the AOI timeline; an option that does not apply to ``method`` is a ``UsageError``."""
    entry = BEAMFORMERS.entry(method)
    given = {k: v for k, v in given.items() if v is not None}
    BEAMFORMERS.refuse(entry, given)
    steering = {o.name: given.get(o.name, o.default) for o in STEERING} if entry.needs_aoi else {}
    own = {k: v for k, v in given.items() if not (entry.needs_aoi and k in _STEERING)}
    entry.resolve(own)  # a value the method does not take: refused before any work
    lost = LostPolicy(fallback=steering["lost"], timeout_s=steering["lost_timeout"]) if steering else LostPolicy()
    return BeamformRequest(method, own, BeamParams(lost=lost, postfilter=postfilter),
                           aoi=steering.get("aoi"), angle=steering.get("angle_deg"), **fields)


@dataclass(frozen=True)
class BeamSummary:
    take: str
    name: str
    method: str
    wav: str
    samples: int
    sample_rate: int


def beam_name(req: BeamformRequest) -> str:
    """The beam's name: ``--name``, else the method (``+pf`` with the post-filter); a plain file name."""
    name = req.name or req.method + ("+pf" if req.params.postfilter else "")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", name):
        raise UsageError(
            f"beam name {name!r} is not a plain file name",
            hint="use letters, digits and . _ + - (it names beams/<name>.wav)",
        )
    return name


def _load_aoi(take: Take, req: BeamformRequest, rate: int, policy: LostPolicy) -> AoiTrack | None:
    if req.angle is not None:
        if req.aoi is not None:
            raise UsageError("give --aoi FILE or --angle DEG, not both")
        if take.manifest.streams.aoi is not None:
            LOG.info("%s: --angle %g deg replaces the take's AOI timeline", take.path, req.angle)
        return AoiTrack.constant(req.angle, rate, source=f"--angle {req.angle:g}")
    if req.aoi is not None:
        source = "<stdin>" if req.aoi == STDIO else req.aoi
        table = read_table(req.aoi, AOI_INPUT, text=req.aoi_text if req.aoi == STDIO else None)
    elif take.manifest.streams.aoi is not None:
        source = str(take.file(take.manifest.streams.aoi.file.path))
        table = read_table(source, AOI_INPUT)
    else:
        return None
    return AoiTrack.from_table(table, take.manifest.time_base_ns, rate, policy, source)


def _no_aoi(take: Take, method: str) -> BeamformError:
    hint = (f"run `vbeam track {take.path}` first, or pass --aoi FILE or --angle DEG"
            if take.manifest.streams.frames is not None else
            "the take has no video frames to track: pass --angle DEG (a known, fixed direction) or "
            "--aoi FILE (a CSV of stamp_ns,aoi_deg rows)")
    return BeamformError(f"{take.path}: method {method} needs an AOI timeline and the take has none", hint=hint)


def beamform_take(take_path: str, req: BeamformRequest, progress: Progress | None = None) -> BeamSummary:
    """Beamform one take; store the beam in it (default) or write ``req.output`` (``-``: stdout)."""
    take = Take.open(take_path)
    audio = take.require("audio", "make the take with: vbeam extract BAG -o TAKE")
    audio_path = check_audio_file(take, audio)
    geometry = load_geometry(req.geometry) if req.geometry else take.geometry
    params = replace(req.params, c=geometry.speed_of_sound_m_s if req.c is None else req.c)
    entry = BEAMFORMERS.entry(req.method)
    method = entry.build(**req.options)
    aoi = _load_aoi(take, req, audio.sample_rate_hz, params.lost) if entry.needs_aoi else None
    if entry.needs_aoi and aoi is None:
        raise _no_aoi(take, req.method)
    job = BeamJob(audio_path, geometry, aoi, params)
    name = beam_name(req)
    subtype = None if req.sample_format is None else SAMPLE_FORMATS[req.sample_format]
    rate = audio.sample_rate_hz
    prog = (lambda d, t: progress(d / rate, (t or 0) / rate)) if progress is not None else None

    def run(wav: Path, overwrite: bool, sidecar: Path | None) -> BeamOutput:
        return run_beamformer(entry, method, job, wav, subtype, overwrite, sidecar, prog)

    if req.output == STDIO:
        with tempfile.TemporaryDirectory() as tmp:
            wav = Path(tmp) / f"{name}.wav"
            out = run(wav, True, None)
            with open(wav, "rb") as handle:
                shutil.copyfileobj(handle, sys.stdout.buffer)
            sys.stdout.buffer.flush()
        return BeamSummary(str(take.path), name, req.method, STDIO, out.n_samples, out.sample_rate)
    if req.output is not None:
        wav = Path(req.output)
        out = run(wav, req.overwrite, wav.with_suffix(".json"))
        return BeamSummary(str(take.path), name, req.method, str(wav), out.n_samples, out.sample_rate)
    rel_wav, rel_json = f"{BEAMS_DIR}/{name}.wav", f"{BEAMS_DIR}/{name}.json"
    out = run(take.file(rel_wav), req.overwrite, take.file(rel_json))
    _register(take, name, out, rel_wav, rel_json, job)
    return BeamSummary(str(take.path), name, req.method, str(take.file(rel_wav)), out.n_samples, out.sample_rate)


def _register(take: Take, name: str, out: BeamOutput, rel_wav: str, rel_json: str, job: BeamJob) -> None:
    extras = tuple(file_ref(take.path, str(p.relative_to(take.path))) for p in out.extra_files)
    stream = BeamStream(
        method=out.method, audio=file_ref(take.path, rel_wav), sidecar=file_ref(take.path, rel_json),
        sample_rate_hz=out.sample_rate, samples=out.n_samples, sample_format=out.subtype,
        extra_files=extras, made_by="beamform",
    )
    timeline = job.aoi is not None and job.aoi.timeline
    inputs = [job.audio] + ([Path(job.aoi.source)] if job.aoi is not None and timeline else [])
    steering = {"aoi": job.aoi.source} if job.aoi is not None else {}
    entry = provenance("beamform", {"name": name, "method": out.method, **steering, **out.parameters}, inputs)
    take.update(lambda m: m.with_streams(beams={**m.streams.beams, name: stream}), entry)


@dataclass(frozen=True)
class TakeFailure:
    """A take that failed in a worker process (errors are returned, not pickled)."""

    take: str
    exit_code: int
    message: str


def _run(args: tuple[str, BeamformRequest]) -> BeamSummary | TakeFailure:
    try:
        return beamform_take(*args)
    except VbeamError as exc:
        return TakeFailure(args[0], exc.exit_code, str(exc))


def beamform_takes(takes: Sequence[str], req: BeamformRequest, jobs: int) -> list[BeamSummary | TakeFailure]:
    """``beamform_take`` on every take, ``jobs`` worker processes; results in take order, a take's
    failure (a ``VbeamError``) as a ``TakeFailure``."""
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_run, [(t, req) for t in takes]))


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalRow:
    take: str
    beam: str
    scores: Scores
    reference: str = "early"  # the truth image scored against: a key of EVAL_REFERENCES


def eval_references(take: Take, wanted: tuple[str, ...] = ()) -> list[str]:
    """The references to score ``take`` against: ``wanted`` (each must be in the take), else the
    default ones it has, else the reverberant image."""
    truth = take.manifest.streams.truth
    have = [k for k, r in EVAL_REFERENCES.items() if truth is not None and getattr(truth, r.stream) is not None]
    if wanted:
        missing = [k for k in wanted if k not in have]
        if missing:
            files = ", ".join(f"truth/{EVAL_REFERENCES[k].stream}.wav" for k in missing)
            raise BeamformError(
                f"{take.path}: the take has no {files} (--eval-ref {' '.join(missing)})",
                hint=f"it has: {', '.join(have) or 'no clean reference'}; takes simulated by this vbeam have "
                     "all three (vbeam simulate, then vbeam extract)",
            )
        return list(dict.fromkeys(wanted))
    chosen = [k for k in DEFAULT_EVAL_REFERENCES if k in have] or [k for k in have if k == "reverberant"]
    if not chosen:
        raise BeamformError(
            f"{take.path}: the take has no clean reference (streams.truth.clean_direct, .clean_early or "
            ".clean) to score against",
            hint="--eval needs a simulated take (vbeam simulate, then vbeam extract)",
        )
    return chosen


def _segments(take: Take, rate: int) -> list[tuple[int, int]] | None:
    """The take's reference segments as sample spans at ``rate`` (None: it has no segments)."""
    refs = take.manifest.streams.references
    if refs is None or refs.segments is None:
        return None
    segments = read_segments(take.file(refs.segments.path), BeamformError)
    return [(int(round(start * rate)), int(round(end * rate))) for _, start, end in segments.values()] or None


@dataclass(frozen=True)
class EvalInputs:
    """What a take's beams are scored against: the clean references (each checked against take.json
    and read), their rate and the speech segments."""

    paths: dict[str, Path]
    cleans: dict[str, np.ndarray]
    rate: int
    segments: list[tuple[int, int]] | None


def eval_inputs(take: Take, which: list[str]) -> EvalInputs:
    """Read the references ``which`` (keys of EVAL_REFERENCES) and the segments; a damaged one raises
    here, before any beam is made or scored."""
    truth = take.manifest.streams.truth
    paths, cleans, rate = {}, {}, 0
    for key in which:
        paths[key] = check_audio_file(take, getattr(truth, EVAL_REFERENCES[key].stream))
        clean, rate = read_audio(paths[key])
        cleans[key] = clean[0]
    return EvalInputs(paths, cleans, rate, _segments(take, rate))


def check_eval_inputs(take_path: str, references: tuple[str, ...] = ()) -> None:
    """Read everything ``evaluate_take`` scores against (the chosen references and the segments),
    so that ``beamform --eval`` fails on a damaged one before it makes any beam."""
    take = Take.open(take_path)
    eval_inputs(take, eval_references(take, references))


def evaluate_take(take_path: str, beams: list[str] | None = None, with_input: bool = True,
                  references: tuple[str, ...] = ()) -> list[EvalRow]:
    """Score the take's beams (all, or ``beams``) and its reference microphone against each of
    ``references`` (keys of EVAL_REFERENCES; default: ``eval_references``); every signal is checked
    against take.json first, and a signal that cannot be scored is named with its reference."""
    take = Take.open(take_path)
    which = eval_references(take, references)
    names = sorted(take.manifest.streams.beams) if beams is None else beams
    signals: list[tuple[str, Path]] = []
    if with_input and take.manifest.streams.audio is not None:
        signals.append((f"(input ch{take.geometry.reference + 1})", check_audio_file(take, take.manifest.streams.audio)))
    for name in names:
        beam = take.manifest.streams.beams.get(name)
        if beam is None:
            raise BeamformError(f"{take.path}: no beam named {name!r}")
        signals.append((name, check_audio_file(take, beam)))
    inputs = eval_inputs(take, which)
    rows = []
    for label, path in signals:
        channel, srate = _one_channel(path, take.geometry.reference if label.startswith("(input") else 0)
        if srate != inputs.rate:
            raise BeamformError(f"{path}: {srate} Hz, the clean reference is {inputs.rate} Hz")
        for key in which:
            try:
                scores = score(channel, inputs.cleans[key], inputs.rate, inputs.segments)
            except BeamformError as exc:
                raise BeamformError(f"{path} against {inputs.paths[key]}: {exc.message}", hint=exc.hint) from exc
            rows.append(EvalRow(str(take.path), label, scores, key))
    return rows


def _one_channel(path: Path, channel: int) -> tuple[np.ndarray, int]:
    """Channel ``channel`` of the audio file ``path``, read block by block (not all its channels)."""
    _, rate = read_audio(path, 0, 1)  # the rate (and a clear error for an unreadable file)
    parts = [block[channel].copy() for block in iter_blocks(path, 1 << 18)]
    return (np.concatenate(parts) if parts else np.zeros(0)), rate


def format_eval(rows: list[EvalRow]) -> str:
    """One table per reference, each headed by what it is (and the takes it applies to, when not all)."""
    head = (f"{'take':<24} {'beam':<18} {'SI-SDR (dB)':>12} {'PESQ (MOS-LQO)':>15} {'STOI (0..1)':>12} "
            f"{'lag (samples)':>14}")
    all_takes = sorted({Path(r.take).name for r in rows})
    blocks = []
    for which in (k for k in EVAL_REFERENCES if any(r.reference == k for r in rows)):
        mine = [r for r in rows if r.reference == which]
        takes = sorted({Path(r.take).name for r in mine})
        scope = "" if takes == all_takes else f" ({', '.join(takes)})"
        lines = [f"reference{scope}: {EVAL_REFERENCES[which].description}", head, "-" * len(head)]
        for r in mine:
            s = r.scores
            lines.append(f"{Path(r.take).name:<24} {r.beam:<18} {s.si_sdr_db:12.2f} {s.pesq_mos:15.2f} "
                         f"{s.stoi:12.3f} {s.lag_samples:14.2f}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)
