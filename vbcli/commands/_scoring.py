"""What ``score``, ``compare`` and ``report`` share: the bootstrap options, and comparing or reporting
score files (``score --compare`` and ``score --report`` do what ``vbeam compare`` and ``vbeam report``
do).  The work is the library's (``vbcli.asr.pipeline``); this is its command-line side.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from vbcli.commands.options import guard_outputs, status
from vbcli.fsio import STDIO, write_text

F = TypeVar("F", bound=Callable[..., Any])


def bootstrap_options(func: F) -> F:
    """``--bootstrap N`` resamples and ``--seed``, shared by score, compare and report."""
    func = click.option("--seed", type=int, default=0, show_default=True, help="Seed of the bootstrap.")(func)
    return click.option("--bootstrap", "resamples", type=click.IntRange(min=100), default=1000,
                        show_default=True, help="Bootstrap resamples.")(func)


def parse_pairs(ctx: click.Context, param: click.Parameter, values: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    """``--pair A:B`` values as (A, B) tuples."""
    out = []
    for value in values:
        a, sep, b = value.partition(":")
        if not sep or not a or not b or ":" in b:
            raise click.BadParameter(f"{value!r} is not BASELINE:SYSTEM (two system names and one colon)",
                                     ctx=ctx, param=param)
        out.append((a, b))
    return tuple(out)


def run_compare(inputs: tuple[str, ...], output: str | None, resamples: int, seed: int, overwrite: bool) -> None:
    """Compare the score files (or takes) ``inputs`` with the first; the table on stdout, the JSON to
    ``output`` ('-': stdout instead of the table)."""
    from vbcli.asr.compare import comparisons_json, format_comparisons
    from vbcli.asr.pipeline import compare_scores

    guard_outputs(inputs, [output])
    comps = compare_scores(inputs, resamples, seed)
    if output is not None:
        write_text(output, json.dumps(comparisons_json(comps), indent=2) + "\n", overwrite=overwrite)
    if output != STDIO:
        click.echo(format_comparisons(comps), nl=False)


def run_report(inputs: tuple[str, ...], baseline: str, output: str | None, resamples: int, seed: int,
               overwrite: bool, pairs: tuple[tuple[str, str], ...] = ()) -> None:
    """The report of the score files (or takes) ``inputs`` as Markdown on stdout; with ``output`` (a
    directory) also report.md, report.csv, wer.png and pooled.csv there."""
    from vbcli.asr.pipeline import report_scores
    from vbcli.asr.report import REPORT_FILES, report_markdown, write_report

    guard_outputs(inputs, [] if output in (None, STDIO) else [Path(output) / name for name in REPORT_FILES])
    rep = report_scores(inputs, baseline, resamples, seed, pairs or None)
    if output is not None and output != STDIO:
        written = write_report(rep, output, overwrite)
        click.echo(report_markdown(rep), nl=False)
        status(f"\nwrote {', '.join(str(p) for p in written)}")
        return
    click.echo(report_markdown(rep), nl=False)
