"""BeamformIt end to end: overlap-add, plane waves on the Kinect, B+AOI, config files, the tool's files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import soundfile as sf

from tests.dsp.bfit_reference import slow_sum
from vbcli.dsp import beamformit as bf
from vbcli.dsp.beamformit import BeamformItConfig, beamformit, beamformit_array, write_tool_files
from vbcli.errors import BeamformError, OutputExistsError, UsageError
from vbcli.geometry import KINECT, planar_delays

FIXED = BeamformItConfig(do_compute_reference=0)


def bursts(rng: np.random.Generator, n: int, fs: int, on_s: float = 1.0, off_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Speech-like source: low-passed noise switched on and off; returns it and the on mask."""
    s = np.convolve(rng.standard_normal(n), np.ones(4) / 4, mode="same")
    period = int((on_s + off_s) * fs)
    on = (np.arange(n) % period) < on_s * fs
    return 0.3 * s * on, on


def delayed(s: np.ndarray, lags: np.ndarray, n: int, pad: int) -> np.ndarray:
    """``x_c[t] = s[t + pad - lags[c]]``: channel ``c`` lags by ``lags[c]`` samples."""
    return np.stack([s[pad - lag : pad - lag + n] for lag in lags])


def test_sum_pass_matches_the_tool_loop_with_edges():
    rng = np.random.default_rng(0)
    fs, n, C = 1000, 4321, 3
    x = rng.standard_normal((C, n)).astype(np.float32) * 0.2
    x[1, 1000:1300] = 0  # a silent stretch
    framing = bf.Framing.of(n, fs, BeamformItConfig())  # S = 250, W = 500
    T = framing.n_frames
    assert (framing.scroll, framing.window, framing.margin, T) == (250, 500, 30, 15)
    delays = rng.integers(-20, 21, (T, C))
    delays[:, 0] = 0
    delays[0, 1] = -7  # reads before the file start
    delays[T - 2, 2] = 620  # a block of the hop before the last runs past the end of the file
    noise = rng.random((T, C)) < 0.2
    noise[:, 0] = False
    for cfg in (BeamformItConfig(), BeamformItConfig(do_avoid_bad_frames=1, bad_frames_ratio=2), BeamformItConfig(do_adapt_weights=0)):
        pieces: list[np.ndarray] = []
        loc, w = bf.sum_pass(bf._ArraySource(x, fs), framing, 0, 0.7, delays, noise, cfg, pieces.append)
        y = np.concatenate(pieces)
        ref_y, ref_loc, ref_w = slow_sum(x.astype(np.float64), 250, T, delays, 0.7, noise, cfg, 0)
        assert len(y) == n
        assert np.max(np.abs(y - ref_y)) < 1e-5
        assert np.allclose(loc, ref_loc, atol=1e-6) and np.allclose(w, ref_w, atol=1e-6)


def test_identical_channels_come_back_as_gain_times_input():
    rng = np.random.default_rng(1)
    fs, n = 8000, 8000 * 6 + 123
    s, _ = bursts(rng, n, fs)
    s += 0.01 * rng.standard_normal(n)
    x = np.tile(s, (4, 1))
    y, res = beamformit_array(x, fs, FIXED)
    S = 2000
    assert np.all(res.delays == 0)
    assert np.allclose(res.weights, 0.25) and np.allclose(res.local_weights, 0.25)
    g = res.gain
    assert g == pytest.approx(0.3 * 4 / (4 * np.sort([np.abs(s[i * 16000 : i * 16000 + 80000]).max() for i in range(2)])[1]), rel=1e-6)
    assert np.allclose(y[:S], g * s[:S] * np.arange(S) / S, atol=1e-6)
    assert np.allclose(y[S : n - S], g * s[S : n - S], atol=1e-6)
    assert np.allclose(y[n - S :], g * s[n - S :] * (S - np.arange(S)) / S, atol=1e-6)


@pytest.mark.parametrize("aoi", [35.0, -60.0])
def test_kinect_plane_wave_gives_the_delays_in_every_speech_frame(aoi):
    rng = np.random.default_rng(2)
    fs, n, pad = 16000, 16000 * 10, 64
    lags = np.rint(planar_delays(KINECT, aoi) * fs).astype(int)  # whole samples, ch1 = reference mic
    s, on = bursts(rng, n + 2 * pad, fs)
    x = delayed(s, lags, n, pad) + 0.003 * rng.standard_normal((4, n))
    y, res = beamformit_array(x, fs, BeamformItConfig.kaldi())
    expected = lags - lags[res.reference]
    S, W = 4000, 8000
    on_x = on[pad : pad + n]
    speech = [k for k in range(res.n_frames) if on_x[k * S : k * S + W].all()]
    assert len(speech) >= 6
    assert np.all(res.delays[speech] == expected)
    assert np.abs(expected).max() >= 4  # the angle really produces different delays
    aligned = s[pad - lags[res.reference] : pad - lags[res.reference] + n] * res.gain
    mid = slice(S, n - S)
    err = np.sum((y[mid] - aligned[mid]) ** 2) / np.sum(aligned[mid] ** 2)
    assert err < 0.01


def test_b_aoi_uses_the_given_delays_rounded_and_fractional():
    rng = np.random.default_rng(3)
    fs, n, pad = 16000, 16000 * 4, 64
    tau = planar_delays(KINECT, 25.0) * fs  # fractional samples
    s, _ = bursts(rng, n + 2 * pad, fs, on_s=4, off_s=0.1)
    spec = np.fft.rfft(s)
    f = np.fft.rfftfreq(len(s))
    spec[f > 0.4] = 0  # band-limited, as speech at 16 kHz
    x = np.stack([np.fft.irfft(spec * np.exp(-2j * np.pi * f * t), len(s))[pad : pad + n] for t in tau])
    calls = []

    def delays_fn(centres: np.ndarray) -> np.ndarray:
        calls.append(centres)
        return np.tile(tau + 3.3, (len(centres), 1))  # any common origin

    cfg = FIXED.replace(reference_channel=2)
    y_int, res = beamformit_array(x, fs, cfg, delays_fn=delays_fn)
    assert res.reference == 2
    assert calls[0].tolist() == (np.arange(res.n_frames) * 4000 + 4000).tolist()
    assert np.all(res.delays == np.rint(tau - tau[2]).astype(int))
    y_frac, res_f = beamformit_array(x, fs, cfg, delays_fn=delays_fn, fractional=True)
    assert np.allclose(res_f.fractional_delays, tau - tau[2])
    target = np.fft.irfft(spec * np.exp(-2j * np.pi * f * tau[2]), len(s))[pad : pad + n] * res.gain
    mid = slice(4000, n - 4100)  # all but the fades

    def err(y: np.ndarray) -> float:
        return float(np.sum((y[mid] - target[mid]) ** 2) / np.sum(target[mid] ** 2))

    assert err(y_frac) < 1e-4
    assert err(y_frac) < err(y_int) / 10


def test_b_aoi_follows_a_moving_source_and_rejects_bad_delays():
    rng = np.random.default_rng(4)
    fs, n = 8000, 8000 * 5
    x = rng.standard_normal((4, n)) * 0.1

    def moving(centres: np.ndarray) -> np.ndarray:
        return planar_delays(KINECT, np.linspace(-50, 50, len(centres))) * fs

    _, res = beamformit_array(x, fs, FIXED, delays_fn=moving)
    want = planar_delays(KINECT, np.linspace(-50, 50, res.n_frames)) * fs
    assert np.array_equal(res.delays, np.rint(want - want[:, :1]).astype(int))
    with pytest.raises(BeamformError, match="shape"):
        beamformit_array(x, fs, FIXED, delays_fn=lambda c: np.zeros((len(c), 3)))
    with pytest.raises(BeamformError, match="non-finite"):
        beamformit_array(x, fs, FIXED, delays_fn=lambda c: np.full((len(c), 4), np.nan))


def test_batches_do_not_change_anything(monkeypatch):
    rng = np.random.default_rng(5)
    fs, n, pad = 8000, 8000 * 8, 32
    s, _ = bursts(rng, n + 2 * pad, fs)
    x = delayed(s, np.array([0, 2, -3, 5]), n, pad) + 0.02 * rng.standard_normal((4, n))
    y1, r1 = beamformit_array(x, fs, BeamformItConfig.kaldi())
    monkeypatch.setattr(bf, "GCC_BATCH_POINTS", 5 * 8192)  # 5 frames of 4000 samples (FFT 8192)
    monkeypatch.setattr(bf, "SUM_BATCH_SAMPLES", 3 * 4000)  # 3 hops of 2 x 2000 samples
    y2, r2 = beamformit_array(x, fs, BeamformItConfig.kaldi())
    assert np.array_equal(r1.delays, r2.delays) and np.array_equal(r1.values, r2.values)
    assert np.allclose(r1.weights, r2.weights, atol=1e-12)
    assert np.allclose(y1, y2, atol=1e-6)


def test_file_api_matches_array_and_writes_atomically(tmp_path):
    rng = np.random.default_rng(6)
    fs, n, pad = 8000, 8000 * 5, 32
    s, _ = bursts(rng, n + 2 * pad, fs)
    x = delayed(s, np.array([0, 1, -2, 4]), n, pad) + 0.01 * rng.standard_normal((4, n))
    x = np.round(x * 32768) / 32768
    src = tmp_path / "in.wav"
    sf.write(str(src), x.T, fs, subtype="PCM_16")
    dst = tmp_path / "out.wav"
    seen = []
    res = beamformit(src, dst, FIXED, progress=lambda done, total: seen.append((done, total)))
    y_file, rate = sf.read(str(dst))
    y_arr, res_arr = beamformit_array(x, fs, FIXED)
    assert rate == fs and len(y_file) == n
    assert np.max(np.abs(y_file - y_arr)) <= 1.5 / 32768
    assert np.array_equal(res.delays, res_arr.delays)
    assert seen and seen[-1][0] == seen[-1][1]
    with pytest.raises(OutputExistsError):
        beamformit(src, dst, FIXED)
    short = tmp_path / "short.wav"
    sf.write(str(short), x[:, :5000].T, fs, subtype="PCM_16")
    with pytest.raises(BeamformError, match="shorter than one BeamformIt window"):
        beamformit(short, tmp_path / "never.wav", FIXED)
    assert not (tmp_path / "never.wav").exists()
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []


# --------------------------------------------------------------------------- the tool's files


def small_result() -> bf.BeamformItResult:
    return bf.BeamformItResult(
        reference=0,
        gain=1.5,
        frame_starts=np.array([0, 4000]),
        delays=np.array([[0, 3], [0, -2]]),
        values=np.array([[1.0, 0.5123456], [1.0, 0.25]], np.float32),
        delays2=np.array([[0, 7], [0, 11]]),
        values2=np.array([[0.0, 0.125], [0.0, 0.0625]], np.float32),
        local_weights=np.array([[0.5, 0.5], [0.61234, 0.38766]]),
        weights=np.array([[0.5, 0.5], [0.5, 0.5]]),
        noise_frames=np.zeros((2, 2), bool),
        n_samples=16000 * 1 + 100,  # floor(n / S) = 4 -> 14 lines
        sample_rate=16000,
    )


def test_del_del2_weat_formats_line_by_line():
    res = small_result()
    lines = bf.format_del(res).splitlines(keepends=True)
    assert len(lines) == 4 + 10
    assert lines[0] == "0 -> 0 1.000000  3 0.512346 \n"
    assert lines[1] == "250 -> 0 1.000000  -2 0.250000 \n"
    assert lines[2] == "500 -> 0 1.000000  -2 0.250000 \n"  # padding repeats the last frame
    assert lines[13] == "3250 -> 0 1.000000  -2 0.250000 \n"
    lines2 = bf.format_del(res, second=True).splitlines(keepends=True)
    assert lines2[0] == "0 -> 0 0.000000  7 0.125000 \n" and len(lines2) == 14
    assert bf.format_weat(res) == "0 0 0.5000 0.5000 \n0 1 0.6123 0.3877 \n"


@pytest.mark.parametrize("padding,extra,lines", [(1, 10, 14), (1, 0, 4), (1, 3, 7), (0, 10, 2)])
def test_del_padding_follows_do_delays_padding_and_extra_delays_padding(padding, extra, lines):
    res = dataclasses.replace(small_result(),
                              config=BeamformItConfig(do_delays_padding=padding, extra_delays_padding=extra))
    for second in (False, True):
        text = bf.format_del(res, second=second).splitlines()
        assert len(text) == lines
        assert text[-1].startswith(f"{250 * (lines - 1)} ->")
    parsed = BeamformItConfig.from_text("do_delays_padding = 0\nextra_delays_padding = 0\noutput_format = 2\n")
    assert (parsed.do_delays_padding, parsed.extra_delays_padding, parsed.output_format) == (0, 0, 2)


def test_16_bit_output_rounds_32767_x_as_the_tool():
    x = np.array([0.25, -0.25, 1.0, -1.0, 1.2, -1.3, 0.5 / 32767, 1.5 / 32767, 2.5 / 32767, -1.5 / 32767])
    assert bf.tool_pcm16(x).tolist() == [8192, -8192, 32767, -32767, 32767, -32768, 0, 2, 2, -2]


def test_a_16_bit_beam_is_the_float_beam_written_as_the_tool_writes_it(tmp_path):
    rng = np.random.default_rng(16)
    fs, n, pad = 8000, 8000 * 5, 32
    s, _ = bursts(rng, n + 2 * pad, fs)
    x = np.round((delayed(s, np.array([0, 1, -2, 4]), n, pad) + 0.01 * rng.standard_normal((4, n))) * 32768) / 32768
    src = tmp_path / "in.wav"
    sf.write(str(src), x.T, fs, subtype="PCM_16")
    beamformit(src, tmp_path / "f.wav", FIXED, subtype="FLOAT")
    beamformit(src, tmp_path / "i.wav", FIXED, subtype="PCM_16")
    y_float, _ = sf.read(str(tmp_path / "f.wav"), dtype="float32")
    y_int, _ = sf.read(str(tmp_path / "i.wav"), dtype="int16")
    expect = np.clip(np.rint(np.float32(32767) * y_float), -32768, 32767).astype(np.int16)
    assert np.array_equal(y_int, expect)
    assert not np.array_equal(y_int, np.clip(np.floor(32768 * y_float.astype(np.float64)), -32768, 32767))


@pytest.mark.parametrize("output_format,input_subtype,requested,expect", [
    (None, "PCM_16", None, "PCM_16"), (None, "FLOAT", None, "FLOAT"), (0, "FLOAT", None, "FLOAT"),
    (2, "FLOAT", None, "PCM_16"), (1, "FLOAT", None, "PCM_16"), (3, "PCM_16", None, "FLOAT"),
    (None, "PCM_16", "FLOAT", "FLOAT"), (3, "PCM_16", "FLOAT", "FLOAT"),
])
def test_output_format_sets_the_sample_format(output_format, input_subtype, requested, expect):
    cfg = BeamformItConfig(output_format=output_format)
    assert bf.output_subtype(cfg, input_subtype, requested) == expect


def test_output_format_against_a_different_requested_format_or_out_of_range():
    with pytest.raises(UsageError, match="contradicts the BeamformIt config's output_format = 2"):
        bf.output_subtype(BeamformItConfig(output_format=2), "PCM_16", "FLOAT")
    with pytest.raises(UsageError, match="output_format = 4 must be"):
        BeamformItConfig(output_format=4)
    with pytest.raises(UsageError, match="do_delays_padding = 2 must be 0 or 1"):
        BeamformItConfig(do_delays_padding=2)


def test_write_tool_files(tmp_path):
    res = small_result()
    paths = write_tool_files(res, tmp_path / "show")
    assert [p.name for p in paths] == ["show.del", "show.del2", "show.weat", "show.info"]
    assert (tmp_path / "show.del").read_text() == bf.format_del(res)
    assert (tmp_path / "show.info").read_text() == ""
    with pytest.raises(OutputExistsError):
        write_tool_files(res, tmp_path / "show")
    write_tool_files(res, tmp_path / "show", overwrite=True)


# --------------------------------------------------------------------------- configuration


def test_config_defaults_and_kaldi():
    c = BeamformItConfig()
    assert (c.window_size, c.scroll_size, c.delays_margin, c.nbest_amount) == (500, 250, 30, 4)
    assert (c.do_noise_threshold, c.do_avoid_bad_frames, c.do_compute_reference) == (0, 0, 1)
    k = BeamformItConfig.kaldi()
    assert (k.do_noise_threshold, k.noise_percent, k.do_avoid_bad_frames) == (1, 10, 1)
    assert k.replace(window_size=50, scroll_size=25).window_size == 50


def test_config_file_parsing(tmp_path):
    path = tmp_path / "beamformit.cfg"
    path.write_text(
        "# Kaldi's conf/beamformit.cfg\n"
        "scroll_size = 250\n"
        "window_size = 500 ms  # the tool reads the first word\n"
        "nbest_amount = 4\n"
        "do_noise_threshold = 1\n"
        "noise_percent = 10\n"
        "trans_weight_multi = 25\n"
        "trans_weight_nbest = 25.5\n"
        "print_features = 1\n"
        "do_avoid_bad_frames = 1\n"
        "do_compute_reference = 1\n"
        "do_use_uem_file = 0\n"
        "do_adapt_weights = 1\n"
        "do_write_sph_files = 1\n"
        "do_compute_skew = 0\n"
        "\n"
        "reference_channel=2\n"
        "delays_margin 30\n"
    )
    cfg = BeamformItConfig.from_file(path)
    assert cfg == BeamformItConfig.kaldi().replace(trans_weight_nbest=25.5, reference_channel=2)
    assert isinstance(cfg.window_size, int) and isinstance(cfg.trans_weight_nbest, float)
    bad = tmp_path / "bad.cfg"
    bad.write_text("window_sise = 500\n")
    with pytest.raises(UsageError, match="unknown BeamformIt option 'window_sise'") as info:
        BeamformItConfig.from_file(bad)
    assert "window_size" in str(info.value) and "delays_margin" in str(info.value)
    bad.write_text("window_size =\n")
    with pytest.raises(UsageError, match="expected 'name = value'"):
        BeamformItConfig.from_file(bad)
    bad.write_text("do_compute_skew = 1\n")
    with pytest.raises(UsageError, match="not implemented"):
        BeamformItConfig.from_file(bad)
    bad.write_text("window_size = long\n")
    with pytest.raises(UsageError, match="not a number"):
        BeamformItConfig.from_file(bad)
    bad.write_text("nbest_amount = 1\n")
    with pytest.raises(UsageError, match="nbest_amount"):
        BeamformItConfig.from_file(bad)
    with pytest.raises(UsageError, match="cannot read"):
        BeamformItConfig.from_file(tmp_path / "missing.cfg")


def test_reference_channel_out_of_range():
    x = np.zeros((2, 20000))
    x[:, ::7] = 0.1
    with pytest.raises(UsageError, match="reference_channel = 5"):
        beamformit_array(x, 8000, FIXED.replace(reference_channel=5))


def test_one_channel_and_many_channels():
    rng = np.random.default_rng(7)
    fs, n, pad = 8000, 8000 * 5, 32
    x1 = rng.standard_normal((1, n)) * 0.1
    y1, r1 = beamformit_array(x1, fs)
    assert r1.reference == 0 and np.all(r1.weights == 1.0) and np.all(r1.delays == 0)
    assert np.allclose(y1[4000 : n - 4000], r1.gain * x1[0, 4000 : n - 4000], atol=1e-6)
    lags = np.array([0, 2, -3, 5, 1, -1, 4])  # 7 channels: the joint Viterbi runs in blocks of 3 and 4
    s, _ = bursts(rng, n + 2 * pad, fs, on_s=5, off_s=0.1)
    x7 = delayed(s, lags, n, pad) + 0.01 * rng.standard_normal((7, n))
    _, r7 = beamformit_array(x7, fs)
    assert np.all(r7.delays == lags - lags[r7.reference])
