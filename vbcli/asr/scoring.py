"""Word error rate with jiwer 4: totals, per-utterance alignments, per-speaker table.

``score_utterances`` normalises every reference and hypothesis with the
same ``Normalisation`` and scores them with ``jiwer.process_words`` (a
Levenshtein alignment with unit costs): N, the errors and the WER are
jiwer's.  WER is in percent: ``100 * (S + D + I) / N``.

Several alignments can have the fewest errors (``a b`` -> ``b c`` is two
substitutions, or a deletion and an insertion).  jiwer picks one; NIST
sclite, whose costs are 4 for a substitution and 3 for an insertion or a
deletion, picks the one with the fewest substitutions.  ``align`` makes the
same choice among the shortest alignments, so the S/D/I split equals
sclite's while the error count stays jiwer's (checked for every utterance).  An empty reference is scored as jiwer 4 does:
its words are all insertions, and a corpus whose references are all empty
has ``WER = 100 * I``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import jiwer

from vbcli.asr.normalise import Normalisation
from vbcli.asr.refs import Utterance


@dataclass(frozen=True)
class UttScore:
    id: str
    spk: str
    ref: str  # normalised
    hyp: str  # normalised
    n: int
    cor: int
    sub: int
    dels: int
    ins: int
    start_s: float | None = None
    end_s: float | None = None
    alignment: tuple[tuple[str, str, str], ...] = ()  # (op C/S/D/I, ref word or "", hyp word or "")

    @property
    def errors(self) -> int:
        return self.sub + self.dels + self.ins


@dataclass(frozen=True)
class Counts:
    """Summed counts of a set of utterances (a speaker, a corpus)."""

    utterances: int
    n: int
    cor: int
    sub: int
    dels: int
    ins: int
    empty_references: int = 0
    empty_hypotheses: int = 0

    @property
    def errors(self) -> int:
        return self.sub + self.dels + self.ins

    @property
    def wer_percent(self) -> float:
        return wer_percent(self.errors, self.n, self.ins)

    @classmethod
    def of(cls, utts: Sequence[UttScore]) -> Counts:
        return cls(
            utterances=len(utts),
            n=sum(u.n for u in utts),
            cor=sum(u.cor for u in utts),
            sub=sum(u.sub for u in utts),
            dels=sum(u.dels for u in utts),
            ins=sum(u.ins for u in utts),
            empty_references=sum(1 for u in utts if u.n == 0),
            empty_hypotheses=sum(1 for u in utts if not u.hyp),
        )


@dataclass(frozen=True)
class Score:
    utterances: tuple[UttScore, ...]
    totals: Counts
    speakers: dict[str, Counts] = field(default_factory=dict)
    jiwer_wer_percent: float = 0.0  # jiwer's own corpus WER, equal to totals.wer_percent


def wer_percent(errors: int, n: int, ins: int) -> float:
    """``100 (S+D+I)/N``; with ``N = 0`` jiwer 4's convention, ``100 I``."""
    return 100.0 * errors / n if n else 100.0 * ins


def score_utterances(
    refs: Sequence[Utterance], hyps: Sequence[str], normalisation: Normalisation | None = None
) -> Score:
    """Score hypothesis ``hyps[i]`` against reference ``refs[i]``."""
    if len(refs) != len(hyps):
        raise ValueError(f"{len(refs)} references but {len(hyps)} hypotheses")
    norm = normalisation or Normalisation()
    ref_text = [norm(u.text) for u in refs]
    hyp_text = [norm(h) for h in hyps]
    if not refs:
        return Score((), Counts(0, 0, 0, 0, 0, 0))
    out = jiwer.process_words(ref_text, hyp_text)
    utts = []
    for u, ref_words, hyp_words, chunks in zip(refs, out.references, out.hypotheses, out.alignments, strict=True):
        jiwer_errors = sum(
            (c.hyp_end_idx - c.hyp_start_idx) if c.type == "insert" else (c.ref_end_idx - c.ref_start_idx)
            for c in chunks
            if c.type != "equal"
        )
        steps = align(ref_words, hyp_words) if len(ref_words) * len(hyp_words) <= MAX_DP_CELLS else _steps(
            ref_words, hyp_words, chunks
        )
        counts = {op: sum(1 for s in steps if s[0] == op) for op in "CSDI"}
        if counts["S"] + counts["D"] + counts["I"] != jiwer_errors:  # pragma: no cover - a bug if ever
            raise RuntimeError(f"{u.id}: alignment has {counts} but jiwer counts {jiwer_errors} errors")
        utts.append(
            UttScore(
                u.id, u.spk, " ".join(ref_words), " ".join(hyp_words), len(ref_words),
                counts["C"], counts["S"], counts["D"], counts["I"], u.start_s, u.end_s, tuple(steps),
            )
        )
    by_spk: dict[str, list[UttScore]] = {}
    for s in utts:
        by_spk.setdefault(s.spk, []).append(s)
    return Score(
        tuple(utts),
        Counts.of(utts),
        {spk: Counts.of(group) for spk, group in sorted(by_spk.items())},
        100.0 * float(out.wer),
    )


MAX_DP_CELLS = 4_000_000  # longer pairs keep jiwer's own alignment (the pure-Python DP would be slow)


def _steps(ref_words: Sequence[str], hyp_words: Sequence[str], chunks: Sequence[Any]) -> list[tuple[str, str, str]]:
    """jiwer's alignment chunks as (op, ref word, hyp word) steps."""
    steps: list[tuple[str, str, str]] = []
    for c in chunks:
        rw = ref_words[c.ref_start_idx : c.ref_end_idx]
        hw = hyp_words[c.hyp_start_idx : c.hyp_end_idx]
        if c.type == "delete":
            steps.extend(("D", r, "") for r in rw)
        elif c.type == "insert":
            steps.extend(("I", "", h) for h in hw)
        else:
            op = "C" if c.type == "equal" else "S"
            steps.extend((op, r, h) for r, h in zip(rw, hw, strict=True))
    return steps


_EDIT = 1 << 20  # the cost of any error; a substitution costs one more (the tie-break)


def align(ref: Sequence[str], hyp: Sequence[str]) -> list[tuple[str, str, str]]:
    """A shortest word alignment, with the fewest substitutions among the shortest.

    Returns ``(op, ref word, hyp word)`` steps, op in C/S/D/I (``""`` for the
    missing side).  O(len(ref) * len(hyp)) time and memory.
    """
    n, m = len(ref), len(hyp)
    cost = [[0] * (m + 1) for _ in range(n + 1)]
    for i in range(1, n + 1):
        cost[i][0] = i * _EDIT
    for j in range(1, m + 1):
        cost[0][j] = j * _EDIT
    for i in range(1, n + 1):
        row, prev, r = cost[i], cost[i - 1], ref[i - 1]
        for j in range(1, m + 1):
            diag = prev[j - 1] + (0 if r == hyp[j - 1] else _EDIT + 1)
            row[j] = min(diag, prev[j] + _EDIT, row[j - 1] + _EDIT)
    steps: list[tuple[str, str, str]] = []
    i, j = n, m
    while i or j:
        if i and j:
            same = ref[i - 1] == hyp[j - 1]
            if cost[i][j] == cost[i - 1][j - 1] + (0 if same else _EDIT + 1):
                steps.append(("C" if same else "S", ref[i - 1], hyp[j - 1]))
                i, j = i - 1, j - 1
                continue
        if i and cost[i][j] == cost[i - 1][j] + _EDIT:
            steps.append(("D", ref[i - 1], ""))
            i -= 1
        else:
            steps.append(("I", "", hyp[j - 1]))
            j -= 1
    steps.reverse()
    return steps


def format_pra(utts: Sequence[UttScore]) -> str:
    """Per-utterance alignments in the layout of sclite's ``.pra`` (errors in upper case)."""
    blocks = []
    for u in utts:
        refs, hyps, evals = [], [], []
        for op, r, h in u.alignment:
            if op == "C":
                width = max(len(r), len(h))
                refs.append(r.ljust(width))
                hyps.append(h.ljust(width))
                evals.append(" " * width)
                continue
            r_show = r.upper() if r else "*" * len(h)
            h_show = h.upper() if h else "*" * len(r)
            width = max(len(r_show), len(h_show))
            refs.append(r_show.ljust(width))
            hyps.append(h_show.ljust(width))
            evals.append(op.ljust(width))
        blocks.append(
            f"id: ({trn_id(u.spk, u.id)})\n"
            f"Scores: (#C #S #D #I) {u.cor} {u.sub} {u.dels} {u.ins}\n"
            f"REF:  {' '.join(refs)}\n"
            f"HYP:  {' '.join(hyps)}\n"
            f"Eval: {' '.join(evals).rstrip()}\n"
        )
    return "\n".join(blocks)


def trn_id(spk: str, utt: str) -> str:
    """The trn utterance id ``spk-utt`` (``utt`` alone when it already starts with ``spk-``)."""
    return utt if utt.startswith(f"{spk}-") else f"{spk}-{utt}"


def trn_lines(utts: Sequence[UttScore]) -> tuple[str, str]:
    """``ref.trn`` and ``hyp.trn`` texts (``words (spk-utt)``, normalised words)."""
    ref = "".join(f"{u.ref} ({trn_id(u.spk, u.id)})\n" for u in utts)
    hyp = "".join(f"{u.hyp} ({trn_id(u.spk, u.id)})\n" for u in utts)
    return ref, hyp
