"""``vbeam lm``: exit codes, outputs never replaced without --overwrite, what it prints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from vbcli.asr.lm import read_arpa, task_model
from vbcli.cli import cli


def lm_cli(*args: str):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(cli, ["lm", *args])


def test_cli_builds_a_binary_model_and_reports_the_test_split(tmp_path: Path) -> None:
    import pocketsphinx

    out = tmp_path / "task.lm.bin"
    res = lm_cli("-o", str(out))
    assert res.exit_code == 0, res.output
    assert "PocketSphinx binary" in res.output and "train split" in res.output
    assert "test split: 300 sentences" in res.output and " 0 OOV (0.00 %)" in res.output
    ps = pocketsphinx.NGramModel(pocketsphinx.Config(), pocketsphinx.LogMath(), str(out))
    assert ps.size() == 3  # the order
    assert ps.prob(["bedroom", "the", "to"]) * math.log10(1.0001) == pytest.approx(
        task_model().lm.score("bedroom", ["to", "the"]), abs=1e-4)
    before = out.read_bytes()
    res = lm_cli("-o", str(out))
    assert res.exit_code == 1 and "output exists" in res.output and out.read_bytes() == before
    res = lm_cli("-o", str(out), "--vocab", "train", "--overwrite")
    assert res.exit_code == 0 and " 0 OOV" not in res.output and out.read_bytes() != before


def test_cli_from_text_warns_of_test_sentences_and_unpronounceable_words(tmp_path: Path) -> None:
    text = tmp_path / "train.txt"
    text.write_text("Take the plate to the bedroom.\n\nGo to the zzyzx.\n")
    out = tmp_path / "t.arpa"
    res = lm_cli("-o", str(out), "--text", str(text), "--vocab", "train")
    assert res.exit_code == 0, res.output
    assert "trained on 2 sentences" in res.output
    assert "1 training sentences are test sentences" in res.output
    assert "1 words have no pronunciation" in res.output and "zzyzx" in res.output
    assert read_arpa(out).vocabulary == ("</s>", "bedroom", "go", "plate", "take", "the", "to", "zzyzx")
    mini = tmp_path / "mini.dict"
    mini.write_text("go G OW\nthe DH AH\nthe(2) DH IY\n")
    res = lm_cli("-o", str(tmp_path / "u.arpa"), "--text", str(text), "--vocab", "train", "--dict", str(mini))
    assert res.exit_code == 0 and "5 words have no pronunciation" in res.output


def test_cli_arpa_on_stdout() -> None:
    res = CliRunner().invoke(cli, ["lm", "-o", "-", "--order", "2"])
    assert res.exit_code == 0, res.stderr
    assert "\\data\\\nngram 1=" in res.stdout and "ngram 3" not in res.stdout
    assert "wrote -" in res.stderr


def test_cli_usage_errors(tmp_path: Path) -> None:
    res = lm_cli("-o", str(tmp_path / "model.xyz"))
    assert res.exit_code == 2 and "cannot tell the model format" in res.output
    res = lm_cli("-o", str(tmp_path / "m.arpa"), "--text", str(tmp_path / "missing.txt"))
    assert res.exit_code == 2 and "missing.txt: training text not found" in res.output
    empty = tmp_path / "empty.txt"
    empty.write_text("...\n")
    res = lm_cli("-o", str(tmp_path / "m.arpa"), "--text", str(empty))
    assert res.exit_code == 2 and "no sentences" in res.output
    assert lm_cli("-o", str(tmp_path / "m.arpa"), "--vocab", "all").exit_code == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.txt"]

