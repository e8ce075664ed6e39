"""vbeam adapt: a tiny MAP and MLLR adaptation with the real SphinxTrain tools (no mocks)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from vbcli.asr import adapt as adapt_mod
from vbcli.asr import s3io
from vbcli.asr.adapt import AdaptRequest, adapt, run_tool, tools_available
from vbcli.asr.decoders import DecoderSpec, load_decoder, pocketsphinx_paths
from vbcli.cli import cli
from vbcli.errors import ToolError
from vbcli.fsio import sha256_file
from vbcli.sim.scene import Scene
from vbcli.sim.train import TrainRequest, render_training

MISSING = tools_available()
pytestmark = pytest.mark.skipif(MISSING is not None or shutil.which("flite") is None,
                                reason=f"adaptation needs SphinxTrain, sphinx_fe and flite; missing: "
                                       f"{MISSING or 'flite'} (CI installs them: make install as root)")
BASE = Path(str(pocketsphinx_paths(DecoderSpec())["hmm"]))
DICT = Path(str(pocketsphinx_paths(DecoderSpec())["dict"]))
STAGES = ("base", "data", "features", "bw", "map")


@pytest.fixture(scope="module")
def train(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six flite utterances (about 15 s) in two static poses, two of them noise-free."""
    out = tmp_path_factory.mktemp("adapt") / "train"
    render_training(TrainRequest(utterances=6, seed=2, output=out, scene=replace(Scene(), rt60_s=0.3),
                                 angles_deg=(0.0, 60.0), distances_m=(1.0,)))
    return out


@pytest.fixture(scope="module")
def map_model(train: Path) -> tuple[Path, adapt_mod.AdaptResult]:
    out = train.parent / "model-map"
    return out, adapt(AdaptRequest(takes=(train,), output=out, jobs=2))


def _seen_phones(model: Path) -> set[str]:
    pron: dict[str, list[str]] = {}
    for line in DICT.read_text().splitlines():
        word, *phones = line.split()
        pron.setdefault(word, phones)
    seen = {"SIL"}
    for line in (model / "work/data/transcription").read_text().splitlines():
        for w in line.split()[1:-2]:
            seen.update(pron[w])
    return seen


def test_map_model_is_complete_and_parses(map_model: tuple[Path, adapt_mod.AdaptResult]) -> None:
    model, result = map_model
    assert result.utterances == 6 and result.dropped == 0 and result.reused == ()
    assert sorted(p.name for p in model.iterdir()) == sorted([*adapt_mod.MODEL_FILES, "manifest.json", "work"])
    assert [m.shape for m in s3io.read_gaussians(model / "means")] == [(42, 128, 13)] * 3
    assert [v.shape for v in s3io.read_gaussians(model / "variances")] == [(42, 128, 13)] * 3
    assert s3io.read_tmat(model / "transition_matrices").shape == (42, 3, 4)
    assert s3io.read_sendump(model / "sendump").quantised.shape == (3, 128, 5126)
    assert (model / "mdef").read_bytes() == (BASE / "mdef").read_bytes()


def test_map_changes_the_seen_phones_only(map_model: tuple[Path, adapt_mod.AdaptResult]) -> None:
    model, _ = map_model
    mdef = s3io.read_text_mdef(model / "work/base/mdef.txt")
    seen = _seen_phones(model)
    base = s3io.read_gaussians(BASE / "means")
    new = s3io.read_gaussians(model / "means")
    changed = {mdef.ciphones[cb] for cb in range(42) if any(np.any(b[cb] != n[cb]) for b, n in zip(base, new, strict=True))}
    assert changed == seen
    assert len(seen) < 42  # some phones are not in six sentences: their codebooks stay the base's
    q_base = s3io.read_sendump(BASE / "sendump").quantised
    q_new = s3io.read_sendump(model / "sendump").quantised
    unseen = ~np.isin(np.array(mdef.ciphones)[mdef.senone_phone], sorted(seen))
    # the base's own floor (1e-7) is kept: SphinxTrain's default 1e-5 would change these too
    np.testing.assert_array_equal(q_new[:, :, unseen], q_base[:, :, unseen])
    assert np.any(q_new[:, :, ~unseen] != q_base[:, :, ~unseen])


def test_pocketsphinx_decodes_with_the_adapted_model(map_model: tuple[Path, adapt_mod.AdaptResult],
                                                     train: Path) -> None:
    model, _ = map_model
    utts = json.loads((model / "work/data/utterances.json").read_text())["utterances"]
    clean = next(u for u in utts if u["noisy"] is False)
    pcm, _ = sf.read(str(model / "work/wav" / f"{clean['fileid']}.wav"), dtype="int16")
    hyp = load_decoder(DecoderSpec(hmm=str(model))).decode(pcm)
    ref = next(line.split(" ", 1)[1] for line in (train / "refs/text").read_text().splitlines()
               if line.startswith(clean["utt"] + " "))
    assert len(set(hyp.split()) & set(ref.lower().split())) >= 2, (hyp, ref)


def test_manifest_and_the_score_record(map_model: tuple[Path, adapt_mod.AdaptResult], train: Path,
                                       tmp_path: Path) -> None:
    model, _ = map_model
    doc = json.loads((model / "manifest.json").read_text())
    assert doc["schema"] == "vbeam.adapted-model" and doc["method"] == "map"
    t = doc["training"]
    assert t["utterances"] == 6 and t["speakers"] == {"awb": 1, "kal16": 1, "rms": 2, "slt": 2}
    assert t["noise_free_utterances"] == 2 and t["seeds"] == [2] and len(t["sentence_ids"]) == 6
    assert t["takes"][0]["audio_sha256"] == sha256_file(train / "audio.wav")
    assert doc["files"]["means"] == sha256_file(model / "means")
    assert doc["base_model"]["files"]["sendump"] == sha256_file(BASE / "sendump")
    assert doc["tools"]["sphinxtrain"]["programs"]["bw"]["path"].endswith("bw")
    assert set(doc["cpu_s"]) == set(STAGES) and doc["cpu_s_per_audio_minute"] > 0
    summary = DecoderSpec(hmm=str(model)).describe()["hmm_manifest"]
    assert summary["files"] == doc["files"] and "created" not in summary  # the model, not when it was made
    assert summary["method"] == "map" and summary["utterances"] == 6 and summary["files_match_manifest"]
    out = tmp_path / "score.json"
    res = CliRunner().invoke(cli, ["score", str(train), "--channel", "1", "--hmm", str(model), "-o", str(out),
                                   "-j", "1", "--bootstrap", "100"])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["decoder"]["hmm_manifest"] == summary


def test_rerun_reuses_every_stage_and_redoes_a_damaged_one(map_model: tuple[Path, adapt_mod.AdaptResult],
                                                          train: Path, tmp_path: Path) -> None:
    model, _ = map_model
    copy = tmp_path / "model"
    shutil.copytree(model, copy)
    again = adapt(AdaptRequest(takes=(train,), output=copy, overwrite=True))
    assert again.reused == STAGES
    assert sha256_file(copy / "means") == sha256_file(model / "means")
    mfc = next((copy / "work/mfc").rglob("*.mfc"))
    mfc.write_bytes(mfc.read_bytes()[:-8])
    third = adapt(AdaptRequest(takes=(train,), output=copy, overwrite=True))
    assert "features" not in third.reused
    assert {"base", "data", "bw", "map"} <= set(third.reused)  # the features came out the same again
    mllr = adapt(AdaptRequest(takes=(train,), output=copy, method="mllr", overwrite=True))
    assert mllr.reused == ("base", "data", "features", "bw")
    assert sorted(p.name for p in copy.iterdir()) == sorted([*adapt_mod.MODEL_FILES, "mllr_matrix",
                                                             "manifest.json", "work"])
    base_means = s3io.read_gaussians(BASE / "means")
    new = s3io.read_gaussians(copy / "means")
    assert all(np.any(b != n, axis=(1, 2)).all() for b, n in zip(base_means, new, strict=True))  # MLLR moves every codebook
    assert (copy / "sendump").read_bytes() == (BASE / "sendump").read_bytes()
    assert json.loads((copy / "manifest.json").read_text())["method"] == "mllr"


def test_leave_one_voice_out(train: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["adapt", str(train), "-o", str(tmp_path / "m"), "--method", "mllr",
                                   "--exclude-speaker", "slt", "--exclude-speaker", "rms"])
    assert res.exit_code == 0, res.output
    assert "2 utterances" in res.output and "s per minute of audio" in res.output
    doc = json.loads((tmp_path / "m/manifest.json").read_text())
    assert doc["training"]["speakers"] == {"awb": 1, "kal16": 1}
    assert doc["training"]["excluded_speakers"] == ["rms", "slt"]


def test_cli_refusals(map_model: tuple[Path, adapt_mod.AdaptResult], train: Path, tmp_path: Path) -> None:
    model, _ = map_model
    runner = CliRunner()
    res = runner.invoke(cli, ["adapt", "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "training takes" in res.output
    res = runner.invoke(cli, ["adapt", str(train), "-o", str(model)])
    assert res.exit_code == 1 and "output exists" in res.output
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine/notes.txt").write_text("keep me")
    res = runner.invoke(cli, ["adapt", str(train), "-o", str(tmp_path / "mine"), "--overwrite"])
    assert res.exit_code == 2 and "did not make" in res.output
    assert (tmp_path / "mine/notes.txt").read_text() == "keep me"
    res = runner.invoke(cli, ["adapt", str(tmp_path), "-o", str(tmp_path / "y")])
    assert res.exit_code == 1 and "manifest missing" in res.output
    res = runner.invoke(cli, ["adapt", str(train), "-o", str(tmp_path / "z"), "--method", "mllr", "--tau", "5"])
    assert res.exit_code == 2 and "--tau" in res.output
    res = runner.invoke(cli, ["adapt", str(train), "-o", str(train), "--overwrite"])
    assert res.exit_code == 2 and (train / "take.json").is_file()


def test_words_outside_the_dictionary_drop_the_utterance(train: Path, tmp_path: Path) -> None:
    small = tmp_path / "small.dict"
    first_words = {line.split()[1].lower() for line in (train / "refs/text").read_text().splitlines()}
    small.write_text("".join(line + "\n" for line in DICT.read_text().splitlines()
                             if line.split()[0] not in first_words))  # alternates like "the(2)" stay
    res = CliRunner().invoke(cli, ["adapt", str(train), "-o", str(tmp_path / "m"), "--dict", str(small)])
    assert res.exit_code == 2, res.output and "no usable training utterances" in res.output and "6 dropped" in res.output


def test_a_failing_tool_is_reported_with_its_log(tmp_path: Path) -> None:
    log = tmp_path / "bw.log"
    with pytest.raises(ToolError) as err:
        run_tool("bw", ["-no_such_option", "1"], log)
    text = str(err.value)
    assert "bw failed (exit status" in text and str(log) in text and "no_such_option" in text
    assert log.read_text().startswith("$ ")

