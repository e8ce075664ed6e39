"""``vbeam beamform TAKE... --method NAME``: enhanced audio from a take's array audio.

The command parses options; the take-level work is ``vbcli.dsp.pipeline``
(``beamform_take``, ``evaluate_take``), the methods and their options are the
registry ``vbcli.dsp.beamformers.BEAMFORMERS`` (docs/methods.md).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from vbcli.commands._registry import given_options, given_paths, registry_epilog, registry_options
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
from vbcli.dsp.beamformers import BEAMFORMERS, EVAL_REFERENCES, SAMPLE_FORMATS
from vbcli.errors import BeamformError, UsageError
from vbcli.fsio import STDIO, read_text

LOG = logging.getLogger("vbcli.beamform")


@click.command("beamform", epilog=registry_epilog(BEAMFORMERS, "Methods"))
@click.argument("takes", nargs=-1, required=True, type=click.Path(file_okay=False, path_type=str))
@click.option("-m", "--method", type=choice_of(BEAMFORMERS), help="Beamforming method (docs/methods.md).")
@registry_options(BEAMFORMERS)
@click.option("-o", "--output", type=str, default=None,
              help="Output WAV (sidecar beside it as .json; '-' = stdout, no sidecar). "
                   "Default: beams/<name>.wav in the take, registered in take.json.")
@click.option("--name", type=str, default=None, help="Beam name (default: the method, +pf with --postfilter).")
@click.option("--geometry", type=str, default=None, help="Array geometry preset or JSON (default: the take's).")
@click.option("--c", "c", type=finite(min=0, min_open=True), default=None,
              help="Speed of sound, m/s (default: the geometry's, 343).")
@click.option("--format", "sample_format", type=click.Choice(sorted(SAMPLE_FORMATS)), default=None,
              help="Output sample format (default int16; beamformit methods: the config's output_format, "
                   "by default the input's format, as the tool).")
@click.option("--postfilter", is_flag=True, help="Apply the Zelinski multichannel Wiener post-filter.")
@click.option("--eval", "do_eval", is_flag=True,
              help="Score beams (SI-SDR, PESQ, STOI) against the take's clean speech images: by default "
                   "the direct-path image (truth/clean_direct.wav) and the early image (truth/clean_early.wav), "
                   "those the take has (else the reverberant clean.wav); without --method, scores the "
                   "take's existing beams.")
@click.option("--eval-ref", "eval_refs", type=click.Choice(list(EVAL_REFERENCES)), multiple=True,
              help="--eval: the reference(s) to score against (repeatable): direct, early or reverberant.")
@overwrite_option
@jobs_option(1)
@common_options
def command(takes: tuple[str, ...], method: str | None, output: str | None, name: str | None, geometry: str | None,
            c: float | None, sample_format: str | None, postfilter: bool, do_eval: bool, eval_refs: tuple[str, ...],
            overwrite: bool, jobs: int, **options: Any) -> None:
    """Beamform TAKE(s) with --method; store beams/<name>.wav and .json in each take.

    Angles: degrees from the array's main response axis, + = left (vbcli/geometry.py).
    """
    from vbcli.dsp.pipeline import (
        BeamSummary,
        TakeFailure,
        beam_name,
        beamform_take,
        beamform_takes,
        check_eval_inputs,
        evaluate_take,
        format_eval,
        request_from_options,
    )

    given = given_options(BEAMFORMERS, options)
    aoi = given.get("aoi")
    if eval_refs and not do_eval:
        raise UsageError("--eval-ref chooses what --eval scores against; add --eval")
    guard_outputs([*takes, *given_paths(BEAMFORMERS, given), geometry],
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
            check_eval_inputs(take, eval_refs)
    req = request_from_options(method, given, postfilter, output=output, name=name, geometry=geometry, c=c,
                               sample_format=sample_format, overwrite=overwrite)
    if req.aoi == STDIO:
        req = replace(req, aoi_text=read_text(STDIO, "an AOI timeline (CSV, as vbeam track writes)"))
    n_jobs = min(resolve_jobs(jobs), len(takes))
    if n_jobs > 1:
        results = beamform_takes(takes, req, n_jobs)
        failures = [r for r in results if isinstance(r, TakeFailure)]
        summaries = [r for r in results if isinstance(r, BeamSummary)]
        if failures:
            _echo_written(summaries)
            text = "\n".join(f"{f.take}: {f.message}" for f in failures)
            more = f"{len(failures)} of {len(takes)} takes failed:\n" if len(takes) > 1 else ""
            if all(f.exit_code == 2 for f in failures):
                raise UsageError(more + text)
            raise BeamformError(more + text)
    else:
        summaries = []
        for take in takes:
            with progress(f"beamform {beam_name(req)} {Path(take).name}", "s") as bar:
                summaries.append(beamform_take(take, req, bar))
    for s in summaries:
        LOG.info("%s: %s -> %s (%d samples, %.2f s)", s.take, s.method, s.wav, s.samples, s.samples / s.sample_rate)
    if do_eval:
        rows = [row for s in summaries for row in evaluate_take(s.take, [s.name], references=eval_refs)]
        click.echo(format_eval(rows))
    elif output != STDIO:
        _echo_written(summaries)


def _echo_written(summaries: list[Any]) -> None:
    for s in summaries:
        click.echo(f"{s.take}: {s.name} -> {s.wav} ({s.samples / s.sample_rate:.2f} s)")
