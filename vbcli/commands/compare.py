"""``vbeam compare A.json B.json ...``: is B better than the baseline A, and is it real?"""

from __future__ import annotations

import json

import click

from vbcli.asr.compare import compare_all, comparisons_json, format_comparisons
from vbcli.commands._scoring import bootstrap_options, collect_scores
from vbcli.commands.options import common_options, guard_outputs, overwrite_option
from vbcli.errors import UsageError
from vbcli.fsio import write_text


def run(inputs: tuple[str, ...], output: str | None, resamples: int, seed: int, overwrite: bool) -> None:
    guard_outputs(inputs, [output])
    scores = collect_scores(inputs)
    if len(scores) < 2:
        found = f"only {scores[0].path} (system {scores[0].system})" if scores else "none"
        raise UsageError(f"compare needs a baseline and at least one system to compare with it; found {found}",
                         hint="give two or more score files (or takes with scores/*.json): BASELINE.json SYSTEM.json...")
    comps = compare_all(scores, resamples, seed)
    if output is not None:
        write_text(output, json.dumps(comparisons_json(comps), indent=2) + "\n", overwrite=overwrite)
    if output != "-":
        click.echo(format_comparisons(comps), nl=False)


@click.command("compare")
@click.argument("scores", nargs=-1, required=True, metavar="BASELINE.json SYSTEM.json...")
@click.option("-o", "--output", metavar="FILE|-", help="Also write the comparison as JSON ('-': stdout).")
@bootstrap_options
@overwrite_option
@common_options
def command(scores: tuple[str, ...], output: str | None, resamples: int, seed: int, overwrite: bool) -> None:
    """Compare systems scored on the same utterances against the first (the baseline).

    The first score is the baseline; at least one more is needed.  Per system: relative WER change (%, negative = better), the paired-bootstrap
    probability that it beats the baseline (Bisani & Ney 2004, as Kaldi's
    compute-wer-bootci) with the 95 % interval of the WER difference
    (percentage points), and two matched-pairs tests with two-sided p-values:
    MAPSSWE (utterances as segments, as sclite) and a sign test on
    per-utterance errors.
    """
    run(scores, output, resamples, seed, overwrite)
