"""``vbeam batch``: many bags, or the whole reproduction, as a Dask task graph (docs/cluster.md)."""

from __future__ import annotations

import os
from typing import Any

import click

from vbcli.batch.graph import RECOGNISERS, REPRODUCE_DEFAULTS
from vbcli.commands.options import (
    VbeamClickException,
    common_options,
    cores,
    finite,
    overwrite_option,
    progress,
    status,
)

TRAIN_UTTS = REPRODUCE_DEFAULTS["train_utts"]


@click.command("batch")
@click.argument("bags", nargs=-1, type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, metavar="DIR",
              help="Results folder (on a filesystem every worker sees, at the same path).")
@click.option("--refs", "refs", multiple=True, metavar="PATH",
              help="References of each bag (a Kaldi dir or an STM file), once per bag in the bags' order.")
@click.option("--truth", "truths", multiple=True, metavar="DIR",
              help="Ground truth of each bag (for the tracking error), once per bag, or never.")
@click.option("--method", "methods", multiple=True, metavar="NAME",
              help="A beam: a beamforming method, or METHOD+pf for it with the post-filter (repeat; default: "
                   "every method, or the Makefile's REPRO_METHODS with --reproduce).")
@click.option("--baseline", default="beamformit", show_default=True, help="Method the report compares with.")
@click.option("--reproduce", is_flag=True,
              help="Run the graph of `make reproduce` (simulate first) instead of BAGS.")
@click.option("--utterances", type=click.IntRange(min=1), default=None,
              help="Utterances per simulated bag (--reproduce; default: the Makefile's UTTS, 60).")
@click.option("--snr", "snrs", multiple=True, type=finite(), metavar="DB",
              help="SNR of the simulation in dB (--reproduce; repeat; default: 5 10 15 20).")
@click.option("--condition", "conditions", multiple=True, metavar="NAME",
              help="A recording condition (--reproduce; repeat; default: NST-1 NST-2 VbST-1 VbST-2).")
@click.option("--seed", type=int, default=None, help="Simulation seed (--reproduce; default: 1).")
@click.option("--score-jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Decoding processes inside each score step (-j of vbeam score).")
@click.option("--recogniser", type=click.Choice(RECOGNISERS), default="adapted", show_default=True,
              help="What every beam is scored with (the Makefile's RECOGNISER): adapted (the bundled model "
                   "MAP-adapted to a simulated training take, with the task LM), tasklm (the task LM only) "
                   "or bundled (pocketsphinx's own); the model is made once, into OUT/model/.")
@click.option("--train-utterances", type=click.IntRange(min=1), default=TRAIN_UTTS, show_default=True,
              help="Utterances of the training take (--recogniser adapted; TRAIN_UTTS).")
@click.option("--train-seed", type=int, default=None,
              help="Seed of the training take (TRAIN_SEED; default: --seed, or 1 without --reproduce).")
@click.option("--adapt-jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes of the adapt step (--jobs of vbeam adapt; ADAPT_JOBS).")
@click.option("--scheduler", envvar="DASK_SCHEDULER_ADDRESS", metavar="ADDRESS",
              help="A running Dask scheduler (tcp://host:8786; or DASK_SCHEDULER_ADDRESS); default: a "
                   "local cluster.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes of the local cluster (default: the cores).")
@click.option("--dry-run", is_flag=True, help="Print the steps' command lines in order; run nothing.")
@overwrite_option
@common_options
def command(bags: tuple[str, ...], output: str, refs: tuple[str, ...], truths: tuple[str, ...],
            methods: tuple[str, ...], baseline: str, reproduce: bool, utterances: int | None,
            snrs: tuple[float, ...], conditions: tuple[str, ...], seed: int | None, score_jobs: int,
            recogniser: str, train_utterances: int, train_seed: int | None, adapt_jobs: int,
            scheduler: str | None, workers: int | None, dry_run: bool, overwrite: bool) -> None:
    """Run the per-bag pipeline (or the reproduction) as a Dask task graph.

    \b
    BAGS: extract -> track -> every --method -> score and the tracking
    row, per bag, then one report, OUT/tracking.csv and OUT/summary.md
    (OUT/<bag name>/, OUT/report/; with --truth also the tracking error):
    the graph of `make reproduce BAGS=... RESULTS=OUT`.  --reproduce: the
    graph of `make reproduce`, the same commands and files (the images of
    each condition, each SNR mixed from them -> extract -> ... -> the
    reports, the pooled report, OUT/summary.md).  Either way the
    recogniser (--recogniser) is made once, into OUT/model/, before the
    first score.
    One task per step and take, on a local cluster (--workers) or on a
    running scheduler (--scheduler).  A rerun skips every step whose stamp
    and files (sha256) and take manifest say it is up to date; a step that
    fails is reported with its take and error, the others go on; exit 1
    at the end if any failed.
    """
    from vbcli.batch.graph import archive, reproduction
    from vbcli.batch.steps import STATE, vbeam_command
    from vbcli.errors import OutputExistsError, UsageError

    d = REPRODUCE_DEFAULTS
    _check_methods(methods)
    model: dict[str, Any] = {"recogniser": recogniser, "train_utts": train_utterances, "adapt_jobs": adapt_jobs,
             "score_jobs": score_jobs}
    if reproduce:
        if bags or refs or truths:
            raise UsageError("--reproduce simulates its bags: give no BAGS, --refs or --truth with it")
        _check_conditions(conditions)
        steps = reproduction(output, utts=utterances or d["utts"], snrs=snrs or d["snrs"],
                             conditions=conditions or d["conditions"], methods=methods or d["methods"],
                             seed=d["seed"] if seed is None else seed, baseline=baseline, train_seed=train_seed,
                             **model)
    else:
        if not bags:
            raise UsageError("no bags given", hint="give BAGS (with --refs) or --reproduce")
        if utterances or snrs or conditions or seed is not None:
            raise UsageError("--utterances, --snr, --condition and --seed are for --reproduce")
        steps = archive(bags, refs, output, methods=methods or _all_methods(), baseline=baseline,
                        truths=truths, train_seed=d["seed"] if train_seed is None else train_seed, **model)
    if scheduler and workers:
        raise UsageError("--workers sizes a local cluster: give --scheduler or --workers, not both",
                         hint="start as many `dask worker` processes as you want on the cluster instead")
    if dry_run:
        for step in steps:
            click.echo(step.shell(vbeam_command()))
        return
    if (os.path.isdir(output) and os.listdir(output) and not os.path.isdir(os.path.join(output, STATE))
            and not overwrite):
        raise OutputExistsError(output)
    _run(steps, output, scheduler, workers or cores())


def _check_conditions(conditions: tuple[str, ...]) -> None:
    from vbcli.errors import UsageError
    from vbcli.sim.scene import CONDITIONS

    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise UsageError(f"unknown condition {unknown[0]!r}", hint=f"use one of {', '.join(CONDITIONS)}")


def _check_methods(methods: tuple[str, ...]) -> None:
    from vbcli.batch.graph import POSTFILTER
    from vbcli.dsp.beamformers import BEAMFORMERS
    from vbcli.errors import UsageError

    unknown = [m for m in methods if m.removesuffix(POSTFILTER) not in BEAMFORMERS]
    if unknown:
        raise UsageError(f"unknown method {unknown[0]!r}",
                         hint=f"use one of {', '.join(BEAMFORMERS)}, or METHOD{POSTFILTER} for one with the post-filter")


def _all_methods() -> tuple[str, ...]:
    from vbcli.dsp.beamformers import BEAMFORMERS

    return tuple(BEAMFORMERS)


def _run(steps: Any, output: str, scheduler: str | None, workers: int) -> None:
    from vbcli.batch.cluster import connect, dashboard_link, run_graph

    def shown(outcome: Any, step: Any) -> None:
        if outcome.status == "failed":
            where = f" (take {step.take})" if step.take else ""
            click.echo(f"failed: {step.label}{where}: {outcome.error}", err=True)
        elif outcome.stdout:
            click.echo(outcome.stdout, nl=False)

    where = scheduler or f"a local cluster of {workers} worker(s)"
    status(f"batch: {len(steps)} steps on {where}")
    with connect(scheduler, workers) as client:
        link = dashboard_link(client)
        if link:
            status(f"dashboard: {link}")
        with progress("batch", "steps") as bar:
            report = run_graph(steps, output, client, bar, on_outcome=shown)
    status(f"batch: {report.count('ran')} ran, {report.count('up-to-date')} up to date, "
           f"{report.count('failed')} failed, {report.count('skipped')} not run after a failure "
           f"({report.workers} worker(s))")
    failures = report.failures
    if failures:
        listed = "\n".join(f"  {o.key.replace(':', ' ')}: {o.error.splitlines()[0] if o.error else ''}"
                           for o in failures)
        raise VbeamClickException(f"{len(failures)} step(s) failed:\n{listed}")
