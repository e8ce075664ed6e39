"""``vbeam adapt``: adapt the PocketSphinx acoustic model to training takes (MAP or MLLR, SphinxTrain)."""

from __future__ import annotations

from pathlib import Path

import click

from vbcli.asr.models import METHODS
from vbcli.commands.options import (
    common_options,
    finite,
    guard_outputs,
    jobs_option,
    overwrite_option,
    progress,
    resolve_jobs,
)
from vbcli.errors import UsageError
from vbcli.progress import StderrProgress


class _StageBars:
    """One stderr progress line per stage."""

    def __init__(self) -> None:
        self.stage: str | None = None
        self.bar: StderrProgress | None = None

    def __call__(self, stage: str, done: float, total: float) -> None:
        if stage != self.stage:
            self.close()
            self.stage, self.bar = stage, progress(f"adapt: {stage}", "utterances")
        assert self.bar is not None
        self.bar(done, total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.stage, self.bar = None, None


@click.command("adapt")
@click.argument("takes", nargs=-1, metavar="TRAIN_TAKE...")
@click.option("-o", "--output", type=click.Path(path_type=Path), help="The adapted model directory MODEL_DIR.")
@click.option("--method", type=click.Choice(METHODS), default="map", show_default=True,
              help="map: MAP re-estimation of means, variances, mixture weights and transitions; "
              "mllr: one global MLLR transform of the means.")
@click.option("--channel", type=click.IntRange(min=1), default=1, show_default=True,
              help="Channel (1-based) of the takes' audio.wav to train on.")
@click.option("--collar", type=finite(min=0), default=0.2, show_default=True,
              help="Seconds of audio kept before and after each segment.")
@click.option("--exclude-speaker", "exclude", multiple=True, metavar="SPK",
              help="Leave out this speaker's utterances (repeatable; e.g. a flite voice, for leave-one-voice-out).")
@click.option("--hmm", type=click.Path(path_type=Path), help="Base model directory [default: the bundled en-us].")
@click.option("--dict", "dictionary", type=click.Path(path_type=Path),
              help="Pronunciation dictionary [default: the bundled CMUdict].")
@click.option("--tau", type=finite(min=0, min_open=True), default=None,
              help="MAP: a fixed prior weight instead of map_adapt's Bayesian mean update.")
@overwrite_option
@jobs_option(1)
@common_options
def command(takes: tuple[str, ...], output: Path | None, method: str, channel: int, collar: float,
            exclude: tuple[str, ...], hmm: Path | None, dictionary: Path | None, tau: float | None,
            overwrite: bool, jobs: int) -> None:
    """Adapt PocketSphinx's acoustic model to TRAIN_TAKEs (e.g. from vbeam simulate --train).

    \b
    vbeam simulate --train --utterances 600 --seed 1 -o train          # EbT-like training take
    vbeam adapt train -o model-map                                      # MAP (default)
    vbeam adapt train -o model-mllr --method mllr
    vbeam adapt train -o model-no-slt --exclude-speaker slt             # leave one voice out
    vbeam score TAKE --beam beamformit --hmm model-map                  # decode with it

    Trains on one channel (--channel, default 1) of each take's audio, cut by
    its refs/segments, so that every beamformer is decoded with the same model.
    Needs SphinxTrain and sphinx_fe (Debian: sphinxtrain, sphinxbase-utils,
    pocketsphinx; `make install` as root installs them).  MODEL_DIR receives a
    complete PocketSphinx model and manifest.json (what it was trained on, the
    tools, the hashes); its work/ keeps every stage's outputs with a stamp, so
    an interrupted run resumes where it stopped (rerun the same command).
    A finished MODEL_DIR is replaced only with --overwrite.  Progress and stage
    messages (-v) go to stderr; the summary (CPU seconds, minutes of audio) to stdout.
    """
    from vbcli.asr.adapt import AdaptRequest, adapt

    if not takes:
        raise UsageError("give one or more training takes", hint="make one with: vbeam simulate --train -o train")
    if output is None:
        raise UsageError("missing -o/--output MODEL_DIR")
    guard_outputs([*takes, hmm, dictionary], [output])
    req = AdaptRequest(takes=tuple(Path(t) for t in takes), output=output, method=method, channel=channel,
                       collar_s=collar, exclude_speakers=tuple(exclude), hmm=hmm, dictionary=dictionary, tau=tau,
                       jobs=resolve_jobs(jobs), overwrite=overwrite)
    bars = _StageBars()
    try:
        result = adapt(req, progress=bars)
    finally:
        bars.close()
    minutes = result.audio_s / 60.0
    click.echo(f"wrote {result.output}/ ({result.method}): {result.utterances} utterances, "
               f"{minutes:.1f} min of audio" + (f", {result.dropped} dropped" if result.dropped else ""))
    per_min = f", {result.adaptation_cpu_s / minutes:.1f} s per minute of audio" if minutes > 0 else ""
    reused = f"; stages reused from an earlier run (CPU as stamped then): {', '.join(result.reused)}" \
        if result.reused else ""
    click.echo(f"CPU {result.adaptation_cpu_s:.1f} s for features, statistics and re-estimation{per_min}{reused}")
    click.echo(f"decode with: vbeam score TAKE --beam NAME --hmm {result.output}")
