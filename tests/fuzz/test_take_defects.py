"""What the take fuzzer (test_fuzz_takes.py) found: each minimal case, kept as a plain test.

Each test makes the damage the fuzzer shrank to (``tests.fuzz.takes.Damage``)
on a copy of the fuzzer's base take and checks the message and exit status a
user gets, and that nothing was written.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from tests.fuzz.takes import (
    COMMAND_DECODER,
    EVAL,
    FAST,
    HYP,
    REPORT,
    TRACKING,
    Damage,
    build_base,
    open_figures,
    rehash,
    run,
    tree,
)


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_base(tmp_path_factory.mktemp("defects") / "base")


@pytest.fixture
def w(base: Path, tmp_path: Path) -> Path:
    """A fresh copy of the base work directory (take/, hyp.txt, results/ ...)."""
    root = tmp_path / "w"
    shutil.copytree(base, root)
    return root


def damaged(w: Path, *damages: Damage, consistent: bool = False) -> Path:
    for d in damages:
        d.apply(w)
    if consistent:
        rehash(w / "take")
    return w / "take"


def fails(res, code: int, *shown: str) -> None:
    assert res.exit_code == code, res.output
    for text in shown:
        assert text in res.output, res.output


# --------------------------------------------------------------------------- take.json


def test_a_geometry_camera_that_is_no_object_is_named(w: Path) -> None:
    take = damaged(w, Damage("take/take.json", "walk", ("set", (0, 0), True)))  # geometry.camera = true
    res = run("validate", take)
    fails(res, 1, f"{take}/take.json: ", "take.json geometry: not a valid array geometry (camera is bool, "
          "expected an object)")
    fails(run("beamform", take, "-m", "ref", "-o", w / "b.wav"), 1, f"{take}/take.json geometry: not a valid")


def test_a_geometry_with_a_missing_microphone_names_take_json_and_exits_1(w: Path) -> None:
    take = damaged(w, Damage("take/take.json", "delete", (("geometry", "mics_m", 0),)))
    res = run("track", take, "-o", w / "aoi.csv")
    fails(res, 1, f"{take}/take.json geometry: geometry 'kinect': 4 channel names for 3 microphones")
    assert "Usage:" not in res.output and not (w / "aoi.csv").exists()


@pytest.mark.parametrize("value", [math.nan, math.inf, "x"])
def test_a_microphone_position_must_be_a_finite_number(w: Path, value: object) -> None:
    take = damaged(w, Damage("take/take.json", "set", (("geometry", "mics_m", 0, 0), value)))
    fails(run("beamform", take, "-m", "ds", "-o", w / "b.wav"), 1, "take.json geometry: not a valid array geometry",
          f"x is {value!r}, expected a {'finite ' if isinstance(value, float) else ''}number")
    assert not (w / "b.wav").exists()


def test_an_infinite_reference_microphone_is_named(w: Path) -> None:
    take = damaged(w, Damage("take/take.json", "set", (("geometry", "reference"), math.inf)))
    fails(run("validate", take), 1, "reference is inf, expected a finite number")


def test_info_shows_a_geometry_without_microphones_as_not_valid(w: Path) -> None:
    take = damaged(w, Damage("take/take.json", "set", (("geometry", "mics_m"), None)))
    res = run("info", take)
    fails(res, 0, "geometry  not valid: ", "take.json geometry: not a valid array geometry")
    assert '"problem": ' in run("info", "--json", take).output


@pytest.mark.parametrize(("field", "value", "shown"), [
    (("streams", "audio", "sample_rate_hz"), 0, "streams.audio.sample_rate_hz: 0 is out of range, expected at least 1"),
    (("streams", "audio", "samples"), -1, "streams.audio.samples: -1 is out of range, expected at least 0"),
    (("streams", "beams", "ref", "sample_rate_hz"), -16000, "streams.beams.ref.sample_rate_hz: -16000 is out of range"),
    (("time_base_ns",), 2**63, "time_base_ns: 9223372036854775808 is out of range (a 64-bit integer)"),
])
def test_manifest_numbers_out_of_range_are_refused_when_read(w: Path, field: tuple[str, ...], value: int,
                                                             shown: str) -> None:
    take = damaged(w, Damage("take/take.json", "set", (field, value)))
    for args in (("info", take), ("beamform", take, "-m", "ref", "-o", w / "b.wav")):
        fails(run(*args), 1, f"{take}/take.json.{shown}")


def test_a_malformed_schema_version_names_the_manifest(w: Path) -> None:
    take = damaged(w, Damage("take/take.json", "set", (("version",), "")))
    fails(run("track", take, "--smooth", "--overwrite"), 1,
          f"{take}/take.json: schema version '' is not of the form MAJOR.MINOR")


def test_a_table_of_unknown_kind_names_the_manifest(w: Path) -> None:
    take = damaged(w, Damage("take/take.json", "set", (("streams", "joints", "table"), "")))
    res = run("track", take, "-o", w / "aoi.csv")
    fails(res, 1, f"{take}/take.json: joints.csv is listed as a table of kind '', not one of frames, joints")
    assert not (w / "aoi.csv").exists()


@pytest.mark.parametrize("path", ["", ".", "../../outside.wav", "/dev/null"])
def test_a_file_path_outside_the_take_names_its_field(w: Path, path: str) -> None:
    take = damaged(w, Damage("take/take.json", "set", (("streams", "references", "text", "path"), path)))
    res = run("score", take, "--channel", "1", "--system", "fz", "--decoder", "command", "--command",
              COMMAND_DECODER, "-j", "1", *FAST)
    fails(res, 1, f"{take}/take.json.streams.references.text.path: {path!r} is not the path of a file inside the take")
    assert "Is a directory" not in res.output and not (take / "scores/fz.json").exists()


# --------------------------------------------------------------------------- tables


@pytest.mark.parametrize("target", ["take/aoi.csv", "take/frames.csv"])
def test_an_integer_cell_beyond_64_bits_is_named(w: Path, target: str) -> None:
    take = damaged(w, Damage(target, "cell", (0, 0, "99999999999999999999999")))
    command = ("track", take, "-o", w / "a.csv") if "frames" in target else ("experiment", "aoi", take)
    column = "index" if "frames" in target else "stamp_ns"
    fails(run(*command), 1, f"{take / Path(target).name}: line 2, column {column}: '99999999999999999999999' is "
          "not a (64-bit) integer")


def test_track_writes_nothing_when_the_truth_it_plots_is_damaged(w: Path) -> None:
    take = damaged(w, Damage("take/truth/truth_aoi.csv", "blank_line", (0,)))
    before = tree(w)
    res = run("track", take, "-o", w / "out.csv", "--eval", "--json", "--plot", w / "out.png")
    fails(res, 1, f"{take}/truth/truth_aoi.csv: wrong header ''")
    assert tree(w) == before  # was: out.csv written, then the plot failed


def test_plot_aoi_onto_an_existing_file_leaves_no_figure_open(w: Path) -> None:
    (w / "p.png").write_text("mine")
    for _ in range(2):
        fails(run("experiment", "plot-aoi", w / "take", "-o", w / "p.png"), 1, "output exists")
    assert open_figures() == [] and (w / "p.png").read_text() == "mine"


@pytest.mark.parametrize(("target", "damage", "shown"), [
    (REPORT, Damage(REPORT, "header", (0, "")), "no column condition in the header"),
    (TRACKING, Damage(TRACKING, "drop_col", (0,)), "no column condition in the header"),
    (EVAL, Damage(EVAL, "missing_field", (0,)), "line 2 has fewer fields than the header's 8"),
    (EVAL, Damage(EVAL, "extra_field", (0, "x")), "line 2 has more fields than the header's 8"),
])
def test_experiment_summary_names_a_table_without_its_columns(w: Path, target: str, damage: Damage,
                                                              shown: str) -> None:
    damaged(w, damage)
    res = run("experiment", "summary", w / REPORT, "--eval", w / EVAL, "--tracking", w / TRACKING, "-o", w / "s.md")
    fails(res, 1, f"{w / target}: {shown}")
    assert not (w / "s.md").exists()


def test_experiment_curves_names_a_report_row_with_fields_missing(w: Path) -> None:
    damaged(w, Damage(REPORT, "missing_field", (0,)))
    fails(run("experiment", "curves", f"5={w / REPORT}", "-o", w / "c"), 1, f"{w / REPORT}: line 2 has fewer fields")


# --------------------------------------------------------------------------- JSON files


@pytest.mark.parametrize(("damage", "shown"), [
    (Damage("take/truth/scene.json", "binary"), "scene.json: not UTF-8 text"),
    (Damage("take/truth/scene.json", "cut", (0,)), "scene.json: not valid JSON (Expecting value"),
    (Damage("take/truth/scene.json", "cut", (1,)), "scene.json: not valid JSON (Expecting property name"),
    (Damage("take/truth/scene.json", "set", (("results", "snr_db"), "loud")), "scene.json: snr_db is 'loud', expected"),
])
def test_experiment_eval_names_a_damaged_scene(w: Path, damage: Damage, shown: str) -> None:
    take = damaged(w, damage)
    fails(run("experiment", "eval", take, "-o", w / "e.csv"), 1, f"{take}/truth/{shown}")
    assert not (w / "e.csv").exists()


@pytest.mark.parametrize(("field", "value", "shown"), [
    (("ci",), None, "ci is None, expected an object"),
    (("utterances", 0, "errors"), 10**30, "utterances[0].errors is 1000000000000000000000000000000, expected a count"),
    (("utterances", 0, "n"), -1, "utterances[0].n is -1, expected a count"),
    (("utterances", 1, "id"), "slt-x-0001", "utterance id 'slt-x-0001' appears twice"),
    (("system",), ["ref"], "system is ['ref'], expected a string"),
    (("totals", "wer_percent"), math.nan, "totals.wer_percent is nan, expected a number >= 0"),
    (("totals", "wer_percent"), 10.0, "totals.wer_percent 10 is not the utterances' 100 errors / words = 25"),
])
def test_a_damaged_score_file_is_named_with_its_field(w: Path, field: tuple[object, ...], value: object,
                                                      shown: str) -> None:
    take = damaged(w, Damage("take/scores/ref.json", "set", (field, value)))
    for args in (("compare", take / "scores/ref.json", take / "scores/ch1.json"), ("report", take, "--baseline", "ref")):
        fails(run(*args, *FAST), 1, f"{take}/scores/ref.json: score file lacks or mangles a field: {shown}")


# --------------------------------------------------------------------------- audio


def nan_audio(target: str, channels: int = 1, fill: str = "nan") -> Damage:
    return Damage(target, "replace", (channels, 16000, 32000, "FLOAT", fill))


def test_score_refuses_a_beam_with_nan_samples(w: Path) -> None:
    take = damaged(w, nan_audio("take/beams/ref.wav"), consistent=True)
    res = run("score", take, "--beam", "ref", "--decoder", "command", "--command", COMMAND_DECODER, "-j", "1",
              "--system", "x", *FAST)
    fails(res, 1, f"{take}/beams/ref.wav: channel 1, sample 0 (0.000 s) is nan: the audio has non-finite samples")
    assert not (take / "scores/x.json").exists() and "RuntimeWarning" not in res.output


@pytest.mark.parametrize(("target", "stream"), [("take/truth/clean_early.wav", ("truth", "clean_early")),
                                                 ("take/beams/ref.wav", ("beams", "ref"))])
def test_eval_refuses_nan_audio_naming_the_file(w: Path, target: str, stream: tuple[str, str]) -> None:
    take = damaged(w, nan_audio(target), consistent=True)
    path = take / target.split("/", 1)[1]
    fails(run("beamform", take, "--eval"), 1, f"{path} does not match take.json: sample format: file has FLOAT, "
          "manifest says PCM_16")
    damaged(w, Damage("take/take.json", "set", (("streams", *stream, "sample_format"), "FLOAT")))
    for command in (("beamform", take, "--eval"), ("experiment", "eval", take)):
        fails(run(*command), 1, f"{path}: channel 1, sample 0 (0.000 s) is nan: the audio has non-finite samples")


def test_validate_reads_float_audio_through_and_checks_its_format(w: Path) -> None:
    take = damaged(w, nan_audio("take/audio.wav", channels=4, fill="inf"), consistent=True)
    res = run("validate", take)
    fails(res, 1, f"{take}/audio.wav: sample format: file has FLOAT, manifest says PCM_16",
          f"{take}/audio.wav: channel 1, sample 0 (0.000 s) is inf: the audio has non-finite samples")
    assert "is inf" not in run("validate", "--no-hash", take).output


def test_beamform_eval_leaves_no_beam_when_a_reference_is_damaged(w: Path) -> None:
    take = damaged(w, Damage("take/truth/clean_early.wav", "cut", (0,)))
    before = tree(w)
    res = run("beamform", take, "-m", "ref", "--name", "fz", "--eval")
    fails(res, 1, f"{take}/truth/clean_early.wav: not readable audio")
    assert tree(w) == before  # was: beams/fz.wav made and registered, then the evaluation failed


@pytest.mark.parametrize("cut", [41, 52, 1000])
def test_beamform_eval_names_a_truncated_input(w: Path, cut: int) -> None:
    take = damaged(w, Damage("take/audio.wav", "cut", (cut,)))
    res = run("beamform", take, "--eval")
    fails(res, 1, f"{take}/audio.wav does not match take.json: samples: file has ")
    assert "PESQ failed" not in res.output and "IndexError" not in res.output


def test_eval_names_a_beam_too_short_to_score(w: Path) -> None:
    take = damaged(w, Damage("take/beams/ref.wav", "replace", (1, 16000, 100, "PCM_16", "noise")),
                   Damage("take/take.json", "set", (("streams", "beams", "ref", "samples"), 100)), consistent=True)
    res = run("beamform", take, "--eval")
    fails(res, 1, f"{take}/beams/ref.wav against {take}/truth/clean_direct.wav: too little audio to score "
          "(100 samples at 16000 Hz)")
    assert "PESQ failed" not in res.output


def test_eval_names_the_signals_it_cannot_score(w: Path) -> None:
    take = damaged(w, Damage("take/truth/clean_direct.wav", "replace", (1, 16000, 32000, "PCM_16", "zeros")),
                   consistent=True)
    res = run("beamform", take, "--eval")
    fails(res, 1, f"{take}/audio.wav against {take}/truth/clean_direct.wav: SI-SDR: the reference is silent")


@pytest.mark.parametrize("end", ["inf", "nan", "1e309"])
def test_segments_with_an_infinite_end_are_named(w: Path, end: str) -> None:
    take = damaged(w, Damage("take/refs/segments", "token", (1, 3, end)))
    fails(run("beamform", take, "--eval"), 1, f"{take}/refs/segments: line 2: need 0 <= start < end (finite)")
    hyp = ("--decoder", "hyp", "--hyp", w / HYP, "--system", "x")
    fails(run("score", take, "--beam", "ref", *hyp, *FAST), 1, f"{take}/refs/segments: line 2")


def test_check_finite_is_shared_by_every_audio_reader(tmp_path: Path) -> None:
    """The one check (vbcli.audio.check_finite) behind the beamformers' reader, read_audio, iter_blocks
    and the scorer's AudioSource."""
    import numpy as np
    import soundfile as sf

    from vbcli.asr.segment import AudioSource
    from vbcli.audio import iter_blocks, read_audio
    from vbcli.dsp.ola import FileReader
    from vbcli.errors import AudioFormatError

    path = tmp_path / "x.wav"
    x = np.zeros(1000)
    x[700] = np.nan
    sf.write(str(path), x, 16000, subtype="FLOAT")
    reads = [lambda: read_audio(path), lambda: list(iter_blocks(path, 256)),
             lambda: AudioSource(path).read(0, 1000), lambda: list(AudioSource(path).blocks(256)),
             lambda: FileReader(path).read(0, 1000)]
    for read in reads:
        with pytest.raises(AudioFormatError, match=r"x.wav: channel 1, sample 700 \(0.044 s\) is nan"):
            read()
    assert read_audio(path, 0, 700)[0].shape == (1, 700)

