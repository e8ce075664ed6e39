import csv
import importlib.util
import io
import json
import sys

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from tests.asr.speech import FLITE, make_take, speech_corpus, write_refs
from vbcli.cli import cli
from vbcli.take import Take

ROWS = [("alice-001", "hello world", 0.2, 0.9), ("alice-002", "good morning to you", 1.2, 2.0),
        ("bob-003", "the cat sat", 2.3, 2.9)]
PRINT_THE = f"{sys.executable} -c \"print('the cat')\" {{wav}}"


def run(*args, input=None):
    result = CliRunner().invoke(cli, [str(a) for a in args], input=input, catch_exceptions=False)
    return result


@pytest.fixture()
def take(tmp_path):
    """A 4-channel take of 3.2 s with refs (no real speech) and a beam."""
    rng = np.random.default_rng(0)
    audio = 0.05 * rng.standard_normal((4, 51200))
    return make_take(tmp_path / "NST-1", audio, ROWS, beams={"ds-aoi": audio[0]})


@pytest.fixture(scope="module")
def speech_take(tmp_path_factory):
    if FLITE is None:
        pytest.skip("flite is not installed (Debian package flite): no synthetic speech")
    root = tmp_path_factory.mktemp("speech")
    signal, rows = speech_corpus(root)
    return make_take(root / "VbST-1", np.stack([signal, 0.5 * signal]), rows, beams={"ds-aoi": signal})


def write_hyp(path, lines):
    path.write_text("".join(f"{u} {t}\n" for u, t in lines))
    return path


def test_score_take_beam_with_pocketsphinx(speech_take):
    res = run("score", speech_take, "--beam", "ds-aoi", "-j", "1")
    assert res.exit_code == 0, res.output
    assert "WER" in res.output and "alice" in res.output
    doc = json.loads((speech_take / "scores/ds-aoi.json").read_text())
    assert doc["schema"] == "vbeam.score" and doc["version"] == "1.1"
    assert doc["system"] == "ds-aoi" and doc["condition"] == "VbST-1" and doc["reliable"] is True
    assert doc["decoder"]["name"] == "pocketsphinx" and doc["decoder"]["hmm"].endswith("en-us")
    assert doc["totals"]["wer_percent"] <= 25.0
    assert doc["ci"]["low_percent"] <= doc["totals"]["wer_percent"] <= doc["ci"]["high_percent"]
    assert {u["id"] for u in doc["utterances"]} == {"alice-001", "alice-002", "bob-003"}
    assert len(doc["audio"]["sha256"]) == 64
    take = Take.open(speech_take)
    stream = take.manifest.streams.scores["ds-aoi"]
    assert stream.wer == pytest.approx(doc["totals"]["wer_percent"] / 100) and stream.words == 32
    assert take.manifest.provenance[-1].command == "score"
    again = run("score", speech_take, "--beam", "ds-aoi")
    assert again.exit_code == 1 and "output exists" in again.output


def test_score_channel_with_command_decoder(take):
    res = run("score", take, "--channel", "2", "--decoder", "command", "--command", PRINT_THE, "-j", "1")
    assert res.exit_code == 0, res.output
    doc = json.loads((take / "scores/ch2.json").read_text())
    assert doc["audio"]["channel"] == 2
    assert [u["hyp"] for u in doc["utterances"]] == ["the cat"] * 3
    # hello world / good morning to you / the cat sat: 2 S, 2 S + 2 D, 1 D
    assert (doc["totals"]["sub"], doc["totals"]["del"], doc["totals"]["ins"]) == (4, 3, 0)
    assert set(Take.open(take).manifest.streams.scores) == {"ch2"}


def test_score_wav_with_refs_to_stdout_and_stdin(tmp_path):
    wav = tmp_path / "x.wav"
    sf.write(str(wav), np.zeros(3 * 16000), 16000, subtype="PCM_16")
    write_refs(tmp_path / "refs", ROWS)
    res = run("score", wav, "--refs", tmp_path / "refs", "--decoder", "command", "--command", PRINT_THE,
              "-j", "1", "-o", "-")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["totals"]["words"] == 9 and doc["system"] == "x"
    res = run("score", "-", "--refs", tmp_path / "refs", "--decoder", "command", "--command", PRINT_THE,
              "-j", "1", "-o", "-", input=wav.read_bytes())
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["totals"] == doc["totals"]


def test_hyp_file_with_plain_refs_with_or_without_audio(tmp_path):
    wav = tmp_path / "meeting.wav"
    sf.write(str(wav), np.zeros((3 * 16000, 4)), 16000, subtype="PCM_16")  # 4 channels: none is decoded
    write_refs(tmp_path / "refs", ROWS)
    hyp = write_hyp(tmp_path / "kaldi.txt", [("alice-001", "hello world"), ("alice-002", "good morning"),
                                              ("bob-003", "the cat sat")])
    res = run("score", wav, "--decoder", "hyp", "--hyp", hyp, "--refs", tmp_path / "refs", "-o", "-")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["system"] == "kaldi" and (doc["totals"]["words"], doc["totals"]["errors"]) == (9, 2)
    assert doc["audio"]["path"] == str(wav) and doc["audio"]["channels"] == 4 and "channel" not in doc["audio"]
    assert len(doc["audio"]["sha256"]) == 64 and doc["audio"]["samples"] == 3 * 16000
    res = run("score", "--decoder", "hyp", "--hyp", hyp, "--refs", tmp_path / "refs", "-o", "-")
    assert res.exit_code == 0, res.output
    alone = json.loads(res.output)
    assert alone["totals"] == doc["totals"] and alone["audio"] == {}
    res = run("score", tmp_path / "missing.wav", "--decoder", "hyp", "--hyp", hyp, "--refs", tmp_path / "refs")
    assert res.exit_code == 1 and "missing.wav: audio file not found" in res.output


def test_speaker_scores_one_speakers_utterances_and_the_parts_merge(tmp_path):
    write_refs(tmp_path / "refs", ROWS)
    hyp = write_hyp(tmp_path / "hyp.txt", [("alice-001", "hello word"), ("alice-002", "good morning to you"),
                                            ("bob-003", "the cat")])
    parts = []
    for spk, words, errors in (("alice", 6, 1), ("bob", 3, 1)):
        res = run("score", "--decoder", "hyp", "--hyp", hyp, "--refs", tmp_path / "refs", "--speaker", spk,
                  "--trn", tmp_path / spk, "-o", tmp_path / f"{spk}.json")
        assert res.exit_code == 0, res.output
        doc = json.loads((tmp_path / f"{spk}.json").read_text())
        assert (doc["totals"]["words"], doc["totals"]["errors"]) == (words, errors)
        assert [u["spk"] for u in doc["utterances"]] == [spk] * doc["totals"]["utterances"]
        assert doc["references"]["speakers"] == [spk]
        parts.append((tmp_path / spk / "hyp.trn").read_text())
    merged = tmp_path / "merged.trn"
    merged.write_text("".join(parts))  # per-speaker decodes merged back into one score of every utterance
    res = run("score", "--decoder", "hyp", "--hyp", merged, "--refs", tmp_path / "refs", "-o", "-")
    doc = json.loads(res.output)
    assert (doc["totals"]["words"], doc["totals"]["errors"], doc["totals"]["missing_hypotheses"]) == (9, 2, 0)
    assert "speakers" not in doc["references"]
    res = run("score", "--decoder", "hyp", "--hyp", hyp, "--refs", tmp_path / "refs", "--speaker", "carol")
    assert res.exit_code == 2
    assert "--speaker carol: no utterance of that speaker in" in res.output and "alice, bob" in res.output


def test_an_empty_hypothesis_file_is_an_error(take, tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("")
    res = run("score", take, "--decoder", "hyp", "--hyp", empty)
    assert res.exit_code == 1 and "the hypothesis file is empty" in res.output
    assert not (take / "scores").exists()


def test_details_and_trn_with_hyp_file(take, tmp_path):
    hyp = write_hyp(tmp_path / "hyp.txt", [("alice-001", "hello word"), ("bob-003", "the cat sat down")])
    res = run("score", take, "--decoder", "hyp", "--hyp", hyp, "--system", "kaldi", "--details",
              "--trn", tmp_path / "trn")
    assert res.exit_code == 0, res.output
    assert "Scores: (#C #S #D #I) 1 1 0 0" in res.output and "REF:" in res.output
    doc = json.loads((take / "scores/kaldi.json").read_text())
    t = doc["totals"]
    assert (t["sub"], t["del"], t["ins"], t["empty_hypotheses"], t["missing_hypotheses"]) == (1, 4, 1, 1, 1)
    assert doc["utterances"][0]["alignment"][1] == ["S", "world", "word"]
    assert (tmp_path / "trn/ref.trn").read_text().splitlines()[0] == "hello world (alice-001)"
    assert (tmp_path / "trn/hyp.trn").read_text().splitlines()[1] == " (alice-002)"


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--decoder", "nope"], 2, "Invalid value for '--decoder'"),
        (["--decoder", "vosk", "--model", "."], 1, "vosk package, which is not installed"),
        (["--decoder", "faster-whisper", "--model", "."], 1, "faster-whisper package, which is not installed"),
        (["--beam", "ds-aoi", "--hmm", "/nonexistent/hmm"], 1, "acoustic model directory not found"),
        ([], 2, "--beam NAME (beams: ds-aoi) or --channel N"),
        (["--beam", "mvdr"], 2, "no beam 'mvdr' (beams: ds-aoi)"),
        (["--beam", "ds-aoi", "--channel", "1"], 2, "not both"),
        (["--channel", "9", "--decoder", "command", "--command", PRINT_THE], 1, "there is no channel 9"),
    ],
)
def test_bad_usage(take, args, code, message):
    for name, package in (("vosk", "vosk"), ("faster-whisper", "faster_whisper")):
        if name in args and importlib.util.find_spec(package) is not None:
            pytest.skip(f"{package} is installed here: the 'not installed' message cannot be shown")
    res = run("score", take, *args)
    assert res.exit_code == code, res.output
    assert message in res.output


def test_mismatched_ids_and_late_segments(take, tmp_path):
    refs = tmp_path / "refs"
    write_refs(refs, ROWS)
    (refs / "text").write_text("alice-001 hello world\nalice-002 good morning\nzed-9 extra\n")
    res = run("score", take, "--channel", "1", "--refs", refs, "--decoder", "command", "--command", PRINT_THE)
    assert res.exit_code == 1
    assert "in text but not in segments: zed-9" in res.output and "in segments but not in text: bob-003" in res.output
    write_refs(refs, [*ROWS[:2], ("bob-003", "late", 3.0, 4.5)])
    res = run("score", take, "--channel", "1", "--refs", refs, "--decoder", "command", "--command", PRINT_THE)
    assert res.exit_code == 1 and "end after the audio (3.200 s): bob-003 (4.500 s)" in res.output


def scores_for(tmp_path, name, errors_per_utt):
    """A score JSON from the hyp decoder: utterance i gets errors_per_utt[i] substitutions."""
    rows = [(f"spk{i % 3}-{i:03d}", "one two three four five", 0.1 * i, 0.1 * i + 0.05) for i in range(30)]
    write_refs(tmp_path / "refs", rows)
    hyps = [(u, " ".join(["x"] * k + ["one", "two", "three", "four", "five"][k:])) for (u, *_), k in
            zip(rows, errors_per_utt, strict=True)]
    hyp = write_hyp(tmp_path / f"{name}.hyp", hyps)
    out = tmp_path / f"{name}.json"
    res = run("score", "--refs", tmp_path / "refs", "--decoder", "hyp", "--hyp", hyp, "--system", name, "-o", out)
    assert res.exit_code == 0, res.output
    return out


def test_compare(tmp_path):
    rng = np.random.default_rng(4)
    worse = rng.integers(1, 4, 30)
    a = scores_for(tmp_path, "beamformit", worse)
    b = scores_for(tmp_path, "ds-aoi", np.maximum(worse - 1, 0))
    for args in (["compare", a, b], ["score", "--compare", a, b]):
        res = run(*args, "-o", tmp_path / "cmp.json", "--overwrite")
        assert res.exit_code == 0, res.output
        assert "beamformit" in res.output and "ds-aoi" in res.output
    cmp = json.loads((tmp_path / "cmp.json").read_text())[0]
    assert cmp["paired_bootstrap"]["prob_b_better"] > 0.999
    assert cmp["relative_change_percent"] < 0 and cmp["mapsswe"]["p_value"] < 1e-6
    assert cmp["sign_test"]["b_better"] == 30 and cmp["sign_test"]["p_value"] < 1e-6
    doc = json.loads(b.read_text())
    doc["utterances"] = doc["utterances"][1:]  # a score of fewer utterances, its totals theirs
    utts = doc["utterances"]
    doc["totals"]["wer_percent"] = 100 * sum(u["errors"] for u in utts) / sum(u["n"] for u in utts)
    b.write_text(json.dumps(doc))
    res = run("compare", a, b)
    assert res.exit_code == 1 and "only in" in res.output and "spk0-000" in res.output


def test_report(tmp_path):
    rng = np.random.default_rng(5)
    base = rng.integers(1, 4, 30)
    files = []
    for cond, shift in (("NST-1", 0), ("VbST-1", 1)):
        d = tmp_path / cond
        d.mkdir()
        for method, delta in (("beamformit", 0), ("b-aoi", 1), ("ds-aoi", 2)):
            f = scores_for(d, method, np.clip(base + shift - delta, 0, 5))
            doc = json.loads(f.read_text())
            doc["condition"] = cond
            f.write_text(json.dumps(doc))
            files.append(f)
    res = run("report", *files, "-o", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    assert "| method | NST-1 | VbST-1 |" in res.output
    assert res.output.index("| `beamformit` |") < res.output.index("| `b-aoi` |") < res.output.index("| `ds-aoi` |")
    flipped = run("report", *files[3:], *files[:3])
    assert "| method | VbST-1 | NST-1 |" in flipped.output
    duplicate = run("report", files[0], files[0])
    assert duplicate.exit_code == 1 and "two scores for condition 'NST-1' and method 'beamformit'" in duplicate.output
    rows = list(csv.DictReader(io.StringIO((tmp_path / "rep/report.csv").read_text())))
    assert len(rows) == 6
    cell = {(r["condition"], r["method"]): r for r in rows}
    assert cell[("NST-1", "beamformit")]["rel_change_percent"] == ""
    assert float(cell[("NST-1", "ds-aoi")]["rel_change_percent"]) < float(cell[("NST-1", "b-aoi")]["rel_change_percent"]) < 0
    assert float(cell[("VbST-1", "ds-aoi")]["prob_better"]) > 0.99
    import matplotlib.image

    img = matplotlib.image.imread(str(tmp_path / "rep/wer.png"))
    assert img.shape[0] > 100 and img.shape[1] > 100
    # pooled over the two cells, stratified by cell: ds-aoi makes 2 errors fewer an utterance than beamformit
    pooled = {r["test"]: r for r in csv.DictReader(io.StringIO((tmp_path / "rep/pooled.csv").read_text()))}
    ds = pooled["ds-aoi vs beamformit"]
    assert ds["cells"] == "2" and ds["strata"] == "NST-1 VbST-1" and ds["utterances"] == "60"
    assert int(ds["words"]) == 2 * int(cell[("NST-1", "ds-aoi")]["words"])
    assert float(ds["p_mapsswe"]) < 1e-6 and float(ds["prob_b_better"]) > 0.99
    assert "Pooled over the 2 cells" in (tmp_path / "rep/report.md").read_text()
    res = run("score", "--report", *files, "--baseline", "b-aoi")
    assert res.exit_code == 0 and "relative to `b-aoi`" in res.output
    # pairs asked for replace the paper's: b-aoi against ds-aoi (1 error fewer an utterance), pooled
    res = run("report", *files, "--pair", "b-aoi:ds-aoi", "-o", tmp_path / "pairs")
    assert res.exit_code == 0, res.output
    pooled = {r["test"]: r for r in csv.DictReader(io.StringIO((tmp_path / "pairs/pooled.csv").read_text()))}
    assert "ds-aoi vs beamformit" not in pooled
    pair = pooled["ds-aoi vs b-aoi"]
    assert (pair["baseline"], pair["system"], pair["cells"]) == ("b-aoi", "ds-aoi", "2")
    assert float(pair["wer_b_percent"]) < float(pair["wer_a_percent"]) and float(pair["p_mapsswe"]) < 1e-3
    res = run("report", *files, "--pair", "b-aoi:mvdr")
    assert res.exit_code == 2 and "--pair b-aoi:mvdr: no score is of system 'mvdr'" in res.output
    assert "beamformit, b-aoi, ds-aoi" in res.output
    res = run("report", *files, "--pair", "b-aoi")
    assert res.exit_code == 2 and "'b-aoi' is not BASELINE:SYSTEM" in res.output


def test_stm_references_and_spell_numbers(tmp_path):
    wav = tmp_path / "x.wav"
    sf.write(str(wav), np.zeros(3 * 16000), 16000, subtype="PCM_16")
    stm = tmp_path / "r.stm"
    stm.write_text("x 1 ann 0.5 1.5 The 2 cats.\nx 1 ann 2.0 2.8 <o> two cats\n")
    two_cats = f"{sys.executable} -c \"print('the two cats')\" {{wav}}"
    args = ["score", wav, "--refs", stm, "--decoder", "command", "--command", two_cats, "-j", "1", "-o", "-"]
    plain = json.loads(run(*args).output)
    assert [u["id"] for u in plain["utterances"]] == ["ann-x-0000050", "ann-x-0000200"]
    assert plain["totals"]["errors"] == 2  # "2" is not "two"; "the" inserted in the second
    spelled = json.loads(run(*args, "--spell-numbers").output)
    assert spelled["totals"]["errors"] == 1 and spelled["normalisation"]["spell_numbers"] is True


def test_no_segments_is_marked_unreliable(tmp_path):
    rng = np.random.default_rng(1)
    x = 0.001 * rng.standard_normal(4 * 16000)
    for a, b in ((0.5, 1.2), (1.8, 2.4), (3.0, 3.6)):
        i, j = int(a * 16000), int(b * 16000)
        x[i:j] += 0.3 * np.sin(np.arange(j - i) * 0.2)
    wav = tmp_path / "x.wav"
    sf.write(str(wav), x, 16000, subtype="PCM_16")
    write_refs(tmp_path / "refs", ROWS, segments=False)
    res = run("score", wav, "--refs", tmp_path / "refs", "--decoder", "command", "--command", PRINT_THE,
              "-j", "1", "-o", tmp_path / "s.json")
    assert res.exit_code == 0 and "UNRELIABLE" in res.output
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["reliable"] is False and doc["segmentation"] == "energy"
    assert [round(u["start_s"], 1) for u in doc["utterances"]] == [0.4, 1.7, 2.9]  # 0.1 s collar
    res = run("report", tmp_path / "s.json", "--baseline", "x")
    assert res.exit_code == 0 and "(u)" in res.output and "| `x` |" in res.output
