"""Methods x conditions: WER, change against a baseline, CI, significance; Markdown, CSV, PNG.

Each score file is one cell: its ``condition`` (the take's name, e.g.
``NST-1``) and its ``system`` (the beamforming method, e.g. ``ds-aoi``).
In every condition each method is compared with the baseline method of
the same condition (``vbcli.asr.compare``).  The bar chart follows the
paper's Fig. 5: conditions on the x axis, one bar per method, WER in %;
methods and conditions keep the order and colours of every vbeam chart
(``vbcli.charts``).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from vbcli.asr.compare import compare_pair
from vbcli.asr.evaluate import ScoreFile
from vbcli.asr.pooled import (
    METHOD_PAIRS,
    POOLED_COLUMNS,
    PooledTest,
    cell_label,
    pooled_markdown,
    pooled_rows,
    pooled_tests,
)
from vbcli.asr.pooledtable import SIGNIFICANCE
from vbcli.charts import method_colours, order_conditions, order_methods
from vbcli.errors import ScoreError, UsageError
from vbcli.fsio import atomic_path, check_writable, write_text
from vbcli.take import SCORES_DIR


@dataclass(frozen=True)
class Cell:
    condition: str
    method: str
    wer_percent: float
    ci_low: float
    ci_high: float
    utterances: int
    words: int
    reliable: bool
    rel_change_percent: float | None = None  # against the baseline of this condition
    prob_better: float | None = None  # paired bootstrap P(method better than baseline)
    p_mapsswe: float | None = None
    p_sign: float | None = None

    @property
    def significant(self) -> bool:
        return self.p_mapsswe is not None and self.p_mapsswe < SIGNIFICANCE


@dataclass(frozen=True)
class Report:
    baseline: str
    conditions: tuple[str, ...]
    methods: tuple[str, ...]
    cells: dict[tuple[str, str], Cell]
    pooled: tuple[PooledTest, ...] = ()  # over every cell, stratified by cell (vbcli.asr.pooled)


def _group(f: ScoreFile) -> str:
    """The directory a score's take is in (``results/snr5/NST-1/scores/ds.json`` -> ``snr5``)."""
    path = Path(f.path)
    return (path.parent.parent.parent if path.parent.name == SCORES_DIR else path.parent).name


def build_report(files: Sequence[ScoreFile], baseline: str = "beamformit", resamples: int = 1000,
                 seed: int = 0, pairs: Sequence[tuple[str, str]] | None = None) -> Report:
    """Group scores by (condition, method) and compare each method with the baseline.

    Conditions and methods keep the order in which they first appear (the
    baseline method first), so the caller orders the table and the chart.
    Scores of the same condition and method from takes in different directories (e.g. one run's
    snr5/NST-1 and snr20/NST-1) are cells of their own, their condition qualified by the directory
    (``snr5/NST-1``).  The pooled tests (``vbcli.asr.pooled``) run over every cell: of the method
    pairs ``pairs`` (A, B), each system of which must be scored, or by default of the paper's pairs
    that were scored (``METHOD_PAIRS``).
    """
    if not files:
        raise ScoreError("no score files to report on")
    keys = [(f.condition or "-", f.system) for f in files]
    qualify = len(set(keys)) < len(keys)
    by_key: dict[tuple[str, str], ScoreFile] = {}
    cells3: dict[tuple[str, str, str], ScoreFile] = {}
    for f, (cond, method) in zip(files, keys, strict=True):
        group = _group(f) if qualify else ""
        key = (cell_label(group, cond), method)
        if key in by_key:
            where = f" in {group}/" if group else ""
            raise ScoreError(f"two scores for condition {cond!r} and method {method!r}{where}: "
                             f"{by_key[key].path} and {f.path}")
        by_key[key] = f
        cells3[(group, cond, method)] = f
    conditions = tuple(dict.fromkeys(c for c, _ in by_key))  # in the order given
    systems = list(dict.fromkeys(m for _, m in by_key))
    if baseline not in systems:
        raise UsageError(f"--baseline {baseline}: no score is of that system; the systems are {', '.join(systems)}",
                         hint=f"pass --baseline {systems[0]} (or another of them)")
    for a, b in pairs or ():
        for name in (a, b):
            if name not in systems:
                raise UsageError(f"--pair {a}:{b}: no score is of system {name!r}; the systems are {', '.join(systems)}",
                                 hint="name two of the scored systems, BASELINE:SYSTEM")
    methods = (baseline, *(m for m in systems if m != baseline))
    cells = {}
    for (cond, method), f in by_key.items():
        base = by_key.get((cond, baseline))
        extra: dict[str, float | None] = {}
        if base is not None and method != baseline:
            comp = compare_pair(base, f, resamples, seed)
            extra = {"rel_change_percent": comp.rel_change_percent, "prob_better": comp.bootstrap.prob_b_better,
                     "p_mapsswe": comp.mapsswe.p_value, "p_sign": comp.sign.p_value}
        cells[(cond, method)] = Cell(cond, method, f.wer_percent, f.ci_low, f.ci_high, len(f.ids),
                                     int(f.n.sum()), f.reliable, **extra)  # type: ignore[arg-type]
    tested = METHOD_PAIRS if pairs is None else pairs
    pooled = tuple(pooled_tests(cells3, resamples, seed, tested)) if len(conditions) > 1 else ()
    return Report(baseline, conditions, methods, cells, pooled)


def _fmt(value: float | None, spec: str, none: str = "") -> str:
    return none if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def report_markdown(rep: Report) -> str:
    """One table per report: a row per method, a column per condition."""
    lines = [
        f"WER (%) with its 95 % bootstrap interval; change relative to `{rep.baseline}` in the same condition; "
        f"`*`: MAPSSWE p < {SIGNIFICANCE}; P = paired-bootstrap probability of beating the baseline; "
        "`(u)`: unreliable (energy segmentation).",
        "",
        "| method | " + " | ".join(rep.conditions) + " |",
        "|---|" + "---|" * len(rep.conditions),
    ]
    for m in rep.methods:
        row = [f"`{m}`"]
        for c in rep.conditions:
            cell = rep.cells.get((c, m))
            if cell is None:
                row.append("")
                continue
            text = f"{cell.wer_percent:.1f} [{_fmt(cell.ci_low, '.1f', '?')}, {_fmt(cell.ci_high, '.1f', '?')}]"
            if cell.rel_change_percent is not None:
                star = "*" if cell.significant else ""
                text += f" {_fmt(cell.rel_change_percent, '+.1f', 'n/a')} %{star} P={_fmt(cell.prob_better, '.2f')}"
            if not cell.reliable:
                text += " (u)"
            row.append(text)
        lines.append("| " + " | ".join(row) + " |")
    if rep.pooled:
        lines += ["", pooled_markdown(rep.pooled, f"the {len(rep.conditions)} cells").rstrip("\n")]
    return "\n".join(lines) + "\n"


CSV_COLUMNS = ("condition", "method", "wer_percent", "ci_low_percent", "ci_high_percent",
               "rel_change_percent", "prob_better", "p_mapsswe", "p_sign", "utterances", "words", "reliable")


def report_csv(rep: Report) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for c in rep.conditions:
        for m in rep.methods:
            cell = rep.cells.get((c, m))
            if cell is None:
                continue
            writer.writerow([
                c, m, f"{cell.wer_percent:.4f}", _fmt(cell.ci_low, ".4f", "nan"), _fmt(cell.ci_high, ".4f", "nan"),
                _fmt(cell.rel_change_percent, ".4f"), _fmt(cell.prob_better, ".4f"), _fmt(cell.p_mapsswe, ".6g"),
                _fmt(cell.p_sign, ".6g"), cell.utterances, cell.words, int(cell.reliable),
            ])
    return out.getvalue()


def plot_report(rep: Report, path: str | os.PathLike[str], title: str = "") -> None:
    """Grouped bar chart (the paper's Fig. 5): conditions on x, one bar per method, WER % with CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    conds, methods = order_conditions(rep.conditions), order_methods(rep.methods)
    colours = method_colours(methods)
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(conds) + 2) + 1.6, 4.0), dpi=120)
    x = np.arange(len(conds))
    top = 0.0
    for j, m in enumerate(methods):
        cells = [rep.cells.get((c, m)) for c in conds]
        wers = np.array([cell.wer_percent if cell else np.nan for cell in cells])
        low = np.array([cell.wer_percent - cell.ci_low if cell and not math.isnan(cell.ci_low) else 0 for cell in cells])
        high = np.array([cell.ci_high - cell.wer_percent if cell and not math.isnan(cell.ci_high) else 0 for cell in cells])
        pos = x - 0.4 + width * (j + 0.5)
        bars = ax.bar(pos, wers, width, yerr=[low, high], capsize=3, label=m, color=colours[m], edgecolor="black",
                      linewidth=0.5)
        for bar, w, up in zip(bars, wers, high, strict=True):
            if not np.isnan(w):
                ax.annotate(f"{w:.1f}", (bar.get_x() + bar.get_width() / 2, w + up), ha="center", va="bottom",
                            fontsize=7, xytext=(0, 3), textcoords="offset points")
        top = max(top, float(np.nanmax(wers + high)) if np.any(~np.isnan(wers)) else 0.0)
    ax.set_xticks(x, conds)
    ax.set_xlabel("condition")
    ax.set_ylabel("WER (%)")
    ax.set_ylim(0, max(1.0, top * 1.15))
    ax.set_title(title or "WER by condition and method (95 % bootstrap CI)")
    ax.legend(title="method", fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(str(path), format="png")
    plt.close(fig)


#: What ``write_report`` writes into its directory.
REPORT_FILES = ("report.md", "report.csv", "wer.png", "pooled.csv")


def write_report(rep: Report, out: str | os.PathLike[str], overwrite: bool = False) -> list[Path]:
    """``report.md``, ``report.csv``, ``wer.png`` and ``pooled.csv`` (the pooled tests; only its header
    when the report has one cell) in the directory ``out`` (none is written when one exists without
    ``overwrite``); returns their paths."""
    paths = [Path(out) / name for name in REPORT_FILES]
    for path in paths:
        check_writable(path, overwrite)
    write_text(paths[0], report_markdown(rep), overwrite=overwrite)
    write_text(paths[1], report_csv(rep), overwrite=overwrite)
    with atomic_path(paths[2], overwrite=overwrite) as tmp:
        plot_report(rep, tmp)
    write_text(paths[3], pooled_csv(rep.pooled), overwrite=overwrite)
    return paths


def pooled_csv(tests: Sequence[PooledTest]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, POOLED_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(pooled_rows(tests))
    return out.getvalue()
