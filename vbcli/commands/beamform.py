"""``vbeam beamform TAKE... --method NAME``: enhanced audio from a take's array audio.

Typed command functions (``beamform_take``, ``evaluate_take``) do the take
work; the click command only parses options.  Methods: vbcli.dsp.methods.
"""

from __future__ import annotations

import logging
import re
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import click

from vbcli.audio import read_audio
from vbcli.commands.options import (
    choice_of,
    common_options,
    finite,
    guard_outputs,
    jobs_option,
    overwrite_option,
    progress,
    resolve_jobs,
)
from vbcli.dsp.aoi import AOI_INPUT, AoiTrack, LostPolicy
from vbcli.dsp.methods import BEAMFORMERS, BeamJob, BeamOutput, BeamParams, beamform
from vbcli.dsp.metrics import Scores, score
from vbcli.errors import BeamformError, UsageError, VbeamError
from vbcli.fsio import STDIO, read_text
from vbcli.geometry import load_geometry
from vbcli.take import (
    BEAMS_DIR,
    BeamStream,
    Take,
    file_ref,
    provenance,
    read_table,
)
from vbcli.takecheck import check_audio_file, read_segments

LOG = logging.getLogger("vbcli.beamform")
FORMATS = {"int16": "PCM_16", "float": "FLOAT"}


@dataclass(frozen=True)
class BeamformRequest:
    method: str
    params: BeamParams = field(default_factory=BeamParams)
    aoi: str | None = None  # file or "-" (stdin text already read into aoi_text)
    aoi_text: str | None = None
    angle: float | None = None  # AOI methods: one known angle (deg) instead of a timeline
    output: str | None = None  # None: beams/<name>.wav in the take; "-": stdout
    name: str | None = None
    geometry: str | None = None
    c: float | None = None
    sample_format: str | None = None  # None: the method's default (int16; BeamformIt's output_format)
    overwrite: bool = False
    bfit_config_file: str | None = None
    kaldi: bool = False


@dataclass(frozen=True)
class BeamSummary:
    take: str
    name: str
    method: str
    wav: str
    samples: int
    sample_rate: int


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


def _bfit_config(req: BeamformRequest) -> Any:
    if not req.method.startswith("beamformit"):
        if req.bfit_config_file or req.kaldi:
            raise UsageError(f"--config and --kaldi apply to the beamformit methods, not {req.method}")
        return None
    from vbcli.dsp.beamformit import BeamformItConfig

    if req.bfit_config_file and req.kaldi:
        raise UsageError("give --config FILE or --kaldi, not both")
    if req.bfit_config_file:
        return BeamformItConfig.from_file(req.bfit_config_file)
    return BeamformItConfig.kaldi() if req.kaldi else BeamformItConfig()


def beam_name(req: BeamformRequest) -> str:
    name = req.name or req.method + ("+pf" if req.params.postfilter else "")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", name):
        raise UsageError(
            f"beam name {name!r} is not a plain file name",
            hint="use letters, digits and . _ + - (it names beams/<name>.wav)",
        )
    return name


def beamform_take(take_path: str, req: BeamformRequest, show_progress: bool = False) -> BeamSummary:
    """Beamform one take; store the beam in it (default) or write ``req.output``."""
    take = Take.open(take_path)
    audio = take.require("audio", "make the take with: vbeam extract BAG -o TAKE")
    audio_path = check_audio_file(take, audio)
    geometry = load_geometry(req.geometry) if req.geometry else take.geometry
    c = geometry.speed_of_sound_m_s if req.c is None else req.c
    params = replace(req.params, c=c, bfit_config=_bfit_config(req))
    method = BEAMFORMERS[req.method]
    aoi = _load_aoi(take, req, audio.sample_rate_hz, params.lost) if method.needs_aoi else None
    if method.needs_aoi and aoi is None:
        hint = (f"run `vbeam track {take.path}` first, or pass --aoi FILE or --angle DEG"
                if take.manifest.streams.frames is not None else
                "the take has no video frames to track: pass --angle DEG (a known, fixed direction) or "
                "--aoi FILE (a CSV of stamp_ns,aoi_deg rows)")
        raise BeamformError(f"{take.path}: method {req.method} needs an AOI timeline and the take has none",
                            hint=hint)
    job = BeamJob(audio_path, geometry, aoi, params)
    name = beam_name(req)
    subtype = None if req.sample_format is None else FORMATS[req.sample_format]
    bar = progress(f"beamform {name} {take.path.name}", "s") if show_progress else None
    prog = (lambda d, t: bar(d / audio.sample_rate_hz, (t or 0) / audio.sample_rate_hz)) if bar else None
    try:
        if req.output == STDIO:
            with tempfile.TemporaryDirectory() as tmp:
                wav = Path(tmp) / f"{name}.wav"
                out = beamform(req.method, job, wav, subtype, overwrite=True, progress=prog)
                with open(wav, "rb") as handle:
                    shutil.copyfileobj(handle, sys.stdout.buffer)
                sys.stdout.buffer.flush()
            return BeamSummary(str(take.path), name, req.method, STDIO, out.n_samples, out.sample_rate)
        if req.output is not None:
            wav = Path(req.output)
            out = beamform(req.method, job, wav, subtype, req.overwrite, wav.with_suffix(".json"), prog)
            return BeamSummary(str(take.path), name, req.method, str(wav), out.n_samples, out.sample_rate)
        rel_wav, rel_json = f"{BEAMS_DIR}/{name}.wav", f"{BEAMS_DIR}/{name}.json"
        out = beamform(req.method, job, take.file(rel_wav), subtype, req.overwrite, take.file(rel_json), prog)
    finally:
        if bar is not None:
            bar.close()
    _register(take, name, out, rel_wav, rel_json, req, job)
    return BeamSummary(str(take.path), name, req.method, str(take.file(rel_wav)), out.n_samples, out.sample_rate)


def _register(take: Take, name: str, out: BeamOutput, rel_wav: str, rel_json: str, req: BeamformRequest,
              job: BeamJob) -> None:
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


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalRow:
    take: str
    beam: str
    scores: Scores
    reference: str = "early"  # the truth image scored against: a key of REFERENCES


@dataclass(frozen=True)
class Reference:
    stream: str  # the field of streams.truth
    description: str


REFERENCES = {
    "direct": Reference("clean_direct", "the direct-path speech image at the reference mic "
                        "(truth/clean_direct.wav: the direct sound alone, no reflection)"),
    "early": Reference("clean_early", "the early speech image at the reference mic (truth/clean_early.wav: "
                       "direct path + first 50 ms of the room response, the reference mic's own early "
                       "reflections included, which favours that raw channel over a beam)"),
    "reverberant": Reference("clean", "the REVERBERANT speech image at the reference mic (truth/clean.wav: "
                             "full room response; beams that change the reverberation score low)"),
}
#: Scored against when --eval-ref is not given (those the take has; else its reverberant image).
DEFAULT_REFERENCES = ("direct", "early")


def eval_references(take: Take, wanted: tuple[str, ...] = ()) -> list[str]:
    """The references to score ``take`` against: ``wanted`` (each must be in the take), else the
    default ones it has, else the reverberant image."""
    truth = take.manifest.streams.truth
    have = [k for k, r in REFERENCES.items() if truth is not None and getattr(truth, r.stream) is not None]
    if wanted:
        missing = [k for k in wanted if k not in have]
        if missing:
            raise BeamformError(
                f"{take.path}: the take has no {', '.join(f'truth/{REFERENCES[k].stream}.wav' for k in missing)} "
                f"(--eval-ref {' '.join(missing)})",
                hint=f"it has: {', '.join(have) or 'no clean reference'}; takes simulated by this vbeam have "
                     "all three (vbeam simulate, then vbeam extract)",
            )
        return list(dict.fromkeys(wanted))
    chosen = [k for k in DEFAULT_REFERENCES if k in have] or [k for k in have if k == "reverberant"]
    if not chosen:
        raise BeamformError(
            f"{take.path}: the take has no clean reference (streams.truth.clean_direct, .clean_early or "
            ".clean) to score against",
            hint="--eval needs a simulated take (vbeam simulate, then vbeam extract)",
        )
    return chosen


def _segments(take: Take, rate: int) -> list[tuple[int, int]] | None:
    refs = take.manifest.streams.references
    if refs is None or refs.segments is None:
        return None
    segments = read_segments(take.file(refs.segments.path))
    return [(int(round(start * rate)), int(round(end * rate))) for _, start, end in segments.values()] or None


@dataclass(frozen=True)
class EvalInputs:
    """What a take's beams are scored against: the clean references (each checked against take.json
    and read), their rate and the speech segments."""

    paths: dict[str, Path]
    cleans: dict[str, Any]
    rate: int
    segments: list[tuple[int, int]] | None


def eval_inputs(take: Take, which: list[str]) -> EvalInputs:
    """Read the references ``which`` (keys of REFERENCES) and the segments; a damaged one raises
    here, before any beam is made or scored."""
    truth = take.manifest.streams.truth
    paths, cleans, rate = {}, {}, 0
    for key in which:
        paths[key] = check_audio_file(take, getattr(truth, REFERENCES[key].stream))
        clean, rate = read_audio(paths[key])
        cleans[key] = clean[0]
    return EvalInputs(paths, cleans, rate, _segments(take, rate))


def evaluate_take(take_path: str, beams: list[str] | None = None, with_input: bool = True,
                  references: tuple[str, ...] = ()) -> list[EvalRow]:
    """Score the take's beams (all, or ``beams``) and its reference microphone against each of
    ``references`` (keys of REFERENCES; default: ``eval_references``)."""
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
        sig, srate = read_audio(path)
        if srate != inputs.rate:
            raise BeamformError(f"{path}: {srate} Hz, the clean reference is {inputs.rate} Hz")
        channel = sig[take.geometry.reference] if label.startswith("(input") else sig[0]
        for key in which:
            try:
                scores = score(channel, inputs.cleans[key], inputs.rate, inputs.segments)
            except BeamformError as exc:
                raise BeamformError(f"{path} against {inputs.paths[key]}: {exc.message}", hint=exc.hint) from exc
            rows.append(EvalRow(str(take.path), label, scores, key))
    return rows


def format_eval(rows: list[EvalRow]) -> str:
    """One table per reference, each headed by what it is (and the takes it applies to, when not all)."""
    head = f"{'take':<24} {'beam':<18} {'SI-SDR (dB)':>12} {'PESQ (MOS-LQO)':>15} {'STOI (0..1)':>12} {'lag (samples)':>14}"
    all_takes = sorted({Path(r.take).name for r in rows})
    blocks = []
    for which in (k for k in REFERENCES if any(r.reference == k for r in rows)):
        mine = [r for r in rows if r.reference == which]
        takes = sorted({Path(r.take).name for r in mine})
        scope = "" if takes == all_takes else f" ({', '.join(takes)})"
        lines = [f"reference{scope}: {REFERENCES[which].description}", head, "-" * len(head)]
        for r in mine:
            s = r.scores
            lines.append(f"{Path(r.take).name:<24} {r.beam:<18} {s.si_sdr_db:12.2f} {s.pesq_mos:15.2f} "
                         f"{s.stoi:12.3f} {s.lag_samples:14.2f}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


# --------------------------------------------------------------------------- CLI


@dataclass(frozen=True)
class TakeFailure:
    """A take that failed in a worker process (errors are returned, not pickled)."""

    take: str
    exit_code: int
    message: str


def _run(args: tuple[str, BeamformRequest, bool]) -> BeamSummary | TakeFailure:
    try:
        return beamform_take(*args)
    except VbeamError as exc:
        return TakeFailure(args[0], exc.exit_code, str(exc))


@click.command("beamform")
@click.argument("takes", nargs=-1, required=True, type=click.Path(file_okay=False, path_type=str))
@click.option("-m", "--method", type=choice_of(BEAMFORMERS), help="Beamforming method (docs/methods.md).")
@click.option("--aoi", "aoi", type=str, default=None,
              help="AOI timeline CSV (default: the take's aoi.csv; '-' reads stdin; the columns "
                   "stamp_ns,aoi_deg suffice).")
@click.option("-o", "--output", type=str, default=None,
              help="Output WAV (sidecar beside it as .json; '-' = stdout, no sidecar). "
                   "Default: beams/<name>.wav in the take, registered in take.json.")
@click.option("--name", type=str, default=None, help="Beam name (default: the method, +pf with --postfilter).")
@click.option("--angle", type=finite(-90, 90), default=None,
              help="Known, fixed direction (deg from the MRA, + = left): ds's steering angle (default 0); "
                   "for ds-aoi, mvdr-aoi and beamformit-aoi it replaces the AOI timeline.")
@click.option("--channel", type=click.IntRange(min=1), default=None,
              help="ref: channel number (1-based; default: the geometry's reference).")
@click.option("--window-ms", type=finite(min=0, min_open=True), default=50.0, show_default=True,
              help="ds/ds-aoi: steering update interval (ms).")
@click.option("--geometry", type=str, default=None, help="Array geometry preset or JSON (default: the take's).")
@click.option("--c", "c", type=finite(min=0, min_open=True), default=None,
              help="Speed of sound, m/s (default: the geometry's, 343).")
@click.option("--format", "sample_format", type=click.Choice(sorted(FORMATS)), default=None,
              help="Output sample format (default int16; beamformit methods: the config's output_format, "
                   "by default the input's format, as the tool).")
@click.option("--postfilter", is_flag=True, help="Apply the Zelinski multichannel Wiener post-filter.")
@click.option("--lost", "lost_fallback", type=click.Choice(["hold", "blend"]), default="hold", show_default=True,
              help="AOI methods, target lost: hold the last angle, or blend to 0 deg after --lost-timeout.")
@click.option("--lost-timeout", type=finite(min=0), default=2.0, show_default=True,
              help="Seconds lost before --lost blend starts (blend lasts 0.5 s).")
@click.option("--config", "bfit_config", type=click.Path(dir_okay=False, exists=True), default=None,
              help="beamformit: BeamformIt-style 'name = value' configuration file.")
@click.option("--kaldi", is_flag=True, help="beamformit: the AMI/Kaldi settings.")
@click.option("--fractional", is_flag=True, help="beamformit-aoi: keep fractional AOI delays.")
@click.option("--eval", "do_eval", is_flag=True,
              help="Score beams (SI-SDR, PESQ, STOI) against the take's clean speech images: by default "
                   "the direct-path image (truth/clean_direct.wav) and the early image (truth/clean_early.wav), "
                   "those the take has (else the reverberant clean.wav); without --method, scores the "
                   "take's existing beams.")
@click.option("--eval-ref", "eval_refs", type=click.Choice(list(REFERENCES)), multiple=True,
              help="--eval: the reference(s) to score against (repeatable): direct, early or reverberant.")
@overwrite_option
@jobs_option(1)
@common_options
def command(takes: tuple[str, ...], method: str | None, aoi: str | None, output: str | None, name: str | None,
            angle: float | None, channel: int | None, window_ms: float, geometry: str | None, c: float | None,
            sample_format: str | None, postfilter: bool, lost_fallback: str, lost_timeout: float,
            bfit_config: str | None, kaldi: bool, fractional: bool, do_eval: bool, eval_refs: tuple[str, ...],
            overwrite: bool,
            jobs: int) -> None:
    """Beamform TAKE(s) with --method; store beams/<name>.wav and .json in each take.

    Angles: degrees from the array's main response axis, + = left (vbcli/geometry.py).
    """
    if eval_refs and not do_eval:
        raise UsageError("--eval-ref chooses what --eval scores against; add --eval")
    guard_outputs([*takes, aoi, bfit_config, geometry],
                  [output] if output in (None, STDIO) else [output, Path(output).with_suffix(".json")])
    if method is None:
        if not do_eval:
            raise UsageError("give --method NAME (or --eval to score the takes' existing beams)")
        rows = [row for take in takes for row in evaluate_take(take, references=eval_refs)]
        click.echo(format_eval(rows))
        return
    if len(takes) > 1 and (output is not None or aoi == STDIO):
        raise UsageError("-o and --aoi - take a single TAKE")
    if len(takes) > 1 and aoi is not None:
        raise UsageError("--aoi FILE takes a single TAKE (each take uses its own aoi.csv otherwise)")
    if do_eval and output is not None:
        raise UsageError("--eval scores beams stored in the take; drop -o")
    if do_eval:
        for take in takes:
            opened = Take.open(take)
            eval_inputs(opened, eval_references(opened, eval_refs))
    if fractional and method != "beamformit-aoi":
        raise UsageError("--fractional applies to --method beamformit-aoi")
    needs_aoi = BEAMFORMERS[method].needs_aoi
    if angle is not None and method == "beamformit":
        raise UsageError("beamformit is blind and takes no --angle", hint="use --method beamformit-aoi --angle DEG")
    params = BeamParams(
        angle_deg=0.0 if angle is None or needs_aoi else angle, channel=None if channel is None else channel - 1, window_ms=window_ms,
        postfilter=postfilter, lost=LostPolicy(fallback=lost_fallback, timeout_s=lost_timeout),  # type: ignore[arg-type]
        fractional=fractional,
    )
    aoi_text = read_text(STDIO, "an AOI timeline (CSV, as vbeam track writes)") if aoi == STDIO else None
    req = BeamformRequest(method=method, params=params, aoi=aoi, aoi_text=aoi_text,
                          angle=angle if needs_aoi else None, output=output, name=name,
                          geometry=geometry, c=c, sample_format=sample_format, overwrite=overwrite,
                          bfit_config_file=bfit_config, kaldi=kaldi)
    n_jobs = min(resolve_jobs(jobs), len(takes))
    if n_jobs > 1:
        with ProcessPoolExecutor(max_workers=n_jobs) as pool:
            results = list(pool.map(_run, [(t, req, False) for t in takes]))
        failures = [r for r in results if isinstance(r, TakeFailure)]
        summaries = [r for r in results if isinstance(r, BeamSummary)]
        if failures:
            for s in summaries:
                click.echo(f"{s.take}: {s.name} -> {s.wav} ({s.samples / s.sample_rate:.2f} s)")
            text = "\n".join(f"{f.take}: {f.message}" for f in failures)
            more = f"{len(failures)} of {len(takes)} takes failed:\n" if len(takes) > 1 else ""
            if all(f.exit_code == 2 for f in failures):
                raise UsageError(more + text)
            raise BeamformError(more + text)
    else:
        summaries = [beamform_take(t, req, show_progress=True) for t in takes]
    for s in summaries:
        LOG.info("%s: %s -> %s (%d samples, %.2f s)", s.take, s.method, s.wav, s.samples, s.samples / s.sample_rate)
    if do_eval:
        rows = [row for s in summaries for row in evaluate_take(s.take, [s.name], references=eval_refs)]
        click.echo(format_eval(rows))
    elif output != STDIO:
        for s in summaries:
            click.echo(f"{s.take}: {s.name} -> {s.wav} ({s.samples / s.sample_rate:.2f} s)")
