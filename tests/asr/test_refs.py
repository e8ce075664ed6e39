import pytest

from vbcli.asr.refs import (
    Utterance,
    build_references,
    match_hypotheses,
    read_hypotheses,
    read_stm,
    speaker_of,
)
from vbcli.errors import ScoreError


def test_build_references_orders_by_segment_and_takes_speakers():
    text = {"b-2": "two", "a-1": "one"}
    segs = {"a-1": ("rec", 0.5, 1.0), "b-2": ("rec", 0.1, 0.4)}
    utts = build_references(text, segs, {"a-1": "alice", "b-2": "bob"})
    assert [u.id for u in utts] == ["b-2", "a-1"]
    assert utts[1] == Utterance("a-1", "alice", "one", 0.5, 1.0, "rec")
    assert [u.spk for u in build_references(text)] == ["b", "a"]
    assert speaker_of("spk1-utt-7") == "spk1"


def test_mismatched_ids_listed_on_each_side():
    with pytest.raises(ScoreError) as err:
        build_references({"u1": "a", "u2": "b"}, {"u2": ("r", 0, 1), "u3": ("r", 1, 2)}, where="refs/text")
    msg = str(err.value)
    assert "in text but not in segments: u1" in msg and "in segments but not in text: u3" in msg
    with pytest.raises(ScoreError, match="utt2spk"):
        build_references({"u1": "a"}, None, {"u9": "s"})


def test_several_recordings_refused():
    with pytest.raises(ScoreError, match="2 recordings"):
        build_references({"u1": "a", "u2": "b"}, {"u1": ("r1", 0, 1), "u2": ("r2", 0, 1)})


def test_stm(tmp_path):
    stm = tmp_path / "x.stm"
    stm.write_text(
        ";; comment\n"
        "rec1 1 alice 1.50 2.75 <o,f0,female> Hello world\n"
        "rec1 1 bob 0.20 1.00 good morning\n"
        "rec1 1 excluded 3.0 4.0 ignore_time_segment_in_scoring\n"
    )
    utts = read_stm(stm)
    assert [(u.id, u.spk, u.text, u.start_s) for u in utts] == [
        ("bob-rec1-0000020", "bob", "good morning", 0.2),
        ("alice-rec1-0000150", "alice", "Hello world", 1.5),
    ]
    stm.write_text("rec1 1 alice x 2.0 words\n")
    with pytest.raises(ScoreError, match="line 1"):
        read_stm(stm)


def test_hypothesis_files_kaldi_and_trn(tmp_path):
    kaldi = tmp_path / "hyp.txt"
    kaldi.write_text("a-1 hello world\na-2\n")
    assert read_hypotheses(kaldi) == {"a-1": "hello world", "a-2": ""}
    trn = tmp_path / "hyp.trn"
    trn.write_text("hello world (a-1)\n (a-2)\n")
    assert read_hypotheses(trn) == {"a-1": "hello world", "a-2": ""}
    empty = tmp_path / "empty.txt"
    empty.write_text("\n  \n")
    with pytest.raises(ScoreError, match="empty.txt: the hypothesis file is empty"):
        read_hypotheses(empty)
    refs = [Utterance("1", "a", "x"), Utterance("a-2", "a", "y"), Utterance("a-3", "a", "z")]
    hyps, missing = match_hypotheses(refs, {"a-1": "x", "a-2": "y"})  # trn id spk-utt for utt "1"
    assert hyps == ["x", "y", ""] and missing == ["a-3"]
    with pytest.raises(ScoreError, match="match no reference.*zz"):
        match_hypotheses(refs, {"zz": "q"})
