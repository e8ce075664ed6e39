"""The sentence pool's split (vbcli/data/sentences.tsv): fixed, disjoint, pronounceable, enforced by every draw."""

from __future__ import annotations

import hashlib
import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

import vbcli
from vbcli.asr.decoders import DecoderSpec, pocketsphinx_paths
from vbcli.asr.lm import lm_words, missing_pronunciations
from vbcli.errors import UsageError
from vbcli.sim import speech
from vbcli.sim.speech import SPLITS, draw_sentences, sentence_pool, sentences

DATA = Path(vbcli.__file__).parent / "data"
# sha256 of the 300 test sentences of vbeam 0.1 (vbcli/data/sentences.txt), joined by newlines, in order:
# every reproduction run so far was drawn from them, by index into this order
V1_POOL_SHA256 = "306fe8d1e9302b2269da7e162df853eb8057b82d1a20c16cf844914f000db9da"


def test_the_test_split_is_vbeam_0_1s_pool_in_its_order() -> None:
    test = sentence_pool("test")
    assert hashlib.sha256("\n".join(test).encode("utf-8")).hexdigest() == V1_POOL_SHA256
    assert [s.style for s in sentences("test")] == ["news"] * 144 + ["command"] * 156
    assert [s.id for s in sentences("test")] == [f"test-{k:04d}" for k in range(1, 301)]
    assert sentence_pool() == test  # the default split is test


def test_train_split_is_large_in_both_styles_and_disjoint_from_test() -> None:
    train = sentences("train")
    assert len(train) >= 1200
    styles = {st: sum(s.style == st for s in train) for st in speech.STYLES}
    assert min(styles.values()) >= 500, styles
    test = {" ".join(lm_words(s.text)) for s in sentences("test")}
    keys = [" ".join(lm_words(s.text)) for s in train]
    assert not test & set(keys)  # no training sentence equals a test sentence after the scoring normalisation
    assert len(set(keys)) == len(keys)
    assert [s.id for s in sentences()] == [s.id for s in sentences("test")] + [s.id for s in train]
    assert len({s.id for s in sentences()}) == len(sentences())


def test_news_sentences_are_of_the_test_splits_length() -> None:
    def mean_words(split: str, style: str) -> float:
        return float(np.mean([len(lm_words(s.text)) for s in sentences(split) if s.style == style]))

    assert abs(mean_words("train", "news") - mean_words("test", "news")) < 1.5


def test_every_word_has_a_pronunciation_and_no_digits() -> None:
    words = {w for s in sentences() for w in lm_words(s.text)}
    assert len(words) > 1400
    assert missing_pronunciations(words, str(pocketsphinx_paths(DecoderSpec())["dict"])) == []
    assert not [s.text for s in sentences() if re.search(r"\d", s.text)]  # flite would read digits its own way


def test_grammar_commands_are_the_grammars_output() -> None:
    spec = importlib.util.spec_from_file_location("make_commands", DATA / "make_commands.py")
    assert spec is not None and spec.loader is not None
    grammar = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(grammar)
    made = grammar.commands(grammar.other_sentences(DATA / "sentences.tsv"))
    assert [s.text for s in sentences("train") if s.source == "grammar"] == made
    assert len(made) == grammar.COUNT


@pytest.mark.parametrize("split", SPLITS)
def test_draws_never_leave_their_split(split: str) -> None:
    ids = {s.id for s in sentences(split)}
    n = len(ids) + 37  # more than the split: cycles through a second permutation
    for seed in range(25):
        drawn = draw_sentences(n, np.random.default_rng(seed), split)
        assert {s.id for s in drawn} <= ids
        assert len({s.id for s in drawn[:len(ids)]}) == len(ids)  # without repetition within a pass


def test_same_seed_same_sentences_as_vbeam_0_1() -> None:
    # the sample preset at seed 1 (make demo) read these four sentences before the pool was split
    rng = np.random.default_rng(np.random.SeedSequence(1).spawn(6)[0])
    assert [s.text for s in draw_sentences(4, rng)] == [
        "Bring me the water glass.", "The ministry of education plans to hire more science teachers.",
        "Go and get the towel.", "Take the plate to the bedroom."]


def test_unknown_split_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="unknown sentence split 'dev'"):
        draw_sentences(1, np.random.default_rng(0), "dev")


def test_a_damaged_pool_file_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    from vbcli.errors import SimulationError

    speech._all_sentences.cache_clear()
    monkeypatch.setattr(speech, "sentences_text", lambda: "id\tsplit\tstyle\tsource\ttext\nx-1\tdev\tnews\tv1\tHi.\n")
    try:
        with pytest.raises(SimulationError, match=r"sentences.tsv: row 2 .* split \(test/train\)"):
            sentences("test")
    finally:
        monkeypatch.undo()
        speech._all_sentences.cache_clear()
