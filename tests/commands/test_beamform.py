import dataclasses
import io
import json
import logging

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from vbcli.audio import read_audio, write_audio
from vbcli.cli import cli
from vbcli.dsp.pipeline import BeamformRequest, beamform_take
from vbcli.geometry import KINECT
from vbcli.take import (
    TABLES,
    AudioStream,
    ReferencesStream,
    Source,
    TableStream,
    Take,
    TruthStream,
    create_take,
    file_ref,
    new_manifest,
    write_manifest,
    write_table,
)

BASE = 1_700_000_000_000_000_000
AOI_DEG = 30.0


def aoi_table(n_s, aoi=AOI_DEG, states=None):
    stamps = np.arange(0, n_s, 1 / 30)
    k = len(stamps)
    return {
        "stamp_ns": BASE + (stamps * 1e9).astype(np.int64),
        "aoi_deg": np.full(k, aoi),
        "confidence": np.ones(k),
        "state": np.array(states or ["tracked"] * k, dtype=object),
        "box_x_px": np.full(k, np.nan), "box_y_px": np.full(k, np.nan),
        "box_w_px": np.full(k, np.nan), "box_h_px": np.full(k, np.nan),
    }


def make_take(path, seconds=2.0, with_aoi=True, channels=4):
    rng = np.random.default_rng(18)
    n = int(seconds * FS)
    t = np.arange(n) / FS
    s = 0.2 * bandlimited_noise(rng, n) * (np.sin(2 * np.pi * 1.0 * t) > -0.3)
    x = plane_wave(s, AOI_DEG) + 0.1 * rng.standard_normal((4, n))
    with create_take(path) as tmp:
        write_audio(tmp / "audio.wav", x[:channels], FS, "PCM_16")
        (tmp / "truth").mkdir()
        write_audio(tmp / "truth/clean.wav", s, FS, "FLOAT")
        (tmp / "refs").mkdir()
        (tmp / "refs/text").write_text("u1 hello\n")
        (tmp / "refs/segments").write_text(f"u1 rec 0.10 {seconds - 0.1:.2f}\n")
        audio = AudioStream(file_ref(tmp, "audio.wav"), FS, channels, n, "PCM_16", BASE)
        clean = AudioStream(file_ref(tmp, "truth/clean.wav"), FS, 1, n, "FLOAT", BASE)
        m = new_manifest(KINECT, Source(kind="simulation"), BASE)
        streams = {"audio": audio, "truth": TruthStream(clean=clean),
                   "references": ReferencesStream(file_ref(tmp, "refs/text"), 1, file_ref(tmp, "refs/segments"))}
        if with_aoi:
            rows = write_table(tmp / "aoi.csv", TABLES["aoi"], aoi_table(seconds))
            streams["aoi"] = TableStream(file_ref(tmp, "aoi.csv"), "aoi", rows, TABLES["aoi"].header_for(), "track")
        write_manifest(tmp, m.with_streams(**streams))
    return path


@pytest.fixture()
def take(tmp_path):
    return make_take(tmp_path / "take")


def invoke(*args, input=None):
    return CliRunner().invoke(cli, [str(a) for a in args], input=input)


def test_default_output_is_stored_and_registered(take):
    res = invoke("beamform", take, "--method", "ds-aoi")
    assert res.exit_code == 0, res.output
    t = Take.open(take)
    beam = t.manifest.streams.beams["ds-aoi"]
    assert beam.method == "ds-aoi" and beam.samples == 2 * FS and beam.sample_format == "PCM_16"
    assert (take / "beams/ds-aoi.wav").is_file()
    side = json.loads((take / "beams/ds-aoi.json").read_text())
    assert side["parameters"]["window_ms"] == 50.0
    assert np.allclose(side["windows"]["aoi_deg"], AOI_DEG)
    assert t.manifest.provenance[-1].command == "beamform"
    # a second method keeps the first
    assert invoke("beamform", take, "--method", "ds", "--angle", "-20", "--format", "float").exit_code == 0
    beams = Take.open(take).manifest.streams.beams
    assert sorted(beams) == ["ds", "ds-aoi"] and beams["ds"].sample_format == "FLOAT"


def test_existing_beam_needs_overwrite(take):
    assert invoke("beamform", take, "-m", "ref").exit_code == 0
    res = invoke("beamform", take, "-m", "ref")
    assert res.exit_code == 1 and "output exists" in res.output and "--overwrite" in res.output
    assert invoke("beamform", take, "-m", "ref", "--overwrite").exit_code == 0


def test_output_file_and_stdout(take, tmp_path):
    out = tmp_path / "o.wav"
    assert invoke("beamform", take, "-m", "ds-aoi", "-o", out).exit_code == 0
    assert out.is_file() and (tmp_path / "o.json").is_file()
    assert Take.open(take).manifest.streams.beams == {}
    res = CliRunner().invoke(cli, ["beamform", str(take), "-m", "ds-aoi", "-o", "-"])
    assert res.exit_code == 0
    y, rate = sf.read(io.BytesIO(res.stdout_bytes))
    ref, _ = read_audio(out)
    assert rate == FS and np.array_equal(y, ref[0])


def test_aoi_from_stdin_steers(tmp_path):
    take = make_take(tmp_path / "t", with_aoi=False)
    res = invoke("beamform", take, "-m", "ds-aoi")
    assert res.exit_code == 1
    assert "needs an AOI timeline" in res.output and "no video frames to track" in res.output
    assert "--angle DEG" in res.output and "vbeam track" not in res.output
    write_table(tmp_path / "a.csv", TABLES["aoi"], aoi_table(2.0, aoi=-10.0))
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", "-", input=(tmp_path / "a.csv").read_text())
    assert res.exit_code == 0, res.output
    side = json.loads((take / "beams/ds-aoi.json").read_text())
    assert np.allclose(side["windows"]["aoi_deg"], -10.0)


def test_bad_aoi_values_are_reported(take, tmp_path):
    table = aoi_table(2.0)
    table["aoi_deg"][5] = 120.0
    write_table(tmp_path / "bad.csv", TABLES["aoi"], table)
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", tmp_path / "bad.csv")
    assert res.exit_code == 1 and "line 7: aoi_deg 120 deg is outside -90..+90 deg" in res.output
    assert not (take / "beams").exists()


def test_usage_errors_exit_2(take):
    assert invoke("beamform", take).exit_code == 2
    res = invoke("beamform", take, "-m", "nope")
    assert res.exit_code == 2 and "nope" in res.output
    res = invoke("beamform", take, "-m", "ds", "--angle", "100")
    assert res.exit_code == 2 and "--angle" in res.output
    res = invoke("beamform", take, "-m", "ds", "--kaldi")
    assert res.exit_code == 2 and "beamformit" in res.output
    res = invoke("beamform", take, take, "-m", "ds", "-o", "x.wav")
    assert res.exit_code == 2 and "single TAKE" in res.output
    res = invoke("beamform", take, "-m", "ds", "--name", "../evil")
    assert res.exit_code == 2 and "not a plain file name" in res.output


def test_geometry_mismatch_and_short_audio(tmp_path):
    take = make_take(tmp_path / "t2", channels=2)
    res = invoke("beamform", take, "-m", "ds")
    assert res.exit_code == 1 and "2 audio channels but geometry 'kinect' has 4" in res.output
    geo = tmp_path / "pair.json"
    geo.write_text(json.dumps({"name": "pair", "mics_m": [[0.113, 0.02, 0], [-0.036, 0.02, 0]]}))
    res = invoke("beamform", take, "-m", "ds-aoi", "--geometry", geo, "--c", "340")
    assert res.exit_code == 0, res.output
    side = json.loads((take / "beams/ds-aoi.json").read_text())
    assert side["parameters"]["geometry"] == "pair" and side["parameters"]["c_m_s"] == 340.0
    assert np.allclose(side["windows"]["delays_samples"][0], [0.0, -0.149 * np.sin(np.radians(AOI_DEG)) / 340 * FS],
                       atol=1e-3)
    short = make_take(tmp_path / "t3", seconds=0.01)
    res = invoke("beamform", short, "-m", "ds")
    assert res.exit_code == 1 and "shorter than one analysis window" in res.output
    assert not (short / "beams").exists()


def test_jobs_and_eval_table(tmp_path):
    takes = [make_take(tmp_path / f"t{i}") for i in range(2)]
    res = invoke("beamform", *takes, "-m", "ds-aoi", "--jobs", "2")
    assert res.exit_code == 0, res.output
    assert all("ds-aoi" in Take.open(t).manifest.streams.beams for t in takes)
    assert invoke("beamform", takes[0], "-m", "ref").exit_code == 0
    res = invoke("beamform", takes[0], "--eval")
    assert res.exit_code == 0, res.output
    assert "SI-SDR (dB)" in res.output and "PESQ (MOS-LQO)" in res.output and "STOI (0..1)" in res.output
    assert res.output.splitlines()[0].startswith("reference: the REVERBERANT")  # this take has no clean_early
    rows = {line.split()[1]: line.split() for line in res.output.splitlines()[3:]}
    assert set(rows) == {"(input", "ds-aoi", "ref"}
    assert float(rows["ds-aoi"][2]) > float(rows["ref"][2]) + 3  # the beam beats the lone microphone


def test_eval_prefers_the_early_image_and_says_which_reference(take):
    assert invoke("beamform", take, "-m", "ref").exit_code == 0
    res = invoke("beamform", take, "--eval")
    assert res.exit_code == 0, res.output
    assert res.output.splitlines()[0].startswith("reference: the REVERBERANT speech image")
    reverberant = {line.split()[1]: float(line.split()[-4]) for line in res.output.splitlines()[3:]}
    # an early image that differs from clean.wav: eval must score against it
    t = Take.open(take)
    s, _ = read_audio(take / "truth/clean.wav")
    early = np.concatenate([np.zeros(40), s[0, :-40]])  # 2.5 ms later: only the lag finder can bridge it
    early = early + 0.8 * np.roll(early, 4000)  # and a strong echo: SI-SDR must fall
    write_audio(take / "truth/clean_early.wav", early, FS, "FLOAT")
    stream = AudioStream(file_ref(take, "truth/clean_early.wav"), FS, 1, early.size, "FLOAT", BASE)
    t.update(lambda m: m.with_streams(truth=dataclasses.replace(m.streams.truth, clean_early=stream)))
    res = invoke("beamform", take, "--eval")
    assert res.exit_code == 0, res.output
    assert res.output.splitlines()[0].startswith("reference: the early speech image")
    rows = {line.split()[1]: line.split() for line in res.output.splitlines()[3:]}
    assert float(rows["ref"][-1]) == pytest.approx(-40.0, abs=0.5)  # the beam leads the new reference
    assert float(rows["ref"][2]) < reverberant["ref"] - 3


def test_eval_without_clean_reference(take):
    t = Take.open(take)
    t.update(lambda m: m.with_streams(truth=None))
    res = invoke("beamform", take, "--eval")
    assert res.exit_code == 1 and "no clean reference" in res.output


def test_beamformit_with_kaldi_and_config(take, tmp_path):
    res = invoke("beamform", take, "-m", "beamformit", "--kaldi")
    assert res.exit_code == 0, res.output
    beam = Take.open(take).manifest.streams.beams["beamformit"]
    assert [f.path for f in beam.extra_files] == [f"beams/beamformit.{e}" for e in ("del", "del2", "weat", "info")]
    side = json.loads((take / "beams/beamformit.json").read_text())
    assert side["parameters"]["config"]["do_noise_threshold"] == 1
    cfg = tmp_path / "bf.cfg"
    cfg.write_text("# BeamformIt style\nwindow_size = 300\nscroll_size = 150\n")
    res = invoke("beamform", take, "-m", "beamformit-aoi", "--config", cfg, "--fractional")
    assert res.exit_code == 0, res.output
    side = json.loads((take / "beams/beamformit-aoi.json").read_text())
    assert side["parameters"]["config"]["window_size"] == 300 and side["parameters"]["fractional"] is True
    assert np.diff(side["windows"]["start_sample"])[0] == 150 * FS // 1000
    bad = tmp_path / "bad.cfg"
    bad.write_text("window_size = -5\n")
    res = invoke("beamform", take, "-m", "beamformit", "--config", bad, "--name", "x")
    assert res.exit_code == 2 and "window_size" in res.output
    assert not (take / "beams/x.wav").exists()
    res = invoke("beamform", take, "-m", "beamformit", "--kaldi", "--config", cfg)
    assert res.exit_code == 2 and "not both" in res.output


def test_jobs_report_every_failed_take_and_keep_the_others(tmp_path):
    good = make_take(tmp_path / "good")
    bad = make_take(tmp_path / "bad", with_aoi=False)
    res = invoke("beamform", good, bad, "-m", "ds-aoi", "-j", "2")
    assert res.exit_code == 1
    assert "1 of 2 takes failed" in res.output and f"{bad}: method ds-aoi needs an AOI timeline" in res.output
    assert "ds-aoi" in Take.open(good).manifest.streams.beams
    assert Take.open(bad).manifest.streams.beams == {}


def replace_audio(take, x, subtype):
    """Rewrite the take's audio.wav (and its manifest entry) with ``x``."""
    write_audio(take / "audio.wav", x, FS, subtype, overwrite=True)
    t = Take.open(take)
    t.update(lambda m: m.with_streams(audio=dataclasses.replace(
        m.streams.audio, file=file_ref(take, "audio.wav"), samples=x.shape[1], sample_format=subtype)))


@pytest.mark.parametrize("method", ["ref", "ds-aoi", "mvdr-aoi", "beamformit"])
def test_non_finite_audio_is_refused_and_nothing_is_written(take, method):
    # 16-bit samples read as 32-bit floats (extract --audio-format f32le on S16 data): NaN and inf
    pcm, _ = read_audio(take / "audio.wav", dtype="int16")
    pairs = np.ascontiguousarray(pcm.T).reshape(-1)[: (pcm.size // 8) * 8]
    x = pairs.view(np.float32).reshape(-1, 4).T.astype(np.float32)
    assert not np.all(np.isfinite(x))
    x = np.where(np.isfinite(x), np.clip(x, -1, 1), x)
    replace_audio(take, x, "FLOAT")
    res = invoke("beamform", take, "-m", method)
    assert res.exit_code == 1, res.output
    assert "audio.wav: channel" in res.output and "non-finite samples" in res.output
    assert "--audio-format" in res.output and "vbeam validate" in res.output
    assert Take.open(take).manifest.streams.beams == {}
    assert not (take / "beams").exists() or not any((take / "beams").iterdir())


def test_one_infinity_late_in_float_audio_is_named(take):
    x, _ = read_audio(take / "audio.wav")
    x[2, 20000] = np.inf
    replace_audio(take, x.astype(np.float32), "FLOAT")
    res = invoke("beamform", take, "-m", "ds")
    assert res.exit_code == 1
    assert "channel 3, sample 20000 (1.250 s) is inf" in res.output


def test_beamform_keeps_a_newer_minor_takes_unknown_fields(take):
    path = take / "take.json"
    data = json.loads(path.read_text())
    data["version"] = "1.9"
    data["future_field"] = [1, 2]
    data["streams"]["imu"] = {"file": "imu.csv"}
    data["streams"]["audio"]["clock_drift_ppm"] = 3.5
    data["streams"]["aoi"]["tracker"] = "kalman-2"
    path.write_text(json.dumps(data))
    assert invoke("beamform", take, "-m", "ds-aoi").exit_code == 0
    after = json.loads(path.read_text())
    assert after["version"] == "1.9" and after["future_field"] == [1, 2]
    assert after["streams"]["imu"] == {"file": "imu.csv"}
    assert after["streams"]["audio"]["clock_drift_ppm"] == 3.5
    assert after["streams"]["aoi"]["tracker"] == "kalman-2"
    assert "ds-aoi" in after["streams"]["beams"]


def test_a_truncated_audio_file_is_refused_with_a_validate_hint(take):
    x, _ = read_audio(take / "audio.wav", dtype="int16")
    write_audio(take / "audio.wav", x[:, : FS // 2], FS, "PCM_16", overwrite=True)  # 0.5 s of a 2 s take
    res = invoke("beamform", take, "-m", "ds-aoi")
    assert res.exit_code == 1
    assert "audio.wav does not match take.json: samples: file has 8000, manifest says 32000" in res.output
    assert "0.500 s of audio for a take of 2.000 s" in res.output and f"vbeam validate {take}" in res.output
    assert Take.open(take).manifest.streams.beams == {}


def test_an_aoi_timeline_outside_the_audio_is_refused(take, tmp_path):
    late = aoi_table(2.0)
    late["stamp_ns"] = late["stamp_ns"] + 5_000_000_000  # 5 .. 7 s in a 2 s take
    write_table(tmp_path / "late.csv", TABLES["aoi"], late)
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", tmp_path / "late.csv")
    assert res.exit_code == 1
    assert "the AOI timeline (5.000 .. 6.967 s from the take's start) does not overlap the audio (0 .. 2.000 s)" \
        in res.output
    assert "time_base_ns" in res.output
    assert not (take / "beams/ds-aoi.wav").exists()


@pytest.fixture
def warnings(caplog, monkeypatch):
    """vbcli's warnings (a CLI run earlier in the process stops vbcli's propagation to the root logger)."""
    monkeypatch.setattr(logging.getLogger("vbcli"), "propagate", True)
    caplog.set_level(logging.WARNING, logger="vbcli")
    return caplog


def test_an_aoi_timeline_covering_part_of_the_audio_warns_with_the_fraction(take, tmp_path, warnings):
    part = {k: v[:30] for k, v in aoi_table(2.0).items()}  # rows at 0 .. 0.967 s
    write_table(tmp_path / "part.csv", TABLES["aoi"], part)
    beamform_take(str(take), BeamformRequest("ds-aoi", aoi=str(tmp_path / "part.csv")))
    assert "part.csv: the AOI timeline covers 48.3 % of the audio (2.000 s)" in warnings.text
    warnings.clear()
    beamform_take(str(take), BeamformRequest("ds-aoi", name="full"))  # the take's own timeline: no warning
    assert "covers" not in warnings.text


def test_a_take_with_frames_but_no_timeline_is_told_to_track(full_take):
    Take.open(full_take).update(lambda m: m.with_streams(aoi=None))
    res = invoke("beamform", full_take, "-m", "ds-aoi")
    assert res.exit_code == 1 and f"run `vbeam track {full_take}` first, or pass --aoi FILE or --angle DEG" in res.output


@pytest.mark.parametrize("method", ["ds-aoi", "mvdr-aoi", "beamformit-aoi"])
def test_every_aoi_method_takes_a_fixed_angle(tmp_path, method):
    take = make_take(tmp_path / "t", with_aoi=False)
    res = invoke("beamform", take, "-m", method, "--angle", "-25")
    assert res.exit_code == 0, res.output
    side = json.loads((take / f"beams/{method}.json").read_text())
    assert np.allclose(side["windows"]["aoi_deg"], -25.0)
    last = Take.open(take).manifest.provenance[-1]
    assert last.parameters["aoi"] == "--angle -25" and list(last.inputs) == [str(take / "audio.wav")]
    # the same beam as from a timeline holding that angle
    write_table(tmp_path / "a.csv", TABLES["aoi"], aoi_table(2.0, aoi=-25.0))
    assert invoke("beamform", take, "-m", method, "--aoi", tmp_path / "a.csv", "--name", "t").exit_code == 0
    a, _ = read_audio(take / f"beams/{method}.wav")
    b, _ = read_audio(take / "beams/t.wav")
    assert np.array_equal(a, b)


def test_angle_replaces_the_takes_timeline_and_conflicts_with_aoi(take, tmp_path):
    assert invoke("beamform", take, "-m", "ds-aoi", "--angle", "5").exit_code == 0
    assert np.allclose(json.loads((take / "beams/ds-aoi.json").read_text())["windows"]["aoi_deg"], 5.0)
    write_table(tmp_path / "a.csv", TABLES["aoi"], aoi_table(2.0))
    res = invoke("beamform", take, "-m", "ds-aoi", "--angle", "5", "--aoi", tmp_path / "a.csv", "--name", "x")
    assert res.exit_code == 2 and "not both" in res.output
    res = invoke("beamform", take, "-m", "beamformit", "--angle", "5")
    assert res.exit_code == 2 and "beamformit-aoi --angle" in res.output


def test_a_minimal_aoi_csv_steers(tmp_path):
    take = make_take(tmp_path / "t", with_aoi=False)
    rows = "".join(f"{BASE + k * 100_000_000},{-10.0 if k != 7 else float('nan')}\n" for k in range(21))
    (tmp_path / "min.csv").write_text("stamp_ns,aoi_deg\n" + rows)
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", tmp_path / "min.csv")
    assert res.exit_code == 0, res.output
    assert np.allclose(json.loads((take / "beams/ds-aoi.json").read_text())["windows"]["aoi_deg"], -10.0)
    # some optional columns, in another order, with blank fields
    (tmp_path / "some.csv").write_text(
        "aoi_deg,stamp_ns,state,box_x_px\n" + f"20,{BASE},,\n" + f"nan,{BASE + 10**9},lost,\n"
        + f"20,{BASE + 2 * 10**9},tracked,12.5\n")
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", tmp_path / "some.csv", "--name", "some")
    assert res.exit_code == 0, res.output
    assert np.allclose(json.loads((take / "beams/some.json").read_text())["windows"]["aoi_deg"], 20.0)


@pytest.mark.parametrize("header,message", [
    ("stamp_ns,angle", "missing aoi_deg; unknown column(s) angle"),
    ("stamp_ns,aoi_deg,aoi_deg", "repeated aoi_deg"),
])
def test_a_minimal_aoi_csv_names_what_its_header_lacks(take, tmp_path, header, message):
    (tmp_path / "a.csv").write_text(header + "\n")
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", tmp_path / "a.csv")
    assert res.exit_code == 1 and message in res.output
    assert "has the columns stamp_ns,aoi_deg and, optionally and in any order, confidence,state" in res.output


def test_a_nan_aoi_in_a_row_that_says_tracked_is_still_refused(take, tmp_path):
    (tmp_path / "a.csv").write_text(f"stamp_ns,aoi_deg,state\n{BASE},10,tracked\n{BASE + 10**9},nan,tracked\n")
    res = invoke("beamform", take, "-m", "ds-aoi", "--aoi", tmp_path / "a.csv")
    assert res.exit_code == 1 and "line 3: aoi_deg is nan in a tracked row" in res.output


def test_beamformit_output_format_decides_the_sample_format_unless_format_is_given(take, tmp_path):
    assert invoke("beamform", take, "-m", "beamformit").exit_code == 0
    assert Take.open(take).manifest.streams.beams["beamformit"].sample_format == "PCM_16"  # as the input
    cfg = tmp_path / "bf.cfg"
    cfg.write_text("output_format = 3\n")
    res = invoke("beamform", take, "-m", "beamformit", "--config", cfg, "--name", "f")
    assert res.exit_code == 0, res.output
    assert Take.open(take).manifest.streams.beams["f"].sample_format == "FLOAT"
    assert sf.info(str(take / "beams/f.wav")).subtype == "FLOAT"
    res = invoke("beamform", take, "-m", "beamformit", "--config", cfg, "--format", "int16", "--name", "g")
    assert res.exit_code == 2 and "contradicts the BeamformIt config's output_format = 3" in res.output
    assert invoke("beamform", take, "-m", "ds").exit_code == 0
    assert Take.open(take).manifest.streams.beams["ds"].sample_format == "PCM_16"


def add_truth_image(take, key, signal):
    write_audio(take / f"truth/{key}.wav", signal, FS, "FLOAT")
    stream = AudioStream(file_ref(take, f"truth/{key}.wav"), FS, 1, signal.size, "FLOAT", BASE)
    Take.open(take).update(lambda m: m.with_streams(truth=dataclasses.replace(m.streams.truth, **{key: stream})))


def eval_tables(output):
    """{reference first words: {beam: SI-SDR}} from --eval's output."""
    out = {}
    for block in output.strip().split("\n\n"):
        lines = block.splitlines()
        out[" ".join(lines[0].split()[1:4])] = {line.split()[1]: float(line.split()[-4]) for line in lines[3:]}
    return out


def test_eval_reports_the_direct_and_the_early_reference(take):
    s, _ = read_audio(take / "truth/clean.wav")
    echo = s[0] + 0.8 * np.roll(s[0], 400)  # the early image: the direct sound and a strong reflection
    add_truth_image(take, "clean_early", echo)
    add_truth_image(take, "clean_direct", s[0])
    assert invoke("beamform", take, "-m", "ds-aoi").exit_code == 0
    res = invoke("beamform", take, "--eval")
    assert res.exit_code == 0, res.output
    tables = eval_tables(res.output)
    assert list(tables) == ["the direct-path speech", "the early speech"]
    assert "truth/clean_direct.wav" in res.output and "truth/clean_early.wav" in res.output
    direct, early = tables["the direct-path speech"], tables["the early speech"]
    assert direct["ds-aoi"] > early["ds-aoi"] + 3  # the beam is the direct sound, not the echoed image
    res = invoke("beamform", take, "--eval", "--eval-ref", "reverberant", "--eval-ref", "direct")
    assert list(eval_tables(res.output)) == ["the direct-path speech", "the REVERBERANT speech"]
    assert eval_tables(res.output)["the direct-path speech"] == direct


def test_eval_ref_names_a_reference_the_take_lacks(take):
    res = invoke("beamform", take, "--eval", "--eval-ref", "direct")
    assert res.exit_code == 1 and "has no truth/clean_direct.wav (--eval-ref direct)" in res.output
    assert "it has: reverberant" in res.output
    res = invoke("beamform", take, "--eval-ref", "direct")
    assert res.exit_code == 2 and "add --eval" in res.output
    res = invoke("beamform", take, "-m", "ds-aoi", "--eval", "--eval-ref", "early")
    assert res.exit_code == 1 and "clean_early.wav" in res.output
    assert Take.open(take).manifest.streams.beams == {}  # checked before beamforming


@pytest.mark.parametrize("option", ["--aoi", "--config"])
def test_an_output_over_a_method_option_file_is_refused(take, tmp_path, option):
    """The files a method's options name (--aoi, --config) are inputs: -o may not write over them."""
    path = tmp_path / "given.txt"
    path.write_text("keep\n")
    method = "ds-aoi" if option == "--aoi" else "beamformit"
    res = invoke("beamform", take, "-m", method, option, path, "-o", path, "--overwrite")
    assert res.exit_code == 2 and "input" in res.output
    assert path.read_text() == "keep\n"
