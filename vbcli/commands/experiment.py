"""``vbeam experiment``: the small summaries ``make demo`` and ``make reproduce`` are built from.

Each subcommand reads what the pipeline wrote and writes one table or chart
(library: ``vbcli/experiment.py``; how they fit together: docs/reproduce.md).
"""

from __future__ import annotations

from pathlib import Path

import click

from vbcli.commands.options import (
    VbeamCommandGroup,
    common_options,
    finite,
    guard_outputs,
    overwrite_option,
    status,
    verbosity_options,
)
from vbcli.errors import UsageError
from vbcli.fsio import atomic_path, check_writable, write_text

EVAL_COLUMNS = ("condition", "snr_db", "beam", "reference", "si_sdr_db", "pesq_mos", "stoi", "lag_samples")


def _emit(text: str, output: str | None, overwrite: bool) -> None:
    if output is None or output == "-":
        click.echo(text, nl=False)
    else:
        write_text(output, text, overwrite=overwrite)


output_option = click.option("-o", "--output", metavar="FILE|-", help="Write here ('-' or none: stdout).")


@click.group("experiment", cls=VbeamCommandGroup)
@verbosity_options
def command() -> None:
    """Summaries of a reproduction run: tracking, signal quality, WER against SNR, the paper.

    Used by `make demo` and `make reproduce` (docs/reproduce.md).  Angles in
    degrees, AOI + = target left of the array's main response axis.
    """


@command.command("methods")
@common_options
def methods() -> None:
    """Print the beamforming methods of the registry, space-separated (for the Makefile)."""
    from vbcli.dsp.beamformers import BEAMFORMERS

    click.echo(" ".join(BEAMFORMERS))


@command.command("aoi")
@click.argument("takes", nargs=-1, required=True, type=click.Path(file_okay=False))
@output_option
@overwrite_option
@common_options
def aoi(takes: tuple[str, ...], output: str | None, overwrite: bool) -> None:
    """Mean |AOI| (truth and tracked) and the tracking error against truth, one CSV row per TAKE."""
    from vbcli import experiment as ex
    from vbcli.take import Take

    guard_outputs(takes, [output])
    rows = [ex.tracking_summary(Take.open(t)) for t in takes]
    _emit(ex.tracking_csv(rows), output, overwrite)


@command.command("eval")
@click.argument("takes", nargs=-1, required=True, type=click.Path(file_okay=False))
@output_option
@overwrite_option
@common_options
def evaluate(takes: tuple[str, ...], output: str | None, overwrite: bool) -> None:
    """SI-SDR (dB), PESQ (MOS-LQO) and STOI of every beam of each TAKE against each default reference
    (direct-path and early speech images), as CSV (vbeam beamform --eval)."""
    from vbcli import experiment as ex
    from vbcli.dsp.pipeline import evaluate_take
    from vbcli.take import Take

    guard_outputs(takes, [output])
    rows = []
    for t in takes:
        snr = ex.take_snr_db(Take.open(t))
        for r in evaluate_take(t):
            rows.append({"condition": Path(r.take).name, "snr_db": snr, "beam": r.beam, "reference": r.reference,
                         "si_sdr_db": r.scores.si_sdr_db, "pesq_mos": r.scores.pesq_mos,
                         "stoi": r.scores.stoi, "lag_samples": r.scores.lag_samples})
    _emit(ex.rows_to_csv(rows, EVAL_COLUMNS), output, overwrite)


@command.command("curves")
@click.argument("reports", nargs=-1, required=True, metavar="SNR=REPORT.csv...")
@click.option("--baseline", default="beamformit", show_default=True, help="The reports' baseline (for the title).")
@click.option("-o", "--output", metavar="DIR", required=True,
              help="Write wer_vs_snr.csv and wer_vs_snr.png here.")
@overwrite_option
@common_options
def curves(reports: tuple[str, ...], baseline: str, output: str, overwrite: bool) -> None:
    """WER against SNR from one vbeam report CSV per SNR (dB): a CSV and a chart per condition."""
    from vbcli import experiment as ex

    pairs: dict[float, str] = {}
    for item in reports:
        snr, sep, path = item.partition("=")
        try:
            pairs[finite().convert(snr, None, None)] = path
        except click.BadParameter:
            sep = ""
        if not sep or not path:
            raise UsageError(f"{item}: expected SNR=REPORT.csv with a finite SNR in dB, "
                             "e.g. 5=results/snr5/report/report.csv")
    out = Path(output)
    csv_path, png_path = out / "wer_vs_snr.csv", out / "wer_vs_snr.png"
    guard_outputs(pairs.values(), [csv_path, png_path])
    points = ex.wer_curves(pairs)
    for p in (csv_path, png_path):
        check_writable(p, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(png_path, overwrite=overwrite) as tmp:
        ex.plot_wer_curves(points, tmp, f"WER against SNR (95 % bootstrap CI; baseline {baseline})")
    write_text(csv_path, ex.curves_csv(points), overwrite=overwrite)
    status(f"wrote {csv_path} and {png_path}")


@command.command("concat")
@click.argument("tables", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True))
@output_option
@overwrite_option
@common_options
def concat(tables: tuple[str, ...], output: str | None, overwrite: bool) -> None:
    """Concatenate CSV tables with the same header (one header kept)."""
    from vbcli import experiment as ex

    guard_outputs(tables, [output])
    _emit(ex.concat_csv(tables), output, overwrite)


@command.command("voices")
@click.argument("scores", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True), metavar="SCORE.json...")
@click.option("-o", "--output", metavar="FILE", help="Also write the table as CSV here.")
@overwrite_option
@common_options
def voices(scores: tuple[str, ...], output: str | None, overwrite: bool) -> None:
    """WER per speaker and system, pooled over the score files: Markdown on stdout (percent)."""
    from vbcli import experiment as ex

    guard_outputs(scores, [output])
    rows = ex.speaker_rows(scores)
    if output is not None:
        write_text(output, ex.rows_to_csv(rows, ex.SPEAKER_COLUMNS), overwrite=overwrite)
    click.echo(ex.speaker_markdown(rows), nl=False)


@command.command("table")
@click.argument("table", type=click.Path(dir_okay=False, exists=True))
@common_options
def table(table: str) -> None:
    """Print a CSV table as Markdown."""
    from vbcli import experiment as ex

    click.echo(ex.markdown_table(ex.read_csv_rows(table)), nl=False)


@command.command("summary")
@click.argument("reports", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True),
                metavar="REPORT.csv...")
@click.option("--curves", type=click.Path(dir_okay=False, exists=True), help="wer_vs_snr.csv (experiment curves).")
@click.option("--eval", "eval_csv", type=click.Path(dir_okay=False, exists=True), help="Signal-quality CSV (experiment eval).")
@click.option("--tracking", type=click.Path(dir_okay=False, exists=True), help="Tracking CSV (experiment aoi).")
@click.option("--pooled", type=click.Path(dir_okay=False, exists=True),
              help="pooled.csv of a vbeam report over every take of the run (the verdicts).")
@click.option("--baseline", default="beamformit", show_default=True, help="The reports' baseline.")
@output_option
@overwrite_option
@common_options
def summary(reports: tuple[str, ...], curves: str | None, eval_csv: str | None, tracking: str | None,
            pooled: str | None, baseline: str, output: str | None, overwrite: bool) -> None:
    """One Markdown page: the pooled verdicts (--pooled), WER tables (labelled by their directory, e.g.
    snr5) with their pooled tests, the paper side by side, mean |AOI| and tracking error, signal
    quality."""
    from vbcli import experiment as ex

    guard_outputs([*reports, *(Path(r).with_suffix(".md") for r in reports), curves, eval_csv, tracking, pooled],
                  [output])
    labelled = {_label(r): r for r in reports}
    _emit(ex.summary_markdown(labelled, curves, eval_csv, tracking, baseline, pooled), output, overwrite)


def _label(report_csv: str) -> str:
    """``results/snr5/report/report.csv`` -> ``SNR 5 dB``; other directories by name."""
    parent = Path(report_csv).resolve().parent
    name = parent.parent.name if parent.name == "report" else parent.name
    return f"SNR {name[3:]} dB" if name.startswith("snr") else name


@command.command("plot-aoi")
@click.argument("take", type=click.Path(file_okay=False))
@click.option("-o", "--output", metavar="FILE.png", required=True, help="The PNG to write.")
@overwrite_option
@common_options
def plot_aoi(take: str, output: str, overwrite: bool) -> None:
    """Draw TAKE's AOI timeline (aoi.csv) over time, with the truth when the take has it (as track --plot)."""
    from vbcli.take import Take
    from vbcli.vision.pipeline import has_truth, truth_at
    from vbcli.vision.plot import plot_timeline

    guard_outputs([take], [output])
    opened = Take.open(take)
    cols = opened.read_table(opened.require("aoi", "the take has no AOI timeline; run vbeam track TAKE first"))
    truth = truth_at(opened, cols["stamp_ns"])[:2] if has_truth(opened) else None
    plot_timeline(output, cols, truth, title=f"{Path(take).name}: AOI (deg, + = left of the MRA)", overwrite=overwrite)
