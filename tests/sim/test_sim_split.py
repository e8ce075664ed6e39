"""The simulator reads the split it is asked for, and says which sentences it read (truth/scene.json)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from vbcli.errors import UsageError
from vbcli.sim.run import SimResult, simulate
from vbcli.sim.speech import reference_words, sentences, sentences_sha256
from vbcli.take import TRUTH_FILES

from .conftest import tiny_request


def _material(res: SimResult) -> dict:  # type: ignore[type-arg]
    return json.loads((res.truth_dir / TRUTH_FILES["scene"]).read_text())["sentences"]  # type: ignore[no-any-return]


def _texts(res: SimResult) -> dict[str, str]:
    lines = (res.truth_dir / TRUTH_FILES["text"]).read_text().splitlines()
    return dict(line.split(" ", 1) for line in lines)  # type: ignore[misc]


def _check(res: SimResult, split: str) -> None:
    material = _material(res)
    by_id = {s.id: s for s in sentences()}
    assert material["split"] == split and material["sha256"] == sentences_sha256()
    assert material["file"] == "vbcli/data/sentences.tsv"
    texts = _texts(res)
    assert [u["utt"] for u in material["utterances"]] == list(texts)
    for u in material["utterances"]:
        s = by_id[u["sentence"]]
        assert s.split == split and reference_words(s.text) == texts[u["utt"]]
    assert len(material["babble"]) == 12 and all(by_id[b].split == split for b in material["babble"])


def test_a_test_condition_reads_test_sentences_only(tiny_run: SimResult) -> None:
    _check(tiny_run, "test")


def test_the_train_split_reads_training_sentences_only(tmp_path: Path) -> None:
    res = simulate(replace(tiny_request(tmp_path / "adapt.bag", seed=5), split="train"))
    _check(res, "train")


def test_a_split_with_an_own_corpus_is_refused(tmp_path: Path) -> None:
    req = replace(tiny_request(tmp_path / "x.bag"), speech_dir=str(tmp_path), split="train")
    with pytest.raises(UsageError, match="chooses among vbeam's own sentences"):
        simulate(req)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
