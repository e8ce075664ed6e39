"""vbeam adapt without the tools: what it reads of a take's scene, and a missing tool's message."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import pytest

from vbcli.asr import adapt as adapt_mod
from vbcli.asr.adapt import TakeInput, find_tool, read_scene, warn_test_sentences
from vbcli.errors import MissingToolError, TakeError


def _take(path: Path, scene: dict[str, object]) -> TakeInput:
    (path / "scene.json").write_text(json.dumps(scene))
    return TakeInput(path, path / "audio.wav", "0" * 64, {}, read_scene(path / "scene.json"))


def test_scene_of_a_test_take_and_the_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    test = _take(tmp_path / "a", {"schema": "vbeam.scene", "seed": 7, "condition": "NST-1", "speech": "flite",
                                  "sentences": {"split": "test", "sha256": "ab",
                                                "utterances": [{"utt": "slt-NST1-0001", "sentence": "test-0042"}]}})
    train = _take(tmp_path / "b", {"schema": "vbeam.train-scene", "seed": 3, "sentence_split": "train",
                                   "utterances": [{"utt": "slt-train-00001", "sentence": "train-0007",
                                                   "noisy": False}]})
    assert test.scene is not None and train.scene is not None
    assert test.scene.rows == {"slt-NST1-0001": {"sentence": "test-0042", "noisy": None}}
    assert test.scene.summary["sentence_split"] == "test" and test.scene.summary["seed"] == 7
    assert train.scene.rows["slt-train-00001"] == {"sentence": "train-0007", "noisy": False}
    with caplog.at_level(logging.WARNING, logger="vbcli.asr.adapt"):
        assert warn_test_sentences([test, train]) == [str(tmp_path / "a")]
    assert "simulated from the test sentences" in caplog.text


def test_other_scene_files(tmp_path: Path) -> None:
    assert read_scene(tmp_path / "none.json") is None
    (tmp_path / "x.json").write_text('{"schema": "something.else"}')
    assert read_scene(tmp_path / "x.json") is None
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(TakeError, match="bad.json: not readable JSON"):
        read_scene(tmp_path / "bad.json")


def test_a_missing_tool_names_its_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", os.devnull)
    monkeypatch.setattr(adapt_mod, "SPHINXTRAIN_DIRS", ())
    with pytest.raises(MissingToolError, match="apt-get install sphinxbase-utils"):
        find_tool("sphinx_fe")
    with pytest.raises(MissingToolError, match="apt-get install sphinxtrain"):
        find_tool("map_adapt")
