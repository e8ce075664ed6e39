import json

import numpy as np
import pytest

from tests.dsp.planewave import FS, bandlimited_noise, plane_wave
from vbcli.audio import read_audio, write_audio
from vbcli.dsp.aoi import AoiTrack
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.dsp.methods import BeamJob, BeamParams, _max_delay, beamform, max_pair_delay
from vbcli.errors import BeamformError, OutputExistsError
from vbcli.geometry import KINECT, ArrayGeometry, planar_delays


@pytest.fixture(scope="module")
def wave(tmp_path_factory):
    rng = np.random.default_rng(17)
    s = 0.2 * bandlimited_noise(rng, 2 * FS)
    noise = 0.2 * rng.standard_normal((4, 2 * FS))
    path = tmp_path_factory.mktemp("m") / "in.wav"
    write_audio(path, plane_wave(s, 40.0) + noise, FS, "FLOAT")
    return path, s, noise


def at_40(name):
    """The options that steer ``name`` to 40 deg without a timeline (the methods with an --angle of their own)."""
    return {"angle_deg": 40.0} if BEAMFORMERS[name].option("angle_deg") else {}


def gain_db(y, s, noise_ref):
    e = (y - s)[3000:-3000]
    return 10 * np.log10(np.mean(noise_ref[3000:-3000] ** 2) / np.mean(e**2))


@pytest.mark.parametrize("name,expect_db", [("ref", 0.0), ("ds", 6.02), ("ds-aoi", 6.02), ("mvdr-aoi", 6.02)])
def test_each_method_on_a_plane_wave_in_white_noise(tmp_path, wave, name, expect_db):
    path, s, noise = wave
    job = BeamJob(path, KINECT, AoiTrack.constant(40.0, FS), BeamParams())
    out = beamform(name, job, tmp_path / "b.wav", "FLOAT", sidecar=tmp_path / "b.json", options=at_40(name))
    y, rate = read_audio(tmp_path / "b.wav")
    assert rate == FS and y.shape == (1, 2 * FS)
    assert gain_db(y[0], s, noise[0]) == pytest.approx(expect_db, abs=0.4)
    side = json.loads((tmp_path / "b.json").read_text())
    assert side["schema"] == "vbeam.beam" and side["method"] == name and side["sample_rate_hz"] == FS
    delays = np.array(side["windows"]["delays_samples"])
    weights = np.array(side["windows"]["weights"])
    assert delays.shape == weights.shape and len(side["windows"]["start_sample"]) == len(delays)
    if name != "ref":
        assert np.allclose(delays[0], planar_delays(KINECT, 40.0) * FS, atol=1e-4)
        assert np.allclose(side["windows"]["aoi_deg"], 40.0)
    assert out.n_samples == 2 * FS


def test_ref_copies_the_chosen_channel_exactly(tmp_path, wave):
    path, _, _ = wave
    x, _ = read_audio(path)
    job = BeamJob(path, KINECT, None, BeamParams())
    beamform("ref", job, tmp_path / "r.wav", "FLOAT", options={"channel": 3})  # 1-based: x[2]
    y, _ = read_audio(tmp_path / "r.wav")
    assert np.array_equal(y[0].astype(np.float32), x[2].astype(np.float32))


def test_postfilter_runs_after_every_method(tmp_path, wave):
    path, s, noise = wave
    for name in ("ref", "ds", "ds-aoi", "mvdr-aoi", "beamformit-aoi"):
        job = BeamJob(path, KINECT, AoiTrack.constant(40.0, FS), BeamParams(postfilter=True))
        beamform(name, job, tmp_path / f"{name}.wav", "FLOAT", sidecar=tmp_path / f"{name}.json", options=at_40(name))
        y, _ = read_audio(tmp_path / f"{name}.wav")
        assert y.shape == (1, 2 * FS) and np.isfinite(y).all()
        assert json.loads((tmp_path / f"{name}.json").read_text())["parameters"]["postfilter"] is True


def test_bad_inputs_leave_no_output(tmp_path, wave):
    path, _, _ = wave
    two = ArrayGeometry("two", ((0.05, 0, 0), (-0.05, 0, 0)), ("a", "b"))
    with pytest.raises(BeamformError, match="4 audio channels but geometry 'two' has 2"):
        beamform("ds", BeamJob(path, two, None, BeamParams()), tmp_path / "x.wav", sidecar=tmp_path / "x.json")
    with pytest.raises(BeamformError, match="vbeam track"):
        beamform("ds-aoi", BeamJob(path, KINECT, None, BeamParams()), tmp_path / "x.wav")
    short = tmp_path / "short.wav"
    write_audio(short, np.zeros((4, 100)), FS)
    with pytest.raises(BeamformError, match="shorter than one analysis window"):
        beamform("ds", BeamJob(short, KINECT, None, BeamParams()), tmp_path / "x.wav")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.wav"]


def test_existing_output_needs_overwrite(tmp_path, wave):
    path, _, _ = wave
    (tmp_path / "b.wav").write_bytes(b"keep")
    job = BeamJob(path, KINECT, None, BeamParams())
    with pytest.raises(OutputExistsError):
        beamform("ds", job, tmp_path / "b.wav", sidecar=tmp_path / "b.json")
    assert (tmp_path / "b.wav").read_bytes() == b"keep" and not (tmp_path / "b.json").exists()
    beamform("ds", job, tmp_path / "b.wav", sidecar=tmp_path / "b.json", overwrite=True)
    assert read_audio(tmp_path / "b.wav")[0].shape == (1, 2 * FS)


def test_registry_entries_describe_themselves():
    for name, method in BEAMFORMERS.items():
        assert method.name == name and method.description


@pytest.mark.parametrize("fractional", [False, True])
def test_beamformit_aoi_uses_the_timeline_delays(tmp_path, wave, fractional):
    path, s, noise = wave
    job = BeamJob(path, KINECT, AoiTrack.constant(40.0, FS), BeamParams())
    out = beamform("beamformit-aoi", job, tmp_path / "b.wav", "FLOAT", sidecar=tmp_path / "b.json",
                   options={"fractional": fractional})
    ref = out.tool_result.reference
    tau = planar_delays(KINECT, 40.0) * FS
    want = tau - tau[ref] if fractional else np.rint(tau - tau[ref])
    side = json.loads((tmp_path / "b.json").read_text())
    assert np.allclose(side["windows"]["delays_samples"], want, atol=1e-4)
    assert np.allclose(side["windows"]["aoi_deg"], 40.0)
    assert [p.name for p in out.extra_files] == ["b.del", "b.del2", "b.weat", "b.info"]
    assert all((tmp_path / p.name).is_file() for p in out.extra_files)
    # white-noise gain against the signal as heard at BeamformIt's reference microphone
    y, _ = read_audio(tmp_path / "b.wav")
    s_ref = plane_wave(s, 40.0)[ref]
    core = slice(6000, -6000)
    a = (y[0][core] @ s_ref[core]) / (s_ref[core] @ s_ref[core])
    resid = y[0][core] - a * s_ref[core]
    gain = 10 * np.log10(a**2 * np.mean(noise[ref][core] ** 2) / np.mean(resid**2))
    if fractional:
        assert gain == pytest.approx(10 * np.log10(4), abs=0.5)
    else:
        assert 2.0 < gain < 10 * np.log10(4) + 0.5  # whole-sample rounding costs at high frequencies


def test_beamformit_aoi_takes_a_given_reference_channel_and_gain(tmp_path, wave):
    """--reference and --output-gain replace the tool's choices: the sidecar records them, the delays are relative to
    that channel and the beam scales with the gain."""
    path, _, _ = wave
    job = BeamJob(path, KINECT, AoiTrack.constant(40.0, FS), BeamParams())
    tool = beamform("beamformit-aoi", job, tmp_path / "t.wav", "FLOAT")
    other = 4 if tool.tool_result.reference != 3 else 3  # 1-based: a channel the tool did not choose
    beams = {}
    for gain in (0.25, 0.5):
        out = beamform("beamformit-aoi", job, tmp_path / f"{gain}.wav", "FLOAT", sidecar=tmp_path / f"{gain}.json",
                       options={"reference": other, "output_gain": gain})
        side = json.loads((tmp_path / f"{gain}.json").read_text())
        assert (side["parameters"]["reference_channel"], side["parameters"]["gain"]) == (other, gain)
        tau = planar_delays(KINECT, 40.0) * FS
        assert np.allclose(side["windows"]["delays_samples"], np.rint(tau - tau[other - 1]))
        beams[gain] = read_audio(tmp_path / f"{gain}.wav")[0][0]
    assert np.max(np.abs(beams[0.5] - 2 * beams[0.25])) < 1e-6 * np.max(np.abs(beams[0.5]))
    assert out.tool_result.gain == 0.5 != tool.tool_result.gain


def test_beamformit_blind_finds_the_plane_wave_and_writes_the_tool_files(tmp_path, wave):
    path, s, noise = wave
    job = BeamJob(path, KINECT, None, BeamParams())
    out = beamform("beamformit", job, tmp_path / "bf.wav", "FLOAT", sidecar=tmp_path / "bf.json")
    ref = out.tool_result.reference
    tau = planar_delays(KINECT, 40.0) * FS
    right = np.all(np.abs(out.delays - (tau - tau[ref])) <= 0.5 + 1e-9, axis=1)
    assert right.mean() >= 0.8  # the GCC-PHAT delays are the plane wave's, to the nearest sample
    y, _ = read_audio(tmp_path / "bf.wav")
    s_ref = plane_wave(s, 40.0)[ref]
    core = slice(6000, -6000)
    a = (y[0][core] @ s_ref[core]) / (s_ref[core] @ s_ref[core])
    gain = 10 * np.log10(a**2 * np.mean(noise[ref][core] ** 2) / np.mean((y[0][core] - a * s_ref[core]) ** 2))
    assert 2.0 < gain < 10 * np.log10(4) + 0.5
    lines = (tmp_path / "bf.del").read_text().splitlines()
    assert lines[0].startswith("0 ->") and len(lines) >= out.tool_result.n_frames
    side = json.loads((tmp_path / "bf.json").read_text())
    assert np.array_equal(np.array(side["windows"]["delays_samples"]), out.tool_result.delays)
    assert side["parameters"]["config"]["window_size"] == 500


def si_sdr_db(y, ref):
    y, ref = y[3000:-3000], ref[3000:-3000]
    a = y @ ref / (ref @ ref)
    e = y - a * ref
    return 10 * np.log10((a * ref) @ (a * ref) / (e @ e))


def test_ref_postfilter_filters_the_channel_with_the_gain_of_all_channels(tmp_path, wave):
    path, s, _ = wave
    x, _ = read_audio(path)
    clean = plane_wave(s, 40.0)[1]
    job = BeamJob(path, KINECT, None, BeamParams(postfilter=True))
    beamform("ref", job, tmp_path / "pf.wav", "FLOAT", options={"angle_deg": 40.0, "channel": 2})  # 1-based: x[1]
    y, _ = read_audio(tmp_path / "pf.wav")
    # not the gain floor (0.1) everywhere: the cross-spectra of the aligned channels set the gain
    assert np.std(y[0]) / np.std(x[1]) > 0.3
    assert si_sdr_db(y[0], clean) > si_sdr_db(x[1], clean) + 1.0


@pytest.mark.parametrize("name", ["ref", "ds"])
def test_postfilter_on_one_channel_audio_is_refused(tmp_path, name):
    one = ArrayGeometry("one", ((0.0, 0.0, 0.0),), ("a",))
    path = tmp_path / "mono.wav"
    write_audio(path, 0.1 * np.random.default_rng(3).standard_normal((1, FS)), FS, "FLOAT")
    job = BeamJob(path, one, None, BeamParams(postfilter=True))
    with pytest.raises(BeamformError, match="--postfilter needs at least 2 channels.*the audio has 1"):
        beamform(name, job, tmp_path / "b.wav", "FLOAT")
    assert not (tmp_path / "b.wav").exists()


def test_max_delays_from_the_reference_and_between_pairs():
    # Kinect at 343 m/s, 16 kHz: ch1 to ch4 is 0.226 m = 10.54 samples, both from the reference
    # (ch1, at one end) and between any two; whole samples: 11, + 1 for rounding = 12
    assert _max_delay(KINECT, 343.0, 16000) == pytest.approx(0.226 / 343.0 * 16000)
    assert max_pair_delay(KINECT, 343.0, 16000) == 12
    # the reference in the middle: 0.1 m to either end, 0.2 m between the ends
    mid = ArrayGeometry("mid", ((-0.1, 0, 0), (0.0, 0, 0), (0.1, 0, 0)), ("a", "b", "c"), reference=1)
    assert _max_delay(mid, 340.0, 16000) == pytest.approx(0.1 / 340.0 * 16000)  # 4.71
    assert _max_delay(mid, 340.0, 16000, pairs=True) == pytest.approx(0.2 / 340.0 * 16000)  # 9.41
    assert max_pair_delay(mid, 340.0, 16000) == 11
