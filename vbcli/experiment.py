"""Summaries of a reproduction run: tracking against truth, WER against SNR, the paper side by side.

Used by ``vbeam experiment`` (and so by ``make demo`` / ``make reproduce``).
Inputs are what the other steps wrote: takes (``aoi.csv``, ``truth/``,
``refs/segments``) and ``vbeam report``'s ``report.csv``.  Outputs are
small CSV tables, Markdown and PNG charts.

Angles are degrees, AOI positive counter-clockwise seen from above (target
left of the array's main response axis), as ``vbcli/geometry.py``.  WER and
relative changes are percent; a relative change is negative when the method
is better than the baseline (``vbcli.asr.report``), a *reduction* is its
negation (positive = better), as the paper reports them.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vbcli.asr.pooledtable import SIGNIFICANCE, PooledLine, pooled_table
from vbcli.charts import CONDITION_ORDER, method_colours, order_conditions, order_methods
from vbcli.errors import TakeError, described
from vbcli.fsio import read_json, read_text
from vbcli.kaldi import read_segments
from vbcli.sim.scene import PAPER_MEAN_ABS_AOI_DEG
from vbcli.take import Take
from vbcli.vision.pipeline import Timeline, evaluate, has_truth, truth_at

# The paper's reported WER reductions against BeamformIt (%, positive = lower WER), sec. 5 / Fig. 5
# (its mean |AOI| with the head fixed and with visual servoing: vbcli.sim.scene.PAPER_MEAN_ABS_AOI_DEG).
PAPER_REDUCTIONS: dict[str, dict[str, float]] = {
    "beamformit-aoi": {"NST-1": 6.0, "VbST-1": 9.4, "NST-2": 0.9, "VbST-2": 5.2},
    "ds-aoi": {"NST-1": 12.2, "VbST-1": 15.7, "NST-2": 8.0, "VbST-2": 9.7},
}
PAPER_LABELS = {"beamformit-aoi": "B+AOI", "ds-aoi": "D&S+AOI"}
# What the paper found for each pooled test (vbcli.asr.pooled), keyed by (kind, baseline, system); a
# servo test is keyed by its kind alone.  None: the paper has no such comparison.
PAPER_VERDICTS: dict[tuple[str, ...], str] = {
    ("method", "beamformit", "ds-aoi"): "D&S+AOI better than BeamformIt (8.0-15.7 % lower WER at 5 dB)",
    ("method", "beamformit", "beamformit-aoi"): "B+AOI better than BeamformIt (0.9-9.4 % lower WER at 5 dB)",
    ("servo",): "the servo helps (larger gains over BeamformIt with it: VbST-1/2 against NST-1/2)",
}
PAPER_CONDITIONS = CONDITION_ORDER


# --------------------------------------------------------------------------- CSV helpers


def rows_to_csv(rows: Sequence[Mapping[str, object]], columns: Sequence[str] | None = None) -> str:
    """Rows of one schema as CSV text (floats with 6 significant digits, NaN as ``nan``)."""
    cols = list(columns) if columns is not None else (list(rows[0]) if rows else [])
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(cols)
    for row in rows:
        writer.writerow([_cell(row.get(c, "")) for c in cols])
    return out.getvalue()


def _cell(value: object) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def _csv_dicts(path: str | os.PathLike[str]) -> csv.DictReader[str]:
    try:
        text = read_text(path, "a CSV table with a header line")
    except FileNotFoundError as exc:
        raise TakeError(f"{path}: file not found") from exc
    except OSError as exc:
        raise TakeError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return csv.DictReader(io.StringIO(text, newline=""))


def read_csv_rows(path: str | os.PathLike[str], columns: Sequence[str] = (),
                  what: str = "a CSV table") -> list[dict[str, str]]:
    """A CSV file with a header line as a list of dicts (strings); ``TakeError`` naming the file
    when the header lacks one of ``columns`` or a line has more or fewer fields than the header."""
    reader = _csv_dicts(path)
    try:
        header = list(reader.fieldnames or [])
        missing = [c for c in columns if c not in header]
        if missing:
            raise TakeError(f"{path}: no column {', '.join(missing)} in the header {','.join(header)!r}",
                            hint=f"expected {what} (columns {', '.join(columns)}...)")
        rows = []
        for row in reader:
            if None in row or None in row.values():
                more = "more" if None in row else "fewer"
                raise TakeError(f"{path}: line {reader.line_num} has {more} fields than the header's {len(header)}")
            rows.append(row)
        return rows
    except csv.Error as exc:
        raise TakeError(f"{path}: not a readable CSV file: {exc}") from exc


def concat_csv(paths: Sequence[str | os.PathLike[str]]) -> str:
    """CSV files with the same header, concatenated under one header."""
    header: list[str] | None = None
    rows: list[dict[str, str]] = []
    for path in paths:
        reader = _csv_dicts(path)
        try:
            cols = list(reader.fieldnames or [])
            if header is None:
                header = cols
            elif cols != header:
                raise TakeError(f"{path}: columns {', '.join(cols)} differ from {', '.join(header)} of {paths[0]}",
                                hint="concatenate tables made by the same vbeam experiment subcommand")
            rows.extend(reader)
        except csv.Error as exc:
            raise TakeError(f"{path}: not a readable CSV file: {exc}") from exc
    return rows_to_csv(rows, header or [])


# The columns each summary reads from the CSV tables of the other steps (report.csv, experiment aoi, eval).
REPORT_INPUT = ("condition", "method", "wer_percent", "ci_low_percent", "ci_high_percent", "utterances")
TRACKING_INPUT = ("condition", "snr_db", "true_mean_abs_aoi_deg", "tracked_mean_abs_aoi_deg", "error_mean_abs_deg",
                  "error_rms_deg", "error_p95_deg", "detection_rate")
EVAL_INPUT = ("beam", "si_sdr_db", "pesq_mos", "stoi")
POOLED_INPUT = ("kind", "baseline", "system", "cells", "utterances", "words", "wer_a_percent", "wer_b_percent",
                "rel_change_percent", "prob_b_better", "p_bootstrap", "p_mapsswe")  # and the CI, shown when given


def _num(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def markdown_table(rows: Sequence[Mapping[str, str]], columns: Sequence[str] | None = None) -> str:
    """A CSV-like table (strings) as a Markdown table; numbers shortened to 4 significant digits."""
    cols = list(columns) if columns is not None else (list(rows[0]) if rows else [])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        cells = []
        for c in cols:
            text = str(row.get(c, ""))
            value = _num(text)
            cells.append(f"{value:.4g}" if text and not math.isnan(value) and "." in text else text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- WER per speaker

SPEAKER_COLUMNS = ("system", "speaker", "cells", "utterances", "words", "errors", "wer_percent")


def speaker_rows(score_files: Sequence[str | os.PathLike[str]]) -> list[dict[str, object]]:
    """WER per (system, speaker) pooled over score files (schema ``vbeam.score``: their ``speakers``
    entries), and per system over every speaker (speaker ``all``); WER in percent, 100 errors / words.

    In the order first seen; ``TakeError`` naming the file and the field when a file is not a score
    file or a speaker entry lacks a count."""
    files: dict[str, int] = {}
    sums: dict[tuple[str, str], list[int]] = {}  # cells, utterances, words, errors
    for path in score_files:
        doc = read_json(path, "a score file (vbeam score)", TakeError)
        system = doc.get("system") if isinstance(doc, dict) else None
        speakers = doc.get("speakers") if isinstance(doc, dict) else None
        if not isinstance(system, str) or not isinstance(speakers, list):
            raise TakeError(f"{path}: not a score file: no 'system' name or 'speakers' list",
                            hint="give the score JSON files of vbeam score")
        files[system] = files.get(system, 0) + 1
        for i, entry in enumerate(speakers):
            spk = entry.get("spk") if isinstance(entry, dict) else None
            raw = [entry.get(k) if isinstance(entry, dict) else None for k in ("utterances", "words", "errors")]
            counts = [c for c in raw if isinstance(c, int) and not isinstance(c, bool) and c >= 0]
            if not isinstance(spk, str) or len(counts) != len(raw):
                raise TakeError(f"{path}: speakers[{i}] lacks 'spk' or a count (utterances, words, errors)")
            for key, cell in (((system, spk), 1), ((system, "all"), 0)):
                acc = sums.setdefault(key, [0, 0, 0, 0])
                for j, c in enumerate([cell, *counts]):
                    acc[j] += c
    rows = []
    for (system, spk), (cells, utts, words, errors) in sorted(sums.items(), key=lambda kv: kv[0][1] == "all"):
        rows.append({"system": system, "speaker": spk, "cells": files[system] if spk == "all" else cells,
                     "utterances": utts, "words": words, "errors": errors,
                     "wer_percent": 100 * errors / words if words else math.nan})
    return rows


def speaker_markdown(rows: Sequence[Mapping[str, object]]) -> str:
    """``speaker_rows`` as one Markdown table: a line per speaker, a column per system (WER %, words)."""
    systems = list(dict.fromkeys(str(r["system"]) for r in rows))
    speakers = list(dict.fromkeys(str(r["speaker"]) for r in rows))
    by = {(str(r["system"]), str(r["speaker"])): r for r in rows}
    lines = ["| speaker | " + " | ".join(f"`{s}`" for s in systems) + " |", "|---|" + "---|" * len(systems)]
    for spk in speakers:
        cells = []
        for system in systems:
            r = by.get((system, spk))
            cells.append("" if r is None else f"{_fmt(float(str(r['wer_percent'])), '.1f')} ({r['words']})")
        lines.append(f"| {spk} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\nWER % (words), pooled over the cells of each system.\n"


# --------------------------------------------------------------------------- tracking against truth


@dataclass(frozen=True)
class TrackingSummary:
    """Mean |AOI| and the tracking error of one take (degrees, NaN where the take lacks the input).

    The error statistics are ``vbeam track --eval``'s (``vbcli.vision.pipeline.evaluate``): over the
    frames with the target in view and an AOI estimate.
    """

    condition: str
    snr_db: float
    frames: int  # rows of aoi.csv
    tracked_fraction: float  # rows in state "tracked"
    true_mean_abs_aoi_deg: float  # truth, whole run
    true_mean_abs_aoi_speech_deg: float  # truth, during the reference segments
    head_fixed_mean_abs_aoi_deg: float  # truth: what a fixed head would have given
    tracked_mean_abs_aoi_deg: float  # vbeam track's AOI, rows with an angle
    error_mean_abs_deg: float  # |tracked - truth|
    error_median_abs_deg: float
    error_p95_deg: float
    error_max_abs_deg: float
    error_rms_deg: float
    bias_deg: float  # mean (tracked - truth)
    detection_rate: float  # in-view frames tracked on a detection (0..1)
    estimated_in_view_fraction: float  # in-view frames with an AOI, tracked or coasting (0..1)


def take_snr_db(take: Take) -> float:
    """The SNR (dB) a simulated take was made at (``truth/scene.json``); NaN for recordings."""
    truth = take.manifest.streams.truth
    if truth is None or truth.scene is None:
        return math.nan
    path = take.file(truth.scene.path)
    scene = read_json(path, "the simulator's scene (JSON)", TakeError)
    parts = [scene.get(key) for key in ("results", "scene")] if isinstance(scene, dict) else []
    found = [part["snr_db"] for part in parts if isinstance(part, dict) and part.get("snr_db") is not None]
    if not found:
        return math.nan
    if isinstance(found[0], bool) or not isinstance(found[0], (int, float)):
        raise TakeError(f"{path}: snr_db is {found[0]!r}, expected a number (dB)")
    return float(found[0])


def _mean_abs(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.mean(np.abs(values))) if values.size else math.nan


def tracking_summary(take: Take) -> TrackingSummary:
    """Compare the take's AOI timeline (``aoi.csv``) with its truth (``truth/truth_aoi.csv``)."""
    aoi_stream = take.require("aoi", "the take has no AOI timeline; run vbeam track TAKE first")
    aoi = take.read_table(aoi_stream)
    stamps = aoi["stamp_ns"].astype(np.int64)
    est = aoi["aoi_deg"].astype(float)
    nan = math.nan
    truth_run = truth_speech = fixed = bias = rms = nan
    ev = None
    if has_truth(take):
        truth = take.read_table(take.require("truth", "").aoi)
        t_aoi = truth["aoi_deg"].astype(float)
        truth_run = _mean_abs(t_aoi)
        if "head_fixed_aoi_deg" in truth:
            fixed = _mean_abs(truth["head_fixed_aoi_deg"].astype(float))
        speech = _speech_mask(take, truth["stamp_ns"].astype(np.int64))
        if speech is not None:
            truth_speech = _mean_abs(t_aoi[speech])
        ev = evaluate(Timeline(aoi), take)
        true_at, in_view, _ = truth_at(take, stamps)
        have = in_view & np.isfinite(est)
        if have.any():
            err = est[have] - true_at[have]
            bias, rms = float(np.mean(err)), float(np.sqrt(np.mean(err**2)))
    return TrackingSummary(
        condition=take.path.name,
        snr_db=take_snr_db(take),
        frames=int(stamps.size),
        tracked_fraction=float(np.mean(aoi["state"] == "tracked")) if stamps.size else nan,
        true_mean_abs_aoi_deg=truth_run,
        true_mean_abs_aoi_speech_deg=truth_speech,
        head_fixed_mean_abs_aoi_deg=fixed,
        tracked_mean_abs_aoi_deg=_mean_abs(est),
        error_mean_abs_deg=ev.mean_abs_deg if ev else nan,
        error_median_abs_deg=ev.median_abs_deg if ev else nan,
        error_p95_deg=ev.p95_abs_deg if ev else nan,
        error_max_abs_deg=ev.max_abs_deg if ev else nan,
        error_rms_deg=rms,
        bias_deg=bias,
        detection_rate=ev.detection_rate_pct / 100 if ev else nan,
        estimated_in_view_fraction=ev.estimated / ev.in_view if ev and ev.in_view else nan,
    )


def _speech_mask(take: Take, stamps_ns: np.ndarray) -> np.ndarray | None:
    refs = take.manifest.streams.references
    if refs is None or refs.segments is None:
        return None
    segments = read_segments(take.file(refs.segments.path))
    t = (stamps_ns - take.manifest.time_base_ns) / 1e9
    mask = np.zeros(t.shape, bool)
    for seg in segments.values():
        mask |= (t >= seg[1]) & (t <= seg[2])
    return mask


TRACKING_COLUMNS = tuple(f.name for f in TrackingSummary.__dataclass_fields__.values())


def tracking_csv(summaries: Iterable[TrackingSummary]) -> str:
    return rows_to_csv([asdict(s) for s in summaries], TRACKING_COLUMNS)


# --------------------------------------------------------------------------- WER against SNR


@dataclass(frozen=True)
class CurvePoint:
    snr_db: float
    condition: str
    method: str
    wer_percent: float
    ci_low_percent: float
    ci_high_percent: float
    rel_change_percent: float  # against the report's baseline at the same SNR and condition
    utterances: int


CURVE_COLUMNS = tuple(CurvePoint.__dataclass_fields__)


def wer_curves(reports: Mapping[float, str | os.PathLike[str]]) -> list[CurvePoint]:
    """WER per (SNR, condition, method) from one ``vbeam report`` CSV per SNR (dB)."""
    points = []
    for snr, path in reports.items():
        for row in read_csv_rows(path):
            try:
                points.append(CurvePoint(
                    float(snr), row["condition"], row["method"], _num(row["wer_percent"]),
                    _num(row["ci_low_percent"]), _num(row["ci_high_percent"]),
                    _num(row.get("rel_change_percent")), int(row["utterances"]),
                ))
            except (KeyError, ValueError) as exc:
                raise TakeError(f"{path}: not a vbeam report.csv ({described(exc)})",
                                hint="make it with: vbeam report TAKE... -o DIR") from exc
    points.sort(key=lambda p: (p.condition, p.method, p.snr_db))
    return points


def curves_csv(points: Iterable[CurvePoint]) -> str:
    return rows_to_csv([asdict(p) for p in points], CURVE_COLUMNS)


def plot_wer_curves(points: Sequence[CurvePoint], path: str | os.PathLike[str], title: str = "") -> None:
    """One panel per condition: WER (%) against SNR (dB), one line per method, 95 % CI bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = order_conditions({p.condition for p in points})
    methods = order_methods({p.method for p in points})
    colours = method_colours(methods)
    cols = min(4, max(1, len(conditions)))
    rows = math.ceil(len(conditions) / cols) if conditions else 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols + 1.2, 3.0 * rows + 0.4), dpi=110,
                             sharey=True, squeeze=False)
    for ax, cond in zip(axes.flat, conditions, strict=False):
        for m in methods:
            sel = [p for p in points if p.condition == cond and p.method == m]
            if not sel:
                continue
            x = np.array([p.snr_db for p in sel])
            y = np.array([p.wer_percent for p in sel])
            lo = np.array([p.wer_percent - p.ci_low_percent for p in sel])
            hi = np.array([p.ci_high_percent - p.wer_percent for p in sel])
            ax.errorbar(x, y, yerr=np.nan_to_num(np.vstack([lo, hi])), marker="o", ms=3, capsize=2,
                        lw=1.2, label=m, color=colours[m])
        ax.set_title(cond, fontsize=10)
        ax.set_xlabel("SNR (dB)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(conditions):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("WER (%)")
    drawn: dict[str, Any] = {}
    for ax in axes.flat[: len(conditions)]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            drawn.setdefault(label, handle)
    fig.legend([drawn[m] for m in methods if m in drawn], [m for m in methods if m in drawn],
               loc="center right", fontsize=8, frameon=False)
    fig.suptitle(title or "WER against SNR (95 % bootstrap CI)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.84, 1))
    fig.savefig(path, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------- the paper side by side


def paper_comparison(report_rows: Sequence[Mapping[str, str]], snr_label: str = "") -> str:
    """Markdown: the paper's WER reductions against BeamformIt next to the measured ones.

    ``report_rows`` are one ``report.csv`` whose baseline is ``beamformit``.
    """
    by_key = {(r["condition"], r["method"]): r for r in report_rows}
    head = f"measured{' at ' + snr_label if snr_label else ''}"
    lines = [
        "WER reduction against BeamformIt (%, positive = lower WER than `beamformit`; "
        f"`*` MAPSSWE p < {SIGNIFICANCE}).",
        "",
        f"| condition | B+AOI paper | B+AOI {head} | D&S+AOI paper | D&S+AOI {head} | BeamformIt WER {head} |",
        "|---|---|---|---|---|---|",
    ]
    for cond in order_conditions({c for c, _ in by_key} | set(PAPER_CONDITIONS)):
        cells = [cond]
        for method in ("beamformit-aoi", "ds-aoi"):
            paper = PAPER_REDUCTIONS[method].get(cond)
            cells.append("" if paper is None else f"{paper:.1f}")
            row = by_key.get((cond, method))
            rel = _num(row.get("rel_change_percent")) if row else math.nan
            if math.isnan(rel):
                cells.append("n/a")
            else:
                star = "*" if row is not None and _num(row.get("p_mapsswe")) < SIGNIFICANCE else ""
                cells.append(f"{0.0 - rel:+.1f}{star}")
        base = by_key.get((cond, "beamformit"))
        cells.append(f"{_num(base['wer_percent']):.1f}" if base else "n/a")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def aoi_comparison(tracking_rows: Sequence[Mapping[str, str]]) -> str:
    """Markdown: mean |AOI| per condition (truth and tracked) and the tracking error, next to the paper."""
    lines = [
        "Mean |AOI| (deg, AOI + = target left of the MRA) over the run; tracking error = vbeam track "
        "against the take's ground truth (the simulator's, or extract --truth) over frames with the target in "
        "view; n/a without one.",
        "",
        "| condition | SNR (dB) | paper mean abs AOI | true mean abs AOI | tracked mean abs AOI | "
        "error mean abs (deg) | error RMS (deg) | error p95 (deg) | detection rate |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(tracking_rows, key=lambda r: (_ordered_index(r["condition"]), _num(r["snr_db"]))):
        family = "VbST" if r["condition"].startswith("VbST") else "NST" if r["condition"].startswith("NST") else ""
        paper = PAPER_MEAN_ABS_AOI_DEG.get(family)
        vals = [_num(r[k]) for k in ("true_mean_abs_aoi_deg", "tracked_mean_abs_aoi_deg", "error_mean_abs_deg",
                                     "error_rms_deg", "error_p95_deg")]
        det = _num(r["detection_rate"])
        lines.append("| " + " | ".join(
            [r["condition"], _fmt(_num(r["snr_db"]), ".0f"), "" if paper is None else f"{paper:.1f}"]
            + [_fmt(v, ".2f") for v in vals] + [_fmt(100 * det, ".1f") + (" %" if not math.isnan(det) else "")]
        ) + " |")
    return "\n".join(lines) + "\n"


def _ordered_index(cond: str) -> int:
    return PAPER_CONDITIONS.index(cond) if cond in PAPER_CONDITIONS else len(PAPER_CONDITIONS)


def _fmt(value: float, spec: str) -> str:
    return "n/a" if math.isnan(value) else format(value, spec)


def eval_means(eval_rows: Sequence[Mapping[str, str]]) -> str:
    """Markdown: SI-SDR, PESQ and STOI per reference and beam, averaged over the takes of each SNR."""
    groups: dict[tuple[float, str, str], list[Mapping[str, str]]] = {}
    for r in eval_rows:
        groups.setdefault((_num(r.get("snr_db")), r.get("reference") or "-", r["beam"]), []).append(r)
    lines = [
        "Against the speech images at ch1 (`direct`: the direct path alone, truth/clean_direct.wav; `early`: "
        "direct path + first 50 ms, truth/clean_early.wav; `reverberant`: clean.wav, for takes without "
        "either), over the reference segments; mean over conditions.",
        "",
        "| SNR (dB) | reference | beam | takes | SI-SDR (dB) | PESQ (MOS-LQO) | STOI (0..1) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (snr, ref, beam), rows in sorted(groups.items(), key=lambda kv: kv[0]):
        means = [float(np.nanmean([_num(r[k]) for r in rows])) for k in ("si_sdr_db", "pesq_mos", "stoi")]
        lines.append(f"| {_fmt(snr, '.0f')} | {ref} | `{beam}` | {len(rows)} | {means[0]:.2f} | {means[1]:.2f} | "
                     f"{means[2]:.3f} |")
    return "\n".join(lines) + "\n"


def verdict(row: Mapping[str, str]) -> tuple[str, str]:
    """(what the paper found, what this pooled test says of it) for one row of ``pooled.csv``
    (significance: MAPSSWE p < ``SIGNIFICANCE``)."""
    kind = row["kind"]
    paper = PAPER_VERDICTS.get((kind,) if kind == "servo" else (kind, row["baseline"], row["system"]))
    rel, p = _num(row["rel_change_percent"]), _num(row["p_mapsswe"])
    significant = p < SIGNIFICANCE
    if paper is None:
        side = "B better" if rel < 0 else "B worse" if rel > 0 else "no difference"
        return "not in the paper", f"{side}, {'significant' if significant else 'not significant'}"
    if rel < 0:
        return paper, "agrees (significant)" if significant else "same direction, not significant"
    return paper, "disagrees (significant)" if significant else "does not agree (not better, not significant)"


def pooled_summary(rows: Sequence[Mapping[str, str]], scope: str) -> str:
    """Markdown: the pooled tests of one ``pooled.csv`` (``vbeam report``), each with its verdict: the
    report's table (``vbcli.asr.pooledtable``) with the paper's finding and this run's beside it."""
    lines = [PooledLine(r["system"], r["baseline"], r["cells"], r["utterances"], r["words"],
                        *(_num(r.get(k)) for k in ("wer_a_percent", "wer_b_percent", "rel_change_percent",
                                                   "prob_b_better", "delta_low_points", "delta_high_points",
                                                   "p_bootstrap", "p_mapsswe")))
             for r in rows]
    return pooled_table(lines, scope, [verdict(r) for r in rows]) or "No pooled test in the pooled.csv given.\n"


def summary_markdown(
    reports: Mapping[str, str | os.PathLike[str]],
    curves: str | os.PathLike[str] | None = None,
    eval_csv: str | os.PathLike[str] | None = None,
    tracking: str | os.PathLike[str] | None = None,
    baseline: str = "beamformit",
    pooled: str | os.PathLike[str] | None = None,
) -> str:
    """The whole run on one page: the pooled verdicts (``pooled``: the ``pooled.csv`` of a report over
    every take of the run), per report the WER table with its pooled tests (its report.md) and the
    paper side by side, AOI, eval."""
    parts = ["# vbeam reproduction: results\n"]
    if pooled is not None:
        parts.append("## Verdicts: pooled over conditions and SNRs\n")
        parts.append(pooled_summary(read_csv_rows(pooled, POOLED_INPUT, "a vbeam pooled.csv"),
                                    "every condition and SNR"))
    for label, path in reports.items():
        report_md = Path(path).with_suffix(".md")
        parts.append(f"## WER, {label}\n")
        if report_md.is_file():
            parts.append(read_text(report_md, "a vbeam report.md"))
        if baseline == "beamformit":
            parts.append("\n" + paper_comparison(read_csv_rows(path, REPORT_INPUT, "a vbeam report.csv"), label))
    if curves is not None:
        parts.append("## WER against SNR\n")
        parts.append(f"`{Path(curves).name}` and `{Path(curves).with_suffix('.png').name}`.\n")
    if tracking is not None:
        parts.append("## Angle of incidence and tracking\n")
        parts.append(aoi_comparison(read_csv_rows(tracking, TRACKING_INPUT, "vbeam experiment aoi's CSV")))
    if eval_csv is not None:
        parts.append("\n## Signal quality per method\n")
        parts.append(eval_means(read_csv_rows(eval_csv, EVAL_INPUT, "vbeam experiment eval's CSV")))
    return "\n".join(parts)
