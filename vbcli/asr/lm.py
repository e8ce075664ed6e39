"""A task language model: an interpolated modified Kneser-Ney n-gram (trigram by default), as ARPA.

vbeam builds it itself (no packaged tool writes a correctly normalised ARPA
model in this environment: PocketSphinx's ``pocketsphinx_lm`` uses a fixed
discount mass whose unigrams do not sum to one, KenLM's ``lmplz`` needs a C++
build); PocketSphinx's ``NGramModel`` converts the ARPA text to its binary
format (``.lm.bin``).

Smoothing (Chen & Goodman 1998, as KenLM's ``lmplz``): every sentence is
``<s> w1 ... wn </s>``, words normalised as the scorer does
(``vbcli.asr.normalise.normalise``).  The highest order uses raw counts, the
lower orders continuation counts (the number of distinct words seen before the
n-gram; n-grams that start with ``<s>`` keep their raw counts); each order has
three discounts D1, D2, D3+ from its counts of counts.  Then

    p(w | h) = max(a(hw) - D(a(hw)), 0) / sum_x a(hx) + gamma(h) p(w | h')

with ``h'`` the history less its oldest word, ``gamma(h)`` the mass taken by
the discounts, and at the lowest order ``p(w | h')`` uniform over the
vocabulary.  The vocabulary is closed: every training word, ``</s>`` and any
extra words given (the whole sentence pool's, say); a word that was never
seen in training gets unigram mass through the uniform part only and appears
in no n-gram of order two or more.  The ARPA file lists each seen n-gram's
interpolated probability and ``gamma`` as the backoff weight of each seen
history, so each history's distribution sums to one.
"""

from __future__ import annotations

import logging
import math
import os
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from vbcli.asr.normalise import normalise
from vbcli.errors import LanguageModelError, UsageError
from vbcli.fsio import atomic_open, atomic_path

LOG = logging.getLogger("vbcli.asr.lm")

BOS = "<s>"
EOS = "</s>"
ARPA_SUFFIXES = (".arpa", ".lm", ".txt")
BINARY_SUFFIXES = (".bin", ".dmp")

Ngram = tuple[str, ...]


def lm_words(sentence: str) -> list[str]:
    """A sentence as the model (and the scorer) sees it: ``"Go to the kitchen."`` -> ``["go", "to", ...]``."""
    return normalise(sentence).split()


@dataclass(frozen=True)
class Discounts:
    d1: float
    d2: float
    d3: float  # for adjusted counts of 3 and more
    estimated: bool  # False: the counts of counts did not allow modified KN, a single Kneser-Ney D is used

    def __call__(self, count: int) -> float:
        if count <= 0:
            return 0.0
        return self.d1 if count == 1 else self.d2 if count == 2 else self.d3


@dataclass
class BackoffLM:
    """A backoff n-gram model: log10 probabilities and backoff weights per order (index 0: unigrams)."""

    order: int
    vocabulary: tuple[str, ...]  # predicted words (with ``</s>``, without ``<s>``), sorted
    logprob: list[dict[Ngram, float]]
    backoff: list[dict[Ngram, float]]
    discounts: list[Discounts] = field(default_factory=list)
    sentences: int = 0
    tokens: int = 0  # training words, ``</s>`` included

    def __post_init__(self) -> None:
        self._vocab = frozenset(self.vocabulary)

    def counts(self) -> list[int]:
        return [len(p) for p in self.logprob]

    def score(self, word: str, history: Sequence[str]) -> float:
        """log10 p(word | history) by the ARPA backoff rule; ``-inf`` for a word outside the vocabulary."""
        if word not in self._vocab:
            return -math.inf
        h = tuple(history[len(history) - self.order + 1:]) if self.order > 1 else ()
        penalty = 0.0
        while True:
            gram = (*h, word)
            found = self.logprob[len(gram) - 1].get(gram)
            if found is not None:
                return penalty + found
            penalty += self.backoff[len(h) - 1].get(h, 0.0) if h else 0.0
            h = h[1:]


@dataclass(frozen=True)
class Perplexity:
    sentences: int
    words: int  # in the sentences, ``</s>`` not counted
    oov: int  # words outside the vocabulary (skipped, as SRILM's ``ngram -ppl``)
    log10_prob: float  # over the in-vocabulary words and each sentence's ``</s>``

    @property
    def perplexity(self) -> float:
        n = self.words - self.oov + self.sentences
        return 10 ** (-self.log10_prob / n) if n else math.nan

    @property
    def oov_percent(self) -> float:
        return 100.0 * self.oov / self.words if self.words else 0.0


def _discounts(adjusted: Mapping[Ngram, int], order: int) -> Discounts:
    cc = Counter(a for a in adjusted.values() if 1 <= a <= 4)
    t1, t2, t3, t4 = (cc.get(k, 0) for k in (1, 2, 3, 4))
    if t1 and t2 and t3 and t4:
        y = t1 / (t1 + 2 * t2)
        d = (1 - 2 * y * t2 / t1, 2 - 3 * y * t3 / t2, 3 - 4 * y * t4 / t3)
        if all(0 < dk < k for k, dk in enumerate(d, 1)):
            return Discounts(*d, estimated=True)
    single = t1 / (t1 + 2 * t2) if t1 and t2 else 0.5
    LOG.info("order %d: counts of counts %s do not give modified Kneser-Ney discounts; using D = %.3f",
             order, (t1, t2, t3, t4), single)
    return Discounts(single, single, single, estimated=False)


def build(sentences: Iterable[Sequence[str]], vocabulary: Iterable[str] = (), order: int = 3) -> BackoffLM:
    """An interpolated modified Kneser-Ney model of ``order`` from tokenised ``sentences`` (see the module
    docstring); ``vocabulary``: extra words given unigram mass (the vocabulary is the union)."""
    if order < 1:
        raise UsageError(f"n-gram order {order}: must be at least 1")
    raw: list[Counter[Ngram]] = [Counter() for _ in range(order)]
    n_sent = tokens = 0
    for words in sentences:
        seq = (BOS, *words, EOS)
        for w in words:
            if w in (BOS, EOS) or not w or any(c.isspace() for c in w):
                raise LanguageModelError(f"word {w!r} in sentence {' '.join(words)!r}: not a plain word")
        n_sent += 1
        tokens += len(seq) - 1
        for n in range(1, order + 1):
            for i in range(len(seq) - n + 1):
                raw[n - 1][seq[i:i + n]] += 1
    if n_sent == 0:
        raise LanguageModelError("no training sentences", hint="give at least one sentence of words")
    vocab = sorted(({g[0] for g in raw[0]} | set(vocabulary) | {EOS}) - {BOS})
    for w in vocab:
        if not w or any(c.isspace() for c in w):
            raise LanguageModelError(f"vocabulary word {w!r}: not a plain word")

    # adjusted counts: raw at the highest order and for n-grams that start with <s>, else continuation counts
    adjusted: list[dict[Ngram, int]] = [dict() for _ in range(order)]
    adjusted[order - 1] = dict(raw[order - 1])
    for n in range(order - 1, 0, -1):
        left: Counter[Ngram] = Counter(g[1:] for g in raw[n])
        adjusted[n - 1] = {g: (c if g[0] == BOS else left[g]) for g, c in raw[n - 1].items()}
    adjusted[0].pop((BOS,), None)

    discounts = [_discounts(adjusted[n], n + 1) for n in range(order)]
    logprob: list[dict[Ngram, float]] = [dict() for _ in range(order)]
    backoff: list[dict[Ngram, float]] = [dict() for _ in range(order)]
    prob: dict[Ngram, float] = {}
    for n in range(order):
        by_history: dict[Ngram, list[tuple[str, int]]] = defaultdict(list)
        for g, a in adjusted[n].items():
            by_history[g[:-1]].append((g[-1], a))
        gamma: dict[Ngram, float] = {}
        for h, followers in by_history.items():
            total = sum(a for _, a in followers)
            gamma[h] = sum(discounts[n](a) for _, a in followers) / total
            for w, a in followers:
                lower = prob[(*h[1:], w)] if n else 1.0 / len(vocab)
                prob[(*h, w)] = max(a - discounts[n](a), 0.0) / total + gamma[h] * lower
        if n == 0:
            for w in vocab:
                prob.setdefault((w,), gamma[()] / len(vocab))
        for g in (g for g in prob if len(g) == n + 1):
            logprob[n][g] = math.log10(prob[g])
        if n:
            for h, gm in gamma.items():
                backoff[n - 1][h] = math.log10(gm)
    if order > 1 and (BOS,) in backoff[0]:
        logprob[0][(BOS,)] = -99.0
    return BackoffLM(order, tuple(vocab), logprob, backoff, discounts, n_sent, tokens)


def evaluate(lm: BackoffLM, sentences: Iterable[Sequence[str]]) -> Perplexity:
    """Log probability, OOV count and perplexity of tokenised ``sentences`` (an OOV word is skipped and the
    history starts afresh after it)."""
    n_sent = words = oov = 0
    total = 0.0
    for sent in sentences:
        n_sent += 1
        history: list[str] = [BOS]
        for w in [*sent, EOS]:
            words += w != EOS
            p = lm.score(w, history)
            if p == -math.inf:
                oov += 1
                history = []
                continue
            total += p
            history.append(w)
    return Perplexity(n_sent, words, oov, total)


# --------------------------------------------------------------------------- ARPA text


def write_arpa(lm: BackoffLM, out: TextIO, header: Sequence[str] = ()) -> None:
    """The model as ARPA text; ``header`` lines go before ``\\data\\`` (readers skip them)."""
    for line in header:
        out.write(f"{line}\n")
    if header:
        out.write("\n")
    out.write("\\data\\\n")
    for n, count in enumerate(lm.counts(), 1):
        out.write(f"ngram {n}={count}\n")
    for n in range(lm.order):
        out.write(f"\n\\{n + 1}-grams:\n")
        bows = lm.backoff[n] if n < lm.order - 1 else {}
        for g in sorted(lm.logprob[n]):
            bow = bows.get(g)
            tail = f"\t{bow:.6f}" if bow is not None else ""
            out.write(f"{lm.logprob[n][g]:.6f}\t{' '.join(g)}{tail}\n")
    out.write("\n\\end\\\n")


def read_arpa(path: str | os.PathLike[str]) -> BackoffLM:
    """An ARPA file (as written by ``write_arpa`` or any standard tool) as a ``BackoffLM``."""
    where = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError as exc:
        raise LanguageModelError(f"{where}: language model file not found") from exc
    except UnicodeDecodeError as exc:
        raise LanguageModelError(f"{where}: not an ARPA text file (a binary model?)",
                                 hint="give the .arpa file; vbeam reads ARPA text only") from exc
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "\\data\\")
    except StopIteration:
        raise LanguageModelError(f"{where}: no \\data\\ section: not an ARPA file") from None
    declared: dict[int, int] = {}
    logprob: list[dict[Ngram, float]] = []
    backoff: list[dict[Ngram, float]] = []
    n = 0
    for lineno, line in enumerate(lines[start + 1:], start + 2):
        text = line.strip()
        if not text:
            continue
        if text.startswith("ngram ") and n == 0:
            k, _, v = text[6:].partition("=")
            declared[int(k)] = int(v)
        elif text.startswith("\\") and text.endswith("-grams:"):
            n = int(text[1:-7])
            while len(logprob) < n:
                logprob.append({})
                backoff.append({})
        elif text == "\\end\\":
            break
        elif n:
            parts = text.split()
            if len(parts) not in (n + 1, n + 2):
                raise LanguageModelError(f"{where}: line {lineno}: expected a {n}-gram line, got {text!r}")
            gram = tuple(parts[1:n + 1])
            logprob[n - 1][gram] = float(parts[0])
            if len(parts) == n + 2:
                backoff[n - 1][gram] = float(parts[-1])
        else:
            raise LanguageModelError(f"{where}: line {lineno}: unexpected {text!r}")
    got = {k + 1: len(p) for k, p in enumerate(logprob)}
    if not logprob or got != declared:
        raise LanguageModelError(f"{where}: the \\data\\ counts {declared} do not match the n-grams listed {got}")
    vocab = tuple(sorted(g[0] for g in logprob[0] if g[0] != BOS))
    return BackoffLM(len(logprob), vocab, logprob, backoff)


# --------------------------------------------------------------------------- the task model


VOCABULARIES = ("pool", "train")


@dataclass(frozen=True)
class TaskModel:
    lm: BackoffLM
    source: str  # what it was trained on, for people
    vocabulary: str  # pool or train
    test_overlap: int  # training sentences equal to a test sentence (0 for the train split, by construction)
    header: tuple[str, ...]  # provenance, written before the ARPA data


def pool_vocabulary() -> set[str]:
    """Every word of vbeam's sentence pool, both splits (words only: no n-gram of the test split)."""
    from vbcli.sim.speech import sentences

    return {w for s in sentences() for w in lm_words(s.text)}


def read_sentences(path: str | os.PathLike[str]) -> list[list[str]]:
    """A text file with one sentence per line, normalised; lines with no words are skipped."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise UsageError(f"{path}: training text not found") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text", hint="give plain text, one sentence per line") from exc
    out = [words for words in (lm_words(line) for line in text.splitlines()) if words]
    if not out:
        raise UsageError(f"{path}: no sentences", hint="give plain text, one sentence per line")
    return out


def task_model(texts: Sequence[str | os.PathLike[str]] = (), vocabulary: str = "pool", order: int = 3
               ) -> TaskModel:
    """The task model: from the pool's train split (or the ``texts`` files), with the vocabulary closed over
    the whole pool (``pool``) or the training words alone (``train``)."""
    from vbcli import __version__
    from vbcli.sim.speech import SENTENCES_FILE, sentences, sentences_sha256

    if vocabulary not in VOCABULARIES:
        raise UsageError(f"unknown vocabulary {vocabulary!r}", hint=f"use one of {', '.join(VOCABULARIES)}")
    if texts:
        train = [words for path in texts for words in read_sentences(path)]
        source = ", ".join(str(p) for p in texts)
    else:
        train = [lm_words(s.text) for s in sentences("train")]
        source = f"the train split of vbcli/{SENTENCES_FILE} (sha256 {sentences_sha256()[:12]})"
    test = {tuple(lm_words(s.text)) for s in sentences("test")}
    overlap = sum(tuple(words) in test for words in train)
    lm = build(train, pool_vocabulary() if vocabulary == "pool" else (), order)
    header = (
        f"vbeam {__version__} task language model: interpolated modified Kneser-Ney, order {order}",
        f"trained on {len(train)} sentences ({lm.tokens - lm.sentences} words): {source}",
        f"vocabulary {vocabulary}: {len(lm.vocabulary)} words with </s>"
        + (" (every word of the sentence pool, both splits, and the training words)" if vocabulary == "pool" else ""),
        "discounts D1 D2 D3+ per order: " + "; ".join(
            f"{n}: {d.d1:.4f} {d.d2:.4f} {d.d3:.4f}" + ("" if d.estimated else " (single D)")
            for n, d in enumerate(lm.discounts, 1)),
    )
    return TaskModel(lm, source, vocabulary, overlap, header)


def split_perplexity(lm: BackoffLM, split: str = "test") -> Perplexity:
    """The model on one split of the pool (test: the sentences every reproduction run reads)."""
    from vbcli.sim.speech import sentences

    return evaluate(lm, [lm_words(s.text) for s in sentences(split)])


def missing_pronunciations(words: Iterable[str], dictionary: str | os.PathLike[str]) -> list[str]:
    """The ``words`` that a CMU-style pronunciation dictionary (``word[(n)] phones...``) lacks."""
    try:
        lines = Path(dictionary).read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError as exc:
        raise UsageError(f"{dictionary}: pronunciation dictionary not found") from exc
    known = {line.split()[0].split("(")[0] for line in lines if line.strip()}
    return sorted(w for w in words if w not in known and w != EOS)


# --------------------------------------------------------------------------- files


def model_format(path: str | os.PathLike[str]) -> str:
    """``arpa`` or ``bin`` (PocketSphinx's binary format) from the file name."""
    name = str(path).lower()
    if name == "-" or name.endswith(ARPA_SUFFIXES):
        return "arpa"
    if name.endswith(BINARY_SUFFIXES):
        return "bin"
    raise UsageError(f"{path}: cannot tell the model format from the name",
                     hint=f"end it in {', '.join(ARPA_SUFFIXES)} (ARPA text) or .lm.bin (PocketSphinx binary)")


def save(lm: BackoffLM, path: str | os.PathLike[str], overwrite: bool = False, header: Sequence[str] = ()) -> None:
    """Write ``lm`` atomically as ARPA text or, for ``.bin``/``.dmp`` names, PocketSphinx's binary format
    (converted by PocketSphinx itself from the ARPA text); ``-``: ARPA on standard output."""
    fmt = model_format(path)
    if fmt == "arpa":
        with atomic_open(path, "w", overwrite) as out:
            write_arpa(lm, out, header)
        return
    import pocketsphinx

    with atomic_path(path, overwrite) as tmp:
        arpa = tmp.with_name(tmp.name + ".arpa")
        try:
            with open(arpa, "w", encoding="utf-8") as out:
                write_arpa(lm, out, header)
            pocketsphinx.set_loglevel("FATAL")
            try:
                model = pocketsphinx.NGramModel(pocketsphinx.Config(), pocketsphinx.LogMath(), str(arpa))
                model.write(str(tmp), pocketsphinx.NGramModel.str_to_type("bin"))
            except (RuntimeError, ValueError) as exc:
                raise LanguageModelError(f"{path}: PocketSphinx could not convert the model: {exc}") from exc
        finally:
            arpa.unlink(missing_ok=True)
