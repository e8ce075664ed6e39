"""``vbeam track TAKE``: detect the target in every frame and track its AOI."""

from __future__ import annotations

import json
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
from vbcli.errors import OutputExistsError
from vbcli.fsio import STDIO
from vbcli.vision.detectors import DETECTORS


@click.command("track", epilog=registry_epilog(DETECTORS, "Detectors"))
@click.argument("take", type=click.Path(file_okay=False, path_type=str))
@click.option("--detector", type=choice_of(DETECTORS), default="sign", show_default=True,
              help="What to look for in the frames.")
@registry_options(DETECTORS)
@click.option("--lost-after", type=finite(min=0), default=1.0, show_default=True,
              help="Seconds of coasting without a detection before the target is lost.")
@click.option("--smooth", is_flag=True,
              help="Offline: smooth the track with past and future frames (RTS), removing the filter lag.")
@click.option("-o", "--output", default=None,
              help="Write the timeline here instead of aoi.csv in the take ('-': stdout, take untouched).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Also draw the AOI over time (with the truth when the take has it) to this PNG.")
@click.option("--eval", "do_eval", is_flag=True, help="Compare with the take's ground-truth AOI; print errors.")
@click.option("--json", "as_json", is_flag=True, help="With --eval: print the figures as JSON.")
@jobs_option(1)
@overwrite_option
@common_options
def command(take: str, detector: str, lost_after: float, smooth: bool, output: str | None, plot_path: str | None,
            do_eval: bool, as_json: bool, jobs: int, overwrite: bool, **given: Any) -> None:
    """Detect the target in TAKE's frames, track its bearing and write the AOI timeline.

    AOI in degrees from the array's main response axis, + = target left of
    the image centre.  Default output: aoi.csv in the take.
    """
    from vbcli.take import AOI_FILE, TABLES, TableStream, Take, provenance, write_table
    from vbcli.vision.pipeline import (
        check_options,
        evaluate,
        evaluation_dict,
        format_evaluation,
        has_truth,
        require_truth,
        track_take,
        truth_at,
    )
    from vbcli.vision.plot import plot_timeline
    from vbcli.vision.tracker import TrackerConfig

    options = given_options(DETECTORS, given)
    guard_outputs([take, *given_paths(DETECTORS, options)], [output, plot_path])
    opened = Take.open(take)
    check_options(detector, options)
    in_take = output is None
    target = opened.file(AOI_FILE) if output is None else None if output == STDIO else Path(output)
    if target is not None and target.exists() and not overwrite:
        raise OutputExistsError(target)
    if plot_path and Path(plot_path).exists() and not overwrite:
        raise OutputExistsError(plot_path)
    if do_eval:
        require_truth(opened)
    config = TrackerConfig(lost_after_s=lost_after)
    with progress("track", "frames") as bar:
        timeline = track_take(opened, detector, options, resolve_jobs(jobs), config, bar, smooth)
    cols: dict[str, Any] = dict(timeline.columns)
    # everything is read before anything is written: a damaged truth table fails the command with no output
    truth = truth_at(opened, cols["stamp_ns"])[:2] if plot_path and has_truth(opened) else None
    ev = evaluate(timeline, opened) if do_eval else None
    write_table(output if output is not None else opened.file(AOI_FILE), TABLES["aoi"], cols, overwrite=overwrite)
    if in_take:
        stream = TableStream(file=opened.ref(AOI_FILE), table="aoi", rows=timeline.rows,
                             columns=tuple(cols), made_by="track")
        params = {"detector": detector, **options, "lost_after_s": lost_after, "smooth": smooth}
        frames = opened.manifest.streams.frames
        inputs = [opened.file(frames.index.path)] if frames else []
        opened.update(lambda m: m.with_streams(aoi=stream), provenance("track", params, inputs))
    if plot_path:
        plot_timeline(plot_path, cols, truth, title=f"{Path(take).name}: {detector}", overwrite=overwrite)
    if ev is not None:
        text = json.dumps(evaluation_dict(ev), indent=2) if as_json else format_evaluation(ev)
        click.echo(text, err=output == STDIO)
