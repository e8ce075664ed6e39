"""``vbeam report``: methods x conditions from many score files, as Markdown, CSV and a bar chart."""

from __future__ import annotations

from pathlib import Path

import click

from vbcli.asr.report import build_report, plot_report, report_csv, report_markdown
from vbcli.commands._scoring import bootstrap_options, collect_scores
from vbcli.commands.options import common_options, guard_outputs, overwrite_option, status
from vbcli.fsio import STDIO, atomic_path, check_writable, write_text

FILES = ("report.md", "report.csv", "wer.png")


def run(inputs: tuple[str, ...], baseline: str, output: str | None, resamples: int, seed: int,
        overwrite: bool) -> None:
    if not inputs:
        raise click.UsageError("give score JSON files or takes")
    guard_outputs(inputs, [] if output in (None, STDIO) else [Path(output) / name for name in FILES])
    rep = build_report(collect_scores(inputs), baseline, resamples, seed)
    md = report_markdown(rep)
    if output is None or output == STDIO:
        click.echo(md, nl=False)
        return
    out = Path(output)
    for name in FILES:
        check_writable(out / name, overwrite)
    write_text(out / FILES[0], md, overwrite=overwrite)
    write_text(out / FILES[1], report_csv(rep), overwrite=overwrite)
    with atomic_path(out / FILES[2], overwrite=overwrite) as tmp:
        plot_report(rep, tmp)
    click.echo(md, nl=False)
    status(f"\nwrote {', '.join(str(out / n) for n in FILES)}")


@click.command("report")
@click.argument("inputs", nargs=-1, required=True, metavar="SCORE.json|TAKE...")
@click.option("--baseline", default="beamformit", show_default=True,
              help="Method the others are compared with, in each condition.")
@click.option("-o", "--output", metavar="DIR", help="Write report.md, report.csv and wer.png here.")
@bootstrap_options
@overwrite_option
@common_options
def command(inputs: tuple[str, ...], baseline: str, output: str | None, resamples: int, seed: int,
            overwrite: bool) -> None:
    """Methods x conditions: WER %, 95 % CI, change against --baseline, significance.

    Each score file (or every scores/*.json of each TAKE) is one cell: the
    condition is the take's name (or the score's --condition), the method its
    system name.  Markdown goes to stdout; with -o DIR also CSV and a bar
    chart in the style of the paper's Fig. 5.
    """
    run(inputs, baseline, output, resamples, seed, overwrite)
