"""The task language model: correct Kneser-Ney, ARPA that sums to one, no test n-gram, loads in PocketSphinx."""

from __future__ import annotations

import io
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from tests.asr.speech import needs_flite, synth
from vbcli.asr.lm import (
    BOS,
    EOS,
    BackoffLM,
    build,
    evaluate,
    lm_words,
    read_arpa,
    save,
    split_perplexity,
    task_model,
    write_arpa,
)
from vbcli.errors import LanguageModelError, UsageError
from vbcli.sim.speech import sentences

# --------------------------------------------------------------------------- a direct, slow reference


class Reference:
    """Interpolated modified Kneser-Ney computed from its definition, straight from the sentences."""

    def __init__(self, sents: Sequence[Sequence[str]], vocab: set[str], order: int) -> None:
        self.padded = [(BOS, *s, EOS) for s in sents]
        self.vocab = sorted((vocab | {w for s in sents for w in s} | {EOS}) - {BOS})
        self.order = order
        self.seen = [{p[i:i + n] for p in self.padded for i in range(len(p) - n + 1)} for n in range(1, order + 1)]
        self.disc = [self._discounts(n) for n in range(1, order + 1)]

    def raw(self, g: tuple[str, ...]) -> int:
        n = len(g)
        return sum(p[i:i + n] == g for p in self.padded for i in range(len(p) - n + 1))

    def adjusted(self, g: tuple[str, ...]) -> int:
        if g == (BOS,):
            return 0
        if len(g) == self.order or g[0] == BOS:
            return self.raw(g)
        return len({x for x in [BOS, *self.vocab] if (x, *g) in self.seen[len(g)]})

    def _discounts(self, n: int) -> tuple[float, float, float]:
        cc = Counter(self.adjusted(g) for g in self.seen[n - 1])
        t = [cc[k] for k in (1, 2, 3, 4)]
        y = t[0] / (t[0] + 2 * t[1])
        return 1 - 2 * y * t[1] / t[0], 2 - 3 * y * t[2] / t[1], 3 - 4 * y * t[3] / t[2]

    def d(self, n: int, a: int) -> float:
        return 0.0 if a == 0 else self.disc[n - 1][min(a, 3) - 1]

    def p(self, w: str, h: tuple[str, ...]) -> float:
        h = h[len(h) - self.order + 1:] if self.order > 1 else ()
        n = len(h) + 1
        counts = {x: self.adjusted((*h, x)) for x in self.vocab}
        total = sum(counts.values())
        lower = self.p(w, h[1:]) if h else 1.0 / len(self.vocab)
        if total == 0:
            return lower
        gamma = sum(self.d(n, a) for a in counts.values()) / total
        return max(counts[w] - self.d(n, counts[w]), 0.0) / total + gamma * lower


def toy_corpus(seed: int = 0, n: int = 300) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    words = [f"w{k}" for k in range(60)]
    weights = 1.0 / np.arange(1, 61) ** 1.5
    weights /= weights.sum()
    return [list(rng.choice(words, int(rng.integers(1, 8)), p=weights)) for _ in range(n)]


def round_trip(lm: BackoffLM, tmp_path: Path) -> BackoffLM:
    path = tmp_path / "m.arpa"
    save(lm, path, overwrite=True)
    return read_arpa(path)


def histories(lm: BackoffLM) -> list[tuple[str, ...]]:
    return [()] + [g for n in range(lm.order - 1) for g in lm.logprob[n] if g[-1] != EOS]


def test_arpa_log_probabilities_equal_the_direct_computation(tmp_path: Path) -> None:
    sents = toy_corpus()
    extra = {"never", "seen"}
    ref = Reference(sents, extra, 3)
    lm = build(sents, extra, 3)
    assert all(d.estimated for d in lm.discounts)  # this corpus has every count of counts: modified KN proper
    assert [x for d in lm.discounts for x in (d.d1, d.d2, d.d3)] == pytest.approx([x for d in ref.disc for x in d])
    arpa = round_trip(lm, tmp_path)
    assert arpa.vocabulary == tuple(ref.vocab)
    rng = np.random.default_rng(1)
    queries = [(g[-1], g[:-1]) for n in range(3) for g in list(lm.logprob[n])[:60] if g != (BOS,)]
    queries += [(str(rng.choice(ref.vocab)), (BOS, str(rng.choice(ref.vocab)))) for _ in range(40)]
    queries += [(str(rng.choice(ref.vocab)), tuple(str(w) for w in rng.choice(ref.vocab, 2))) for _ in range(80)]
    queries += [("never", ("w0", "w1")), ("seen", ()), (EOS, ("never",))]
    for w, h in queries:
        assert arpa.score(w, h) == pytest.approx(math.log10(ref.p(w, h)), abs=5e-6), (w, h)


def test_every_history_sums_to_one(tmp_path: Path) -> None:
    lm = round_trip(build(toy_corpus(2, 150), {"extra"}, 3), tmp_path)
    hs = histories(lm) + [("extra",), ("extra", "w1"), ("w3", "extra")]  # and some never seen
    for h in hs:
        total = sum(10 ** lm.score(w, h) for w in lm.vocabulary)
        assert total == pytest.approx(1.0, abs=2e-5), h


def test_small_corpora_fall_back_to_one_discount_and_still_sum_to_one(tmp_path: Path) -> None:
    lm = build([["go", "left"], ["go", "right"], ["stop"]], {"wait"}, 3)
    assert not any(d.estimated for d in lm.discounts)
    arpa = round_trip(lm, tmp_path)
    for h in histories(arpa):
        assert sum(10 ** arpa.score(w, h) for w in arpa.vocabulary) == pytest.approx(1.0, abs=2e-5), h


def test_unigram_model_and_perplexity() -> None:
    lm = build([["a", "b"], ["a"]], order=1)
    # adjusted = raw counts: a 2, b 1, </s> 2 (total 5); one discount (a single count of 1): D = 0.5
    p_a = (2 - 0.5) / 5 + (3 * 0.5 / 5) / 3
    assert 10 ** lm.score("a", ["b"]) == pytest.approx(p_a)
    ppl = evaluate(lm, [["a", "zz"]])
    assert (ppl.words, ppl.oov, ppl.sentences) == (2, 1, 1)
    assert ppl.log10_prob == pytest.approx(lm.score("a", []) + lm.score(EOS, []))
    assert ppl.perplexity == pytest.approx(10 ** (-ppl.log10_prob / 2))


def test_bad_training_input() -> None:
    with pytest.raises(LanguageModelError, match="no training sentences"):
        build([])
    with pytest.raises(LanguageModelError, match="not a plain word"):
        build([["go", "<s>"]])
    with pytest.raises(UsageError, match="order 0"):
        build([["go"]], order=0)


def test_read_arpa_errors(tmp_path: Path) -> None:
    with pytest.raises(LanguageModelError, match="not found"):
        read_arpa(tmp_path / "none.arpa")
    (tmp_path / "a.arpa").write_text("hello\n")
    with pytest.raises(LanguageModelError, match="no \\\\data\\\\ section"):
        read_arpa(tmp_path / "a.arpa")
    (tmp_path / "b.arpa").write_text("\\data\\\nngram 1=3\n\n\\1-grams:\n-1 a\n-1 </s>\n\n\\end\\\n")
    with pytest.raises(LanguageModelError, match="do not match"):
        read_arpa(tmp_path / "b.arpa")
    (tmp_path / "c.bin").write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(LanguageModelError, match="not an ARPA text file"):
        read_arpa(tmp_path / "c.bin")


# --------------------------------------------------------------------------- the task model


@pytest.fixture(scope="module")
def task_arpa(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BackoffLM]:
    task = task_model()
    path = tmp_path_factory.mktemp("lm") / "task.arpa"
    save(task.lm, path, header=task.header)
    return path, read_arpa(path)


def model_ngrams(lm: BackoffLM) -> set[tuple[str, ...]]:
    return {g for n in range(1, lm.order) for g in lm.logprob[n]}


def padded_ngrams(texts: list[str], order: int) -> set[tuple[str, ...]]:
    out = set()
    for t in texts:
        p = (BOS, *lm_words(t), EOS)
        out |= {p[i:i + n] for n in range(2, order + 1) for i in range(len(p) - n + 1)}
    return out


def test_no_test_ngram_leaks_into_the_task_model(task_arpa: tuple[Path, BackoffLM]) -> None:
    _, lm = task_arpa
    train = padded_ngrams([s.text for s in sentences("train")], 3)
    test_only = padded_ngrams([s.text for s in sentences("test")], 3) - train
    assert len(test_only) > 1000  # the check below has something to catch
    assert model_ngrams(lm) <= train  # every n-gram of order >= 2 occurs in a training sentence
    assert not model_ngrams(lm) & test_only
    # the check catches a model that saw the test split
    leaky = build([lm_words(s.text) for s in sentences()], order=3)
    assert model_ngrams(leaky) - train


def test_vocabulary_closed_over_the_pool_has_no_test_oov(task_arpa: tuple[Path, BackoffLM]) -> None:
    _, lm = task_arpa
    ppl = evaluate(lm, [lm_words(s.text) for s in sentences("test")])
    assert ppl.oov == 0 and ppl.words == sum(len(lm_words(s.text)) for s in sentences("test"))
    assert 5 < ppl.perplexity < 500
    # the words that only test sentences have are in the model, as unigrams only
    train_words = {w for s in sentences("train") for w in lm_words(s.text)}
    test_only = {w for s in sentences("test") for w in lm_words(s.text)} - train_words
    assert test_only and test_only <= set(lm.vocabulary)
    assert not any(set(g) & test_only for g in model_ngrams(lm))


def test_a_training_vocabulary_has_the_test_splits_oov_words() -> None:
    lm = task_model(vocabulary="train").lm
    train_words = {w for s in sentences("train") for w in lm_words(s.text)}
    expected = sum(w not in train_words for s in sentences("test") for w in lm_words(s.text))
    ppl = split_perplexity(lm)
    assert ppl.oov == expected > 0


def test_task_model_histories_sum_to_one(task_arpa: tuple[Path, BackoffLM]) -> None:
    _, lm = task_arpa
    hs = histories(lm)
    rng = np.random.default_rng(3)
    for i in rng.choice(len(hs), 25, replace=False):
        h = hs[int(i)]
        assert sum(10 ** lm.score(w, h) for w in lm.vocabulary) == pytest.approx(1.0, abs=2e-5), h


def test_pocketsphinx_reads_the_model_with_the_same_probabilities(task_arpa: tuple[Path, BackoffLM],
                                                                    tmp_path: Path) -> None:
    import pocketsphinx

    path, lm = task_arpa
    binary = tmp_path / "task.lm.bin"
    save(read_arpa(path), binary)
    rng = np.random.default_rng(4)
    vocab = list(lm.vocabulary)
    queries = [(str(rng.choice(vocab)), [BOS if rng.random() < 0.3 else str(rng.choice(vocab)),
                                         str(rng.choice(vocab))]) for _ in range(300)]
    queries += [(g[-1], list(g[:-1])) for g in list(lm.logprob[2])[:100]]
    to_log10 = math.log10(1.0001)  # PocketSphinx's log base
    for model_path in (path, binary):
        ps = pocketsphinx.NGramModel(pocketsphinx.Config(), pocketsphinx.LogMath(), str(model_path))
        for w, h in queries:
            assert ps.prob([w, *reversed(h)]) * to_log10 == pytest.approx(lm.score(w, h), abs=1e-4), (w, h)


@needs_flite
def test_pocketsphinx_decodes_with_the_task_model(task_arpa: tuple[Path, BackoffLM], tmp_path: Path) -> None:
    from vbcli.asr.decoders import DecoderSpec, load_decoder

    path, _ = task_arpa
    decoder = load_decoder(DecoderSpec(lm=str(path)))
    audio = synth("Take the plate to the bedroom.", tmp_path, "kal16")
    pcm = np.round(np.clip(audio / np.max(np.abs(audio)) * 0.5, -1, 1) * 32767).astype(np.int16)
    assert decoder.decode(pcm) == "take the plate to the bedroom"


def test_arpa_header_comes_before_the_data() -> None:
    out = io.StringIO()
    write_arpa(build([["hi"]], order=2), out, header=["built by a test"])
    text = out.getvalue()
    assert text.startswith("built by a test\n\n\\data\\\nngram 1=3\nngram 2=2\n")
    assert "-99.000000\t<s>\t" in text and text.endswith("\\end\\\n")
