"""``vbeam track TAKE``: detect the target in every frame and track its AOI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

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
from vbcli.take import AOI_FILE, TABLES, TableStream, Take, provenance, write_table
from vbcli.vision.detectors import DETECTORS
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


@click.command("track")
@click.argument("take", type=click.Path(file_okay=False, path_type=str))
@click.option("--detector", type=choice_of(DETECTORS), default="sign", show_default=True,
              help="What to look for in the frames.")
@click.option("--marker-id", type=int, default=None, help="aruco: the marker to follow (default: any).")
@click.option("--dictionary", default=None, help="aruco: dictionary name, e.g. DICT_4X4_50, DICT_APRILTAG_36h11.")
@click.option("--template", "template", type=click.Path(dir_okay=False, exists=True), default=None,
              help="template: the image of the target to match.")
@click.option("--features", type=click.Choice(["orb", "sift"]), default=None,
              help="template: local features to match (default orb).")
@click.option("--model", type=click.Path(dir_okay=False), default=None,
              help="yolo/face: ONNX model file (yolo also: a Darknet .cfg with its .weights).")
@click.option("--class", "class_name", default=None, help='yolo: the class to follow, e.g. "stop sign".')
@click.option("--names", type=click.Path(dir_okay=False, exists=True), default=None,
              help="yolo: class names, one per line (default: the 80 COCO names).")
@click.option("--input-size", type=click.IntRange(min=32), default=None,
              help="yolo: network input size in px (default: from the ONNX file, else 640).")
@click.option("--layout", type=click.Choice(["auto", "yolov5", "yolov8", "yolox", "yolox-decoded"]), default=None,
              help="yolo: output layout (default: told apart by shape).")
@click.option("--min-score", type=finite(0, 1), default=None, help="Drop detections scoring less.")
@click.option("--lost-after", type=finite(min=0), default=1.0, show_default=True,
              help="Seconds of coasting without a detection before the target is lost.")
@click.option("--smooth", is_flag=True,
              help="Offline: smooth the track with past and future frames (RTS), removing the filter lag.")
@click.option("-o", "--output", default=None,
              help=f"Write the timeline here instead of {AOI_FILE} in the take ('-': stdout, take untouched).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Also draw the AOI over time (with the truth when the take has it) to this PNG.")
@click.option("--eval", "do_eval", is_flag=True, help="Compare with the take's ground-truth AOI; print errors.")
@click.option("--json", "as_json", is_flag=True, help="With --eval: print the figures as JSON.")
@jobs_option(1)
@overwrite_option
@common_options
def command(take: str, detector: str, marker_id: int | None, dictionary: str | None, template: str | None,
            features: str | None,
            model: str | None, class_name: str | None, names: str | None, input_size: int | None,
            layout: str | None, min_score: float | None,
            lost_after: float, smooth: bool, output: str | None, plot_path: str | None, do_eval: bool, as_json: bool,
            jobs: int, overwrite: bool) -> None:
    """Detect the target in TAKE's frames, track its bearing and write the AOI timeline.

    AOI in degrees from the array's main response axis, + = target left of
    the image centre.  Default output: aoi.csv in the take.
    """
    guard_outputs([take, template, model, names], [output, plot_path])
    opened = Take.open(take)
    given = {"marker_id": marker_id, "dictionary": dictionary, "template": template, "features": features, "model": model,
             "class_name": class_name, "names": names, "input_size": input_size, "layout": layout,
             "min_score": min_score}
    options: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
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
