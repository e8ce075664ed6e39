"""What counts as significant, and the pooled tests' Markdown table.

One table serves ``vbeam report`` (its report.md, from the tests it ran: ``vbcli.asr.pooled``) and
``vbeam experiment summary`` (from a report's ``pooled.csv``, with the paper's verdict beside each
test).  Nothing here imports more than the standard library, so that ``vbcli.experiment`` can use it
without the statistics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

#: A difference is significant when MAPSSWE's two-sided p-value is below this.
SIGNIFICANCE = 0.05


@dataclass(frozen=True)
class PooledLine:
    """The numbers of one pooled test the table shows (WER in %, differences in percentage points)."""

    system: str  # B
    baseline: str  # A
    cells: int | str  # counts (as a pooled.csv gives them: text)
    utterances: int | str
    words: int | str
    wer_a: float
    wer_b: float
    rel_change_percent: float
    prob_b_better: float
    delta_low: float
    delta_high: float
    p_bootstrap: float
    p_mapsswe: float


def _fmt(value: float, spec: str) -> str:
    return "n/a" if math.isnan(value) else format(value, spec)  # e.g. the change when WER A is 0


def pooled_table(lines: Sequence[PooledLine], scope: str,
                 verdicts: Sequence[tuple[str, str]] | None = None) -> str:
    """The pooled tests as a Markdown table (WER in %, p-values two-sided; ``*``: significant); with
    ``verdicts`` (one ``(paper, this run)`` a line) two more columns: what the paper found, and
    what this test says of it."""
    if not lines:
        return ""
    intro = (f"Pooled over {scope}, stratified by cell: WER of A and B over every paired utterance, relative "
             "change of B against A (negative: B better), P = paired-bootstrap probability that B is better "
             "(utterances resampled within each cell), p = two-sided p-values of that bootstrap and of MAPSSWE "
             "on the pooled segments, with the reference words behind them.")
    head = ("| B vs A | cells | utterances | words | WER A % | WER B % | change % | P(B better) | dWER 95 % CI (pts) "
            "| p bootstrap | p MAPSSWE |")
    rule = "|---|---|---|---|---|---|---|---|---|---|---|"
    if verdicts is not None:
        intro += (f" `*`: MAPSSWE p < {SIGNIFICANCE}; paper: what the paper found; this run: what this test "
                  "says of it.")
        head += " paper | this run |"
        rule += "---|---|"
    out = [intro, "", head, rule]
    for t, verdict in zip(lines, verdicts if verdicts is not None else [None] * len(lines), strict=True):
        star = "*" if t.p_mapsswe < SIGNIFICANCE else ""
        row = (f"| `{t.system}` vs `{t.baseline}` | {t.cells} | {t.utterances} | {t.words} | {_fmt(t.wer_a, '.1f')} | "
               f"{_fmt(t.wer_b, '.1f')} | {_fmt(t.rel_change_percent, '+.1f')}{star} | "
               f"{_fmt(t.prob_b_better, '.3f')} | [{_fmt(t.delta_low, '+.2f')}, {_fmt(t.delta_high, '+.2f')}] | "
               f"{_fmt(t.p_bootstrap, '.3g')} | {_fmt(t.p_mapsswe, '.3g')} |")
        out.append(row if verdict is None else f"{row} {verdict[0]} | {verdict[1]} |")
    return "\n".join(out) + "\n"
