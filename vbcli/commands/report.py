"""``vbeam report``: methods x conditions from many score files, as Markdown, CSV and a bar chart."""

from __future__ import annotations

import click

from vbcli.commands._scoring import bootstrap_options, parse_pairs, run_report
from vbcli.commands.options import common_options, overwrite_option


@click.command("report")
@click.argument("inputs", nargs=-1, required=True, metavar="SCORE.json|TAKE...")
@click.option("--baseline", default="beamformit", show_default=True,
              help="Method the others are compared with, in each condition.")
@click.option("--pair", "pairs", multiple=True, metavar="BASELINE:SYSTEM", callback=parse_pairs,
              help="A method pair of the pooled tests (repeatable). Default: the paper's pairs that were "
              "scored (beamformit:ds-aoi, beamformit:beamformit-aoi, ds-aoi:mvdr-aoi).")
@click.option("-o", "--output", metavar="DIR", help="Write report.md, report.csv, wer.png and pooled.csv here.")
@bootstrap_options
@overwrite_option
@common_options
def command(inputs: tuple[str, ...], baseline: str, pairs: tuple[tuple[str, str], ...], output: str | None,
            resamples: int, seed: int, overwrite: bool) -> None:
    """Methods x conditions: WER %, 95 % CI, change against --baseline, significance.

    Each score file (or every scores/*.json of each TAKE) is one cell: the
    condition is the take's name (or the score's --condition), the method its
    system name.  Markdown goes to stdout; with -o DIR also CSV and a bar
    chart in the style of the paper's Fig. 5.
    """
    run_report(inputs, baseline, output, resamples, seed, overwrite, pairs)
