"""Word error rate with jiwer 4: totals, per-utterance alignments, per-speaker table.

``score_utterances`` normalises every reference and hypothesis with the
same ``Normalisation`` and aligns them with ``jiwer.process_words`` (a
Levenshtein alignment with unit costs).  WER is in percent:
``100 * (S + D + I) / N``.  An empty reference is scored as jiwer 4 does:
its words are all insertions, and a corpus whose references are all empty
has ``WER = 100 * I``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import jiwer

from vbcli.asr.normalise import Normalisation
from vbcli.asr.refs import Utterance

# Alignment operations, as in sclite's .pra "Eval" line (C is blank there).
OPS = {"equal": "C", "substitute": "S", "delete": "D", "insert": "I"}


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
        counts = {"C": 0, "S": 0, "D": 0, "I": 0}
        align: list[tuple[str, str, str]] = []
        for c in chunks:
            op = OPS[c.type]
            rw = ref_words[c.ref_start_idx : c.ref_end_idx]
            hw = hyp_words[c.hyp_start_idx : c.hyp_end_idx]
            if op == "D":
                align.extend((op, r, "") for r in rw)
            elif op == "I":
                align.extend((op, "", h) for h in hw)
            else:
                align.extend((op, r, h) for r, h in zip(rw, hw, strict=True))
            counts[op] += len(hw) if op == "I" else len(rw)
        utts.append(
            UttScore(
                u.id, u.spk, " ".join(ref_words), " ".join(hyp_words), len(ref_words),
                counts["C"], counts["S"], counts["D"], counts["I"], u.start_s, u.end_s, tuple(align),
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
