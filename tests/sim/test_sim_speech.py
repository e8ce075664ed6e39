from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from vbcli.errors import MissingToolError, UsageError
from vbcli.sim.speech import corpus_utterances, flite_say, reference_words, sentence_pool


def test_pool_has_about_300_distinct_sentences() -> None:
    pool = sentence_pool()
    assert 280 <= len(pool) <= 340 and len(set(pool)) == len(pool)
    assert any(s.startswith(("Go to", "Bring me")) for s in pool)


def test_reference_words() -> None:
    assert reference_words("Go to the kitchen, please.") == "GO TO THE KITCHEN PLEASE"


def test_flite_reads_at_16k_unit_level() -> None:
    audio = flite_say("Stop right there.", "kal16")
    assert 0.5 < len(audio) / 16000 < 3.0
    assert 0.5 < np.sqrt(np.mean(audio**2)) < 1.0  # unit RMS over the active part, less overall


def test_missing_flite_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(MissingToolError, match="apt-get install flite"):
        flite_say("hello", "slt")


def _tone(path: Path, seconds: float, rate: int = 22050) -> None:
    t = np.arange(int(seconds * rate)) / rate
    sf.write(path, 0.3 * np.sin(2 * np.pi * 300 * t), rate)


def test_kaldi_corpus(tmp_path: Path) -> None:
    _tone(tmp_path / "a.wav", 1.0)
    _tone(tmp_path / "b.wav", 0.5)
    (tmp_path / "wav.scp").write_text(f"spk-a {tmp_path / 'a.wav'}\nspk-b b.wav\nspk-c sox x.wav - |\n")
    (tmp_path / "text").write_text("spk-a hello robot\nspk-b go left\nspk-c never\n")
    utts = corpus_utterances(tmp_path, 3, np.random.default_rng(0))
    assert len(utts) == 3 and {u.text for u in utts} == {"HELLO ROBOT", "GO LEFT"}
    assert all(u.speaker == "spk" for u in utts)
    assert {round(len(u.audio) / 16000, 2) for u in utts} == {1.0, 0.5}  # resampled to 16 kHz


def test_librispeech_corpus(tmp_path: Path) -> None:
    d = tmp_path / "19" / "198"
    d.mkdir(parents=True)
    _tone(d / "19-198-0001.flac", 0.6, 16000)
    (d / "19-198.trans.txt").write_text("19-198-0001 NORTHANGER ABBEY\n")
    utts = corpus_utterances(tmp_path, 1, np.random.default_rng(0))
    assert utts[0].speaker == "19" and utts[0].text == "NORTHANGER ABBEY"


def test_folder_without_audio(tmp_path: Path) -> None:
    (tmp_path / "readme.txt").write_text("nothing")
    with pytest.raises(UsageError, match="no usable audio"):
        corpus_utterances(tmp_path, 2, np.random.default_rng(0))
