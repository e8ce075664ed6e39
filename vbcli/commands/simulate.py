"""``vbeam simulate``: the paper's HRI testbed as a ROS bag with ground truth beside it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import click

from vbcli.bag.formats import BAG_FORMATS
from vbcli.commands.options import (
    choice_of,
    common_options,
    finite,
    guard_outputs,
    overwrite_option,
    progress,
)
from vbcli.errors import UsageError
from vbcli.sim.scene import CONDITIONS, PRESETS, Scene
from vbcli.sim.speech import SPLITS

if TYPE_CHECKING:
    from vbcli.sim.run import SimResult


def list_conditions() -> str:
    scene = Scene()
    lines = [f"{'condition':<8}  {'head':<6} {'noise':>5}  description"]
    for c in CONDITIONS.values():
        lines.append(f"{c.name:<8}  {c.head:<6} {c.noise_sources:>5}  {c.description}")
    lines.append("")
    lines.append(
        f"common: room {' x '.join(f'{v:g}' for v in scene.room_m)} m, RT60 {scene.rt60_s:g} s, "
        f"P1-P3 span {scene.span_m:.3f} m (head-fixed mean |AOI| 15.7 deg), vmax {scene.motion.vmax_m_s:g} m/s, "
        f"accel {scene.motion.accel_m_s2:g} m/s^2, target {scene.target_distance_m:g} m from P2, "
        f"SNR {scene.snr_db:g} dB, pause {scene.pause_s:g} s, camera {scene.fps:g} fps"
    )
    for p in PRESETS.values():
        lines.append(f"preset {p.name}: {p.description}")
    return "\n".join(lines)


@click.command("simulate")
@click.option("--condition", type=choice_of(CONDITIONS), help="Recording condition (see --list-conditions).")
@click.option("--utterances", type=click.IntRange(min=1), default=None, help="Number of utterances [default: 10].")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed: same seed, same bag.")
@click.option("-o", "--output", type=click.Path(dir_okay=True, path_type=Path), help="Output bag (ROS 1 file or ROS 2 folder).")
@click.option("--format", "fmt", type=click.Choice(BAG_FORMATS), default="ros1", show_default=True, help="Bag format.")
@click.option("--snr", type=finite(), default=None, help="Speech-to-noise ratio at the array in dB [default: 5].")
@click.option("--rt60", type=finite(min=0.15, max=1.2), default=None, help="Reverberation time (T30) in s [default: 0.5].")
@click.option("--fps", type=finite(min=1, max=60), default=None, help="Camera frame rate in Hz [default: 15].")
@click.option("--pause", type=finite(min=0), default=None, help="Pause between utterances in s [default: 5].")
@click.option("--speech", "speech_dir", type=click.Path(path_type=str), default=None,
              help="Your own corpus: a Kaldi data dir (wav.scp + text) or a LibriSpeech-style folder.")
@click.option("--split", type=click.Choice(SPLITS), default=None,
              help="Which of vbeam's sentences flite reads: test (every condition's, the default) or train "
              "(adaptation data only; never the same sentences as test).")
@click.option("--target", type=click.Choice(["sign", "aruco"]), default="sign", show_default=True,
              help="Target on the speech loudspeaker: the red STOP-like octagon or ArUco 4x4_50 id 0.")
@click.option("--preset", type=choice_of(PRESETS), default=None, help="A preset run (sample: the small CI/demo bag).")
@click.option("--list-conditions", is_flag=True, help="Print the conditions and presets with their parameters and exit.")
@click.option("--train", is_flag=True, help="Training material for vbeam adapt instead of a bag: a take OUTPUT/ of "
              "utterances in static scenes like the paper's EbT data (11 AOIs -150..150 deg x 1, 2, 3 m, 25 % "
              "noise-free, the rest with restaurant + robot noise at 10-20 dB; docs/scoring.md) "
              "[--utterances default: 600].")
@click.option("--images", type=click.Path(path_type=Path), default=None, metavar="DIR",
              help="Render the condition once into DIR (the speech, noise and robot images per channel, float; "
              "the frames; the trajectory) instead of a bag; mix bags at any SNR from it with --mix-from.")
@click.option("--mix-from", "mix_from", type=click.Path(path_type=Path), default=None, metavar="DIR",
              help="Mix the bag -o at --snr from the images DIR of --images: the same bytes as a direct "
              "vbeam simulate of the same options at that SNR.")
@overwrite_option
@common_options
def command(condition: str | None, utterances: int | None, seed: int, output: Path | None, fmt: str,
            snr: float | None, rt60: float | None, fps: float | None, pause: float | None, speech_dir: str | None,
            split: str | None, target: str, preset: str | None, list_conditions: bool, train: bool,
            images: Path | None, mix_from: Path | None, overwrite: bool) -> None:
    """Simulate the paper's testbed (PR2 + head Kinect, moving base, noise loudspeakers) as a ROS bag.

    Writes OUTPUT and, beside it, OUTPUT-stem.truth/ (segments, text, utt2spk,
    truth_aoi.csv, positions.csv, clean.wav, clean_early.wav, clean_direct.wav, scene.json).  Prints the mean |AOI|
    (degrees, + = target left of the array axis).

    flite reads the test split of vbeam's sentences (--split train: the training sentences, for
    adaptation data); scene.json's "sentences" names the split and the id of every sentence read.
    """
    from vbcli.sim.run import SimRequest, simulate
    from vbcli.take import truth_dir_for

    if list_conditions:
        click.echo(_listing())
        return
    if mix_from is not None:
        _mix(mix_from, snr, output, fmt, overwrite, {
            "--condition": condition, "--utterances": utterances, "--seed": seed or None, "--rt60": rt60,
            "--fps": fps, "--pause": pause, "--speech": speech_dir, "--split": split, "--preset": preset,
            "--train": train or None, "--images": images, "--target": None if target == "sign" else target})
        return
    if images is not None and (snr is not None or output is not None or train):
        raise UsageError("--images renders a condition for every SNR: --snr, -o and --train do not apply",
                             hint="mix a bag from it with: vbeam simulate --mix-from DIR --snr S -o BAG")
    if train:
        given = [name for name, value in (("--condition", condition), ("--preset", preset), ("--snr", snr),
                                          ("--fps", fps), ("--pause", pause), ("--split", split))
                 if value is not None]
        if given:
            raise UsageError(f"--train renders static scenes at 10-20 dB from the train sentences: "
                             f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply")
        if output is None:
            raise UsageError("missing -o/--output", hint="e.g. -o train (a take directory)")
        guard_outputs([speech_dir], [output])
        _train(utterances or 600, seed, output, rt60, speech_dir, overwrite)
        return
    scene = Scene()
    if preset:
        p = PRESETS[preset]
        scene = replace(scene, **p.overrides)  # type: ignore[arg-type]
        condition = condition or p.condition
        utterances = utterances or p.utterances
    if condition is None:
        raise UsageError("missing --condition", hint=f"use one of {', '.join(CONDITIONS)} or --preset sample")
    if output is None and images is None:
        raise UsageError("missing -o/--output", hint="e.g. -o run/NST-1.bag")
    guard_outputs([speech_dir], [images] if output is None else [output, truth_dir_for(output)])
    changes: dict[str, object] = {"target_marker": target}
    for key, value in (("snr_db", snr), ("rt60_s", rt60), ("fps", fps), ("pause_s", pause)):
        if value is not None:
            changes[key] = value
    scene = replace(scene, **changes)  # type: ignore[arg-type]
    req = SimRequest(condition=condition, utterances=utterances or 10, seed=seed, output=output or Path(images or ""),
                     fmt=fmt, overwrite=overwrite, scene=scene, speech_dir=speech_dir, split=split)
    if images is not None:
        from vbcli.sim.run import render_images

        render_images(req, images, progress=progress("simulate --images", "samples"))
        click.echo(f"wrote the images of {condition} ({req.utterances} utterances, seed {seed}) to {images}/; "
                   f"mix a bag with: vbeam simulate --mix-from {images} --snr S -o BAG")
        return
    _echo_result(simulate(req, progress=progress("simulate", "samples")))


def _mix(images: Path, snr: float | None, output: Path | None, fmt: str, overwrite: bool,
         fixed: dict[str, object]) -> None:
    """--mix-from: the bag at --snr from an images directory; the scene's options were fixed by --images."""
    from vbcli.sim.run import mix_images
    from vbcli.take import truth_dir_for

    given = [name for name, value in fixed.items() if value is not None]
    if given:
        raise UsageError(f"--mix-from mixes images made with their scene and seed: {', '.join(given)} "
                         f"{'does' if len(given) == 1 else 'do'} not apply",
                         hint="pass them to vbeam simulate --images instead")
    if snr is None or output is None:
        raise UsageError("--mix-from needs --snr and -o/--output", hint="e.g. --mix-from images/NST-1 --snr 5 -o NST-1.bag")
    guard_outputs([images], [output, truth_dir_for(output)])
    _echo_result(mix_images(images, snr, output, fmt, overwrite))


def _echo_result(result: SimResult) -> None:
    click.echo(f"wrote {result.bag} ({result.duration_s:.1f} s audio, {result.utterances} utterances, "
               f"{result.frames} frames) and {result.truth_dir}/")
    click.echo(f"mean |AOI| {result.mean_abs_aoi_deg:.2f} deg over the run, "
               f"{result.mean_abs_aoi_speech_deg:.2f} deg during speech "
               f"(head fixed would give {result.head_fixed_mean_abs_aoi_deg:.2f} deg; AOI + = target left of the MRA)")
    click.echo(f"SNR {result.snr_db:.2f} dB at the reference microphone over speech; "
               f"simulated {result.duration_s / result.timings_s['total']:.2f}x real time")


def _train(utterances: int, seed: int, output: Path, rt60: float | None, speech_dir: str | None,
           overwrite: bool) -> None:
    from vbcli.sim.train import TrainRequest, render_training

    scene = Scene() if rt60 is None else replace(Scene(), rt60_s=rt60)
    req = TrainRequest(utterances=utterances, seed=seed, output=output, overwrite=overwrite, scene=scene,
                       speech_dir=speech_dir)
    result = render_training(req, progress=progress("simulate --train", "utterances"))
    click.echo(f"wrote the training take {result.take}/ ({result.utterances} utterances, {result.clean} noise-free; "
               f"{result.speech_s / 60:.1f} min of speech in {result.duration_s / 60:.1f} min of audio)")
    click.echo(f"rendered in {result.timings_s['total']:.1f} s; adapt with: vbeam adapt {result.take} -o MODEL_DIR")


def _listing() -> str:
    return list_conditions()
