from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from vbcli.cli import cli

FAST = ["--utterances", "1", "--pause", "0.5", "--fps", "2", "--rt60", "0.3"]


def run(*args: str, env: dict[str, str] | None = None):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(cli, ["simulate", *args], env=env)


def test_list_conditions() -> None:
    res = run("--list-conditions")
    assert res.exit_code == 0
    for name in ("NST-1", "NST-2", "VbST-1", "VbST-2", "sample"):
        assert name in res.output
    assert "15.7 deg" in res.output


def test_simulate_prints_mean_aoi_and_writes_bag_and_truth(tmp_path: Path) -> None:
    out = tmp_path / "run" / "NST-2.bag"
    res = run("--condition", "NST-2", *FAST, "--snr", "10", "-o", str(out))
    assert res.exit_code == 0, res.output
    assert "mean |AOI|" in res.output and "deg" in res.output and "SNR 10.00 dB" in res.output
    assert out.is_file() and (tmp_path / "run" / "NST-2.truth" / "clean.wav").is_file()
    # an existing output is not replaced without --overwrite
    res = run("--condition", "NST-2", *FAST, "-o", str(out))
    assert res.exit_code == 1 and "output exists" in res.output


def test_unknown_condition_is_a_usage_error(tmp_path: Path) -> None:
    res = run("--condition", "NST-3", "-o", str(tmp_path / "x.bag"))
    assert res.exit_code == 2 and "NST-3" in res.output


def test_missing_condition_or_output(tmp_path: Path) -> None:
    assert run("-o", str(tmp_path / "x.bag")).exit_code == 2
    assert run("--condition", "NST-1").exit_code == 2


def test_flite_missing_says_how_to_install(tmp_path: Path) -> None:
    res = run("--condition", "NST-1", *FAST, "-o", str(tmp_path / "x.bag"), env={"PATH": "/nonexistent"})
    assert res.exit_code == 1
    assert "apt-get install flite" in res.output and "--speech" in res.output
    assert list(tmp_path.iterdir()) == []


def test_speech_folder_without_audio(tmp_path: Path) -> None:
    empty = tmp_path / "corpus"
    empty.mkdir()
    res = run("--condition", "NST-1", *FAST, "--speech", str(empty), "-o", str(tmp_path / "x.bag"))
    assert res.exit_code == 2 and "no usable audio" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corpus"]


def test_unwritable_output(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = run("--condition", "NST-1", *FAST, "-o", str(blocker / "x.bag"))
    assert res.exit_code == 1 and "file" in res.output


def test_own_corpus_needs_no_flite(tmp_path: Path) -> None:
    import numpy as np
    import soundfile as sf

    corpus = tmp_path / "corpus"
    corpus.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        sf.write(corpus / f"u{i}.wav", 0.1 * rng.standard_normal(12000), 24000)
    (corpus / "wav.scp").write_text("".join(f"spk{i}-u{i} u{i}.wav\n" for i in range(2)))
    (corpus / "text").write_text("spk0-u0 HELLO\nspk1-u1 GO LEFT\n")
    out = tmp_path / "own.bag"
    res = run("--condition", "NST-1", *FAST, "--utterances", "2", "--speech", str(corpus), "-o", str(out),
              env={"PATH": "/nonexistent"})
    assert res.exit_code == 0, res.output
    text = (tmp_path / "own.truth" / "text").read_text().split("\n")
    assert {line.split(maxsplit=1)[1] for line in text if line} == {"HELLO", "GO LEFT"}


def test_split_train_reads_training_sentences(tmp_path: Path) -> None:
    import json

    from vbcli.sim.speech import sentences

    out = tmp_path / "adapt.bag"
    res = run("--condition", "NST-1", *FAST, "--split", "train", "-o", str(out))
    assert res.exit_code == 0, res.output
    material = json.loads((tmp_path / "adapt.truth" / "scene.json").read_text())["sentences"]
    train = {s.id for s in sentences("train")}
    assert material["split"] == "train" and {u["sentence"] for u in material["utterances"]} <= train


def test_split_with_own_speech_or_unknown_split_is_a_usage_error(tmp_path: Path) -> None:
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    res = run("--condition", "NST-1", *FAST, "--split", "train", "--speech", str(corpus), "-o", str(tmp_path / "x.bag"))
    assert res.exit_code == 2 and "own sentences" in res.output
    res = run("--condition", "NST-1", *FAST, "--split", "dev", "-o", str(tmp_path / "y.bag"))
    assert res.exit_code == 2 and "dev" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corpus"]
