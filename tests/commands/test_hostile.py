"""Hostile input every command shares: binary text files, a full disk, stray library errors, odd scores.

Messages name the user's file or value: never a temporary path, a file object
(``<_io.BytesIO ...>``) or a numpy repr (``np.str_(...)``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from tests.commands.test_outputs import hyp_score
from vbcli.cli import cli

BINARY = b"\x89PNG\r\n\x1a\n\x00\xff\xfe binary"
AOI_HEADER = "stamp_ns,aoi_deg,confidence,state,box_x_px,box_y_px,box_w_px,box_h_px\n"
ROOT = Path(__file__).resolve().parents[2]


def run(*args: object, input: bytes | str | None = None):
    return CliRunner().invoke(cli, [str(a) for a in args], input=input)


def not_text(res, shown: str) -> None:
    assert res.exit_code == 1, res.output
    assert f"{shown}: not UTF-8 text (byte 0x89 on line 1)" in res.output, res.output
    assert "Traceback" not in res.output and "codec" not in res.output


def test_binary_text_inputs_are_named(full_take: Path, tmp_path: Path) -> None:
    binary = tmp_path / "hyp.txt"
    binary.write_bytes(BINARY)
    score = ("score", full_take, "--beam", "ref", "--system", "x", "--decoder", "hyp")
    not_text(run(*score, "--hyp", binary), str(binary))
    not_text(run(*score, "--hyp", full_take / "refs/text", "--segments", binary), str(binary))
    not_text(run("experiment", "concat", binary), str(binary))
    not_text(run("compare", binary, binary), str(binary))
    not_text(run("beamform", full_take, "-m", "ds-aoi", "--aoi", "-", "-o", tmp_path / "b.wav", input=BINARY),
             "<stdin>")


def test_stdin_and_numpy_values_are_shown_as_the_user_knows_them(full_take: Path, tmp_path: Path) -> None:
    res = run("beamform", full_take, "-m", "ds-aoi", "--aoi", "-", "-o", tmp_path / "b.wav", input="a,b\n")
    assert res.exit_code == 1 and "<stdin>: wrong header 'a,b'" in res.output
    assert "/tmp" not in res.output.split("Hint")[0]
    bad = tmp_path / "aoi.csv"
    bad.write_text(AOI_HEADER + "1700000000000000000,1.0,1.0,flying,1,1,1,1\n")
    res = run("beamform", full_take, "-m", "ds-aoi", "--aoi", bad, "-o", tmp_path / "b.wav")
    assert res.exit_code == 1 and f"{bad}: line 2: state 'flying' is not tracked" in res.output
    res = run("score", "-", "--refs", full_take / "refs", "--decoder", "command", "--command", "echo hi {wav}",
              input=BINARY)
    assert res.exit_code == 1 and "<stdin>: not a readable audio file: Format not recognised" in res.output
    assert "BytesIO" not in res.output


def test_a_full_disk_names_the_output(full_take: Path, tmp_path: Path) -> None:
    """A file size limit (RLIMIT_FSIZE) fails writes as a full disk does."""
    script = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
              "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000)); "
              "from vbcli.cli import main; sys.argv[0] = 'vbeam'; main()")
    res = subprocess.run([sys.executable, "-c", script, "beamform", str(full_take), "-m", "ref", "--name", "big"],
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 1, res.stderr
    assert f"{full_take}/beams/big.wav: cannot write the audio" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and "partial" not in res.stderr
    assert sorted(p.name for p in (full_take / "beams").iterdir()) == ["ref.json", "ref.wav"]


def test_an_unexpected_library_error_names_the_input(full_take: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2
    import soundfile

    for error in (cv2.error("OpenCV(4.10.0) loadsave.cpp:798: error: (-215:Assertion failed) !buf.empty()"),
                  soundfile.LibsndfileError(1)):
        def fail(*args: object, error: Exception = error) -> None:
            raise error

        monkeypatch.setattr("vbcli.vision.pipeline.track_take", fail)
        res = run("track", full_take, "-o", full_take.parent / "aoi.csv")
        assert res.exit_code == 1, res.output
        assert f"Error: {full_take}: unexpected" in res.output and "Traceback" not in res.output
        assert ("OpenCV" if isinstance(error, cv2.error) else "soundfile") in res.output


def test_compare_needs_two_scores(tmp_path: Path) -> None:
    a = hyp_score(tmp_path, "a")
    res = run("compare", a)
    assert res.exit_code == 2
    assert f"found only {a} (system a)" in res.output and "at least one system" in res.output


def test_a_baseline_that_is_no_system_is_an_error_naming_the_systems(tmp_path: Path) -> None:
    a, b = hyp_score(tmp_path, "ds"), hyp_score(tmp_path, "ds-aoi")
    res = run("report", a, b, "--baseline", "beamformit")
    assert res.exit_code == 2
    assert "--baseline beamformit: no score is of that system; the systems are ds, ds-aoi" in res.output
    assert run("report", a, b, "--baseline", "ds").exit_code == 0


def test_an_empty_or_wrong_file_among_the_scores(tmp_path: Path) -> None:
    a = hyp_score(tmp_path, "a")
    empty = tmp_path / "empty.json"
    empty.write_text("")
    for command in ("compare", "report"):
        res = run(command, a, empty)
        assert res.exit_code == 1 and f"{empty}: empty file, expected a vbeam score file (JSON)" in res.output
    hyp = tmp_path / "a.hyp"  # the hypothesis file, not its score
    res = run("compare", a, hyp)
    assert res.exit_code == 1 and f"{hyp}: not a vbeam score file (not JSON" in res.output
    other = tmp_path / "other"
    other.mkdir()
    b = hyp_score(other, "b")
    doc = json.loads(a.read_text())
    del doc["system"]
    a.write_text(json.dumps(doc))
    res = run("compare", a, b)
    assert res.exit_code == 1 and "lacks or mangles a field: no field 'system'" in res.output and "KeyError" not in res.output


def test_a_missing_field_is_named_not_shown_as_a_python_error(full_take: Path, tmp_path: Path) -> None:
    geometry = tmp_path / "array.json"
    geometry.write_text(json.dumps({"name": "mine", "channel_names": ["a", "b"]}))
    res = run("beamform", full_take, "-m", "ref", "--geometry", geometry, "-o", tmp_path / "b.wav")
    assert res.exit_code == 2 and f"{geometry}: not a valid array geometry (no field 'mics_m')" in res.output
    report = tmp_path / "report.csv"
    report.write_text("condition,method,wer_percent\nNST-1,ds,50\n")
    res = run("experiment", "curves", f"5={report}", "-o", tmp_path / "curves")
    assert res.exit_code == 1 and f"{report}: not a vbeam report.csv (no field 'ci_low_percent')" in res.output
    assert "KeyError" not in res.output
