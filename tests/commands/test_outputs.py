"""No command writes over one of its own inputs or a take's own files, with or without --overwrite."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from tests.bag.bagmaker import Spec, write_bag
from vbcli.cli import cli
from vbcli.fsio import sha256_file


def run(*args: object):
    return CliRunner().invoke(cli, [str(a) for a in args])


def refused(res, output: str, what: str) -> None:
    """Exit 2, and the message says which input the output would have replaced."""
    assert res.exit_code == 2, res.output
    assert f"output {output}" in res.output and what in res.output, res.output
    assert "never writes over its own inputs" in res.output


def hyp_score(tmp_path: Path, system: str) -> Path:
    """A score JSON made by the hyp decoder."""
    refs = tmp_path / "refs"
    refs.mkdir(exist_ok=True)
    (refs / "text").write_text("u1 hello robot\nu2 go left\n")
    hyp = tmp_path / f"{system}.hyp"
    hyp.write_text("u1 hello robot\nu2 go right\n")
    out = tmp_path / f"{system}.json"
    res = run("score", "--refs", refs, "--decoder", "hyp", "--hyp", hyp, "--system", system, "-o", out)
    assert res.exit_code == 0, res.output
    return out


def test_extract_does_not_replace_its_bag(tmp_path: Path) -> None:
    bag = tmp_path / "rec" / "s.bag"
    bag.parent.mkdir()
    write_bag(bag, Spec(chunks=4))
    before = sha256_file(bag)
    refused(run("extract", bag, "-o", bag, "--overwrite"), str(bag), f"is the input {bag}")
    dotted = tmp_path / "rec" / "x" / ".." / "s.bag"
    refused(run("extract", bag, "-o", dotted, "--overwrite"), str(dotted), f"is the input {bag}")
    refused(run("extract", bag, "-o", bag.parent, "--overwrite"), str(bag.parent), f"contains the input {bag}")
    assert sha256_file(bag) == before
    assert run("extract", bag, "-o", tmp_path / "take").exit_code == 0


def test_beamform_track_and_score_leave_the_takes_own_files(full_take: Path) -> None:
    audio, manifest = full_take / "audio.wav", full_take / "take.json"
    sums = {p: sha256_file(p) for p in (audio, manifest)}
    refused(run("beamform", full_take, "-m", "ref", "-o", audio, "--overwrite"), str(audio),
            f"is audio.wav, a file of the input take {full_take}")
    # -o X.wav writes its sidecar X.json: take.wav would replace take.json
    refused(run("beamform", full_take, "-m", "ref", "-o", full_take / "take.wav", "--overwrite"),
            str(full_take / "take.json"), "is take.json, a file of the input take")
    refused(run("track", full_take, "-o", manifest, "--overwrite"), str(manifest), "is take.json, a file of")
    link = full_take.parent / "link.json"
    link.symlink_to(manifest)
    refused(run("score", full_take, "--beam", "ref", "--decoder", "hyp", "--hyp", link, "-o", link, "--overwrite"),
            str(link), "is take.json, a file of the input take")
    refused(run("track", full_take, "--plot", full_take / "frames" / "000001.png", "--overwrite"),
            str(full_take / "frames" / "000001.png"), "a directory of the input take")
    assert {p: sha256_file(p) for p in sums} == sums
    res = run("beamform", full_take, "-m", "ref", "-o", full_take.parent / "ref.wav")
    assert res.exit_code == 0, res.output


def test_compare_and_experiment_do_not_replace_their_inputs(tmp_path: Path) -> None:
    a, b = hyp_score(tmp_path, "a"), hyp_score(tmp_path, "b")
    before = b.read_bytes()
    refused(run("compare", a, b, "-o", b, "--overwrite"), str(b), f"is the input {b}")
    refused(run("score", "--compare", a, b, "-o", a, "--overwrite"), str(a), f"is the input {a}")
    assert b.read_bytes() == before
    rep = tmp_path / "rep"
    assert run("report", a, b, "--baseline", "a", "-o", rep).exit_code == 0
    csv_path = rep / "report.csv"
    refused(run("experiment", "concat", csv_path, "-o", csv_path, "--overwrite"), str(csv_path), "is the input")
    md = rep / "report.md"
    refused(run("experiment", "summary", csv_path, "--baseline", "a", "-o", md, "--overwrite"), str(md),
            f"is the input {md}")
    refused(run("report", rep / "report.md", a, b, "--baseline", "a", "-o", rep, "--overwrite"), str(md),
            f"is the input {md}")


def test_simulate_does_not_replace_its_speech_corpus(tmp_path: Path) -> None:
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "wav.scp").write_text("u1 u1.wav\n")
    refused(run("simulate", "--preset", "sample", "--speech", corpus, "-o", corpus, "--format", "ros2-sqlite3",
                "--overwrite"), str(corpus), f"is the input directory {corpus}")
    # the truth folder beside the bag: run/corpus.bag -> run/corpus.truth
    truth_named = tmp_path / "c.truth"
    truth_named.mkdir()
    (truth_named / "text").write_text("u1 hi\n")
    refused(run("simulate", "--preset", "sample", "--speech", truth_named, "-o", tmp_path / "c.bag", "--overwrite"),
            str(tmp_path / "c.truth"), "is the input directory")
    assert (corpus / "wav.scp").read_text() == "u1 u1.wav\n"


@pytest.mark.parametrize("stdout", [True, False])
def test_outputs_elsewhere_still_work(tmp_path: Path, stdout: bool) -> None:
    a, b = hyp_score(tmp_path, "a"), hyp_score(tmp_path, "b")
    res = run("compare", a, b, *(["-o", "-"] if stdout else ["-o", tmp_path / "cmp.json"]))
    assert res.exit_code == 0, res.output
    text = res.output if stdout else (tmp_path / "cmp.json").read_text()
    assert json.loads(text[text.index("["):] if stdout else text)[0]["system"] == "b"
