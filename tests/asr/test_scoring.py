import re
import shutil
import subprocess
from pathlib import Path

import jiwer
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rapidfuzz.distance import Levenshtein

from vbcli.asr.normalise import Normalisation
from vbcli.asr.refs import Utterance
from vbcli.asr.scoring import align, format_pra, score_utterances, trn_lines, wer_percent

SCLITE = shutil.which("sclite") or next(
    (p for p in ("/usr/lib/sctk/bin/sclite",) if Path(p).is_file()), None
)
VOCAB = ["a", "b", "c", "d", "e", "f", "the", "cat", "sat", "on", "mat", "hello", "world"]


def random_pairs(seed: int, count: int = 40):
    rng = np.random.default_rng(seed)
    refs, hyps = [], []
    for i in range(count):
        ref = list(rng.choice(VOCAB, rng.integers(1, 12)))
        hyp = [w for w in ref if rng.random() > 0.15]
        hyp = [str(rng.choice(VOCAB)) if rng.random() < 0.15 else w for w in hyp]
        for _ in range(rng.integers(0, 3)):
            hyp.insert(int(rng.integers(0, len(hyp) + 1)), str(rng.choice(VOCAB)))
        spk = f"s{i % 3}"
        refs.append(Utterance(f"{spk}-u{i:03d}", spk, " ".join(ref)))
        hyps.append(" ".join(hyp))
    return refs, hyps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wer_equals_jiwer(seed):
    refs, hyps = random_pairs(seed)
    score = score_utterances(refs, hyps)
    out = jiwer.process_words([u.text for u in refs], hyps)
    t = score.totals
    assert t.errors == out.substitutions + out.deletions + out.insertions
    assert t.n == out.hits + out.substitutions + out.deletions
    assert t.wer_percent == pytest.approx(100 * jiwer.wer([u.text for u in refs], hyps))
    assert score.jiwer_wer_percent == pytest.approx(t.wer_percent)
    # per-utterance counts add up, and each equals jiwer on that pair alone
    for u, ref, hyp in zip(score.utterances[:10], refs, hyps, strict=False):
        alone = jiwer.process_words(ref.text, hyp)
        assert u.errors == alone.substitutions + alone.deletions + alone.insertions
        assert u.ins - u.dels == alone.insertions - alone.deletions


def test_alignment_prefers_deletion_and_insertion_over_two_substitutions():
    # two shortest alignments: S S, or D C I; sclite (sub 4, ins/del 3) takes the second
    assert align(["a", "b"], ["b", "c"]) == [("D", "a", ""), ("C", "b", "b"), ("I", "", "c")]
    assert align(["a", "b"], ["a", "x"]) == [("C", "a", "a"), ("S", "b", "x")]
    assert align([], ["x"]) == [("I", "", "x")] and align(["x"], []) == [("D", "x", "")]
    score = score_utterances([Utterance("s-1", "s", "a b")], ["b c"])
    assert (score.totals.sub, score.totals.dels, score.totals.ins) == (0, 1, 1)
    assert score.totals.wer_percent == pytest.approx(100 * jiwer.wer("a b", "b c"))


def test_normalisation_applies_to_both_sides():
    refs = [Utterance("a-1", "a", "The CAT, sat <unk> on 2 mats.")]
    score = score_utterances(refs, ["the cat sat on two mats [noise]"], Normalisation(spell_numbers=True))
    assert score.totals.errors == 0 and score.totals.n == 6
    score = score_utterances(refs, ["the cat sat on two mats"], Normalisation(spell_numbers=False))
    assert (score.totals.sub, score.totals.errors) == (1, 1)


def test_empty_reference_and_hypothesis_counted():
    refs = [Utterance("a-1", "a", "hello world"), Utterance("a-2", "a", ""), Utterance("b-3", "b", "yes")]
    score = score_utterances(refs, ["hello world", "oh no", ""])
    t = score.totals
    assert (t.n, t.ins, t.dels, t.empty_references, t.empty_hypotheses) == (3, 2, 1, 1, 1)
    assert t.wer_percent == pytest.approx(100 * 3 / 3)
    assert t.wer_percent == pytest.approx(100 * jiwer.wer(["hello world", "", "yes"], ["hello world", "oh no", ""]))
    # all references empty: jiwer 4 reports the number of insertions as the "WER"
    only = score_utterances([Utterance("a-2", "a", "")], ["oh no"])
    assert only.totals.wer_percent == pytest.approx(100 * jiwer.process_words([""], ["oh no"]).wer) == 200.0
    assert wer_percent(0, 0, 0) == 0.0


def test_per_speaker_table():
    refs = [Utterance("a-1", "a", "x y"), Utterance("b-1", "b", "x y z w"), Utterance("a-2", "a", "x y")]
    score = score_utterances(refs, ["x", "x y z w", "x y q"])
    assert score.speakers["a"].n == 4 and score.speakers["a"].errors == 2
    assert score.speakers["a"].wer_percent == 50.0 and score.speakers["b"].wer_percent == 0.0


def test_pra_layout():
    score = score_utterances([Utterance("a-u1", "a", "the cat sat on the mat")], ["the cat sat on a mat mat"])
    pra = format_pra(score.utterances)
    assert "id: (a-u1)" in pra and "Scores: (#C #S #D #I) 5 1 0 1" in pra
    ref_line = next(line for line in pra.splitlines() if line.startswith("REF:"))
    hyp_line = next(line for line in pra.splitlines() if line.startswith("HYP:"))
    assert len(ref_line.split()) == len(hyp_line.split())


def sclite_counts(workdir: Path, ref: str, hyp: str) -> dict[str, int]:
    (workdir / "ref.trn").write_text(ref)
    (workdir / "hyp.trn").write_text(hyp)
    out = subprocess.run(
        [SCLITE, "-r", str(workdir / "ref.trn"), "trn", "-h", str(workdir / "hyp.trn"), "trn", "-i", "rm",
         "-o", "rsum", "stdout"],
        capture_output=True, text=True, check=True,
    ).stdout
    row = next(line for line in out.splitlines() if re.match(r"\s*\|\s*Sum\s*\|", line))
    nums = [int(x) for x in re.findall(r"\d+", row)]
    snt, wrd, cor, sub, dele, ins, err = nums[:7]
    return {"utts": snt, "n": wrd, "cor": cor, "sub": sub, "del": dele, "ins": ins, "err": err}


@pytest.mark.skipif(SCLITE is None, reason="NIST sclite not found (Debian package sctk, /usr/lib/sctk/bin/sclite)")
@pytest.mark.parametrize("seed", [3, 4, 5, 6])
def test_trn_export_gives_sclite_counts(tmp_path, seed):
    refs, hyps = random_pairs(seed, count=30)
    refs.append(Utterance("s9-empty", "s9", "hello"))  # an empty hypothesis
    hyps.append("")
    score = score_utterances(refs, hyps)
    counts = sclite_counts(tmp_path, *trn_lines(score.utterances))
    t = score.totals
    assert counts == {"utts": t.utterances, "n": t.n, "cor": t.cor, "sub": t.sub, "del": t.dels, "ins": t.ins,
                      "err": t.errors}


def test_long_pairs_fall_back_to_jiwer_alignment(monkeypatch):
    import vbcli.asr.scoring as scoring

    refs, hyps = random_pairs(7, count=20)
    exact = score_utterances(refs, hyps)
    monkeypatch.setattr(scoring, "MAX_DP_CELLS", 0)
    fallback = score_utterances(refs, hyps)
    assert fallback.totals.errors == exact.totals.errors and fallback.totals.n == exact.totals.n
    assert all(len(u.alignment) == u.cor + u.sub + u.dels + u.ins for u in fallback.utterances)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from("abcd"), max_size=9), st.lists(st.sampled_from("abcd"), max_size=9))
def test_align_is_a_shortest_alignment(ref, hyp):
    steps = align(ref, hyp)
    assert [r for op, r, _ in steps if op != "I"] == ref
    assert [h for op, _, h in steps if op != "D"] == hyp
    assert all((r == h) == (op == "C") for op, r, h in steps if op in "CS")
    errors = sum(op != "C" for op, _, _ in steps)
    assert errors == Levenshtein.distance(ref, hyp)
