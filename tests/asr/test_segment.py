import io
import sys

import numpy as np
import pytest
import soundfile as sf

from vbcli.asr.refs import Utterance
from vbcli.asr.segment import (
    AudioSource,
    cut_by_energy,
    cut_by_segments,
    frame_energies_db,
    match_regions,
    speech_regions,
    to_pcm16,
)
from vbcli.errors import ScoreError


def test_cut_by_segments_with_collar_clipped():
    utts = [Utterance("a", "s", "x", 0.05, 1.0), Utterance("b", "s", "y", 1.5, 2.0)]
    cuts = cut_by_segments(utts, 16000, 32000, collar_s=0.1)
    assert [(c.id, c.start, c.stop) for c in cuts] == [("a", 0, 17600), ("b", 22400, 32000)]


def test_segments_past_the_end_are_an_error():
    utts = [Utterance("a", "s", "x", 0.0, 1.0), Utterance("late", "s", "y", 1.5, 2.5)]
    with pytest.raises(ScoreError, match=r"1 segment\(s\) end after the audio \(2.000 s\): late \(2.500 s\)"):
        cut_by_segments(utts, 16000, 32000, 0.1, "x.wav")


def bursts(rate=16000, spans=((0.5, 1.2), (1.6, 2.0), (3.0, 3.8)), length_s=4.5, seed=0):
    rng = np.random.default_rng(seed)
    x = 0.001 * rng.standard_normal(int(length_s * rate))
    for a, b in spans:
        i, j = int(a * rate), int(b * rate)
        x[i:j] += 0.3 * np.sin(2 * np.pi * 300 * np.arange(j - i) / rate)
    return x


def test_energy_regions_find_bursts():
    x = bursts()
    energy = frame_energies_db(iter(np.array_split(x, 7)), 160)
    assert energy.size == x.size // 160 + (1 if x.size % 160 else 0)
    regions = speech_regions(energy)
    assert regions == [(50, 120), (160, 200), (300, 380)]


def test_match_regions_merges_closest_and_splits_longest():
    energy = np.zeros(500)
    regions = [(50, 120), (160, 200), (300, 380)]
    assert match_regions(regions, energy, 2) == [(50, 200), (300, 380)]
    energy[340] = -50.0  # the quietest frame inside the longest region (300-380)
    assert match_regions(regions, energy, 4) == [(50, 120), (160, 200), (300, 340), (340, 380)]


def test_cut_by_energy_on_a_file(tmp_path):
    path = tmp_path / "b.wav"
    sf.write(str(path), bursts(), 16000, subtype="PCM_16")
    utts = [Utterance(f"u{i}", "s", "w") for i in range(3)]
    cuts = cut_by_energy(AudioSource(path), utts, collar_s=0.1)
    assert [(c.start, c.stop) for c in cuts] == [(6400, 20800), (24000, 33600), (46400, 62400)]


def test_audio_source_channels_and_stdin(tmp_path, monkeypatch):
    x = np.stack([np.full(1000, 0.25), np.full(1000, -0.5)])
    path = tmp_path / "st.wav"
    sf.write(str(path), x.T, 8000, subtype="FLOAT")
    with pytest.raises(ScoreError, match="(?s)2 channels.*--channel"):
        AudioSource(path)
    with pytest.raises(ScoreError, match="no channel 3"):
        AudioSource(path, 2)
    src = AudioSource(path, 1)
    np.testing.assert_allclose(src.read(10, 20), -0.5)
    buf = io.BytesIO()
    sf.write(buf, x.T, 8000, subtype="FLOAT", format="WAV")
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(buf.getvalue())))
    stdin_src = AudioSource("-", 0)
    assert stdin_src.name == "<stdin>" and stdin_src.samples == 1000
    np.testing.assert_allclose(stdin_src.read(0, 5), 0.25)


def test_to_pcm16_resamples_to_16k():
    rate = 48000
    t = np.arange(rate) / rate
    pcm = to_pcm16(0.5 * np.sin(2 * np.pi * 1000 * t), rate)
    assert pcm.dtype == np.int16 and pcm.size == 16000
    spectrum = np.abs(np.fft.rfft(pcm.astype(float)))
    assert int(np.argmax(spectrum)) == 1000  # 1 Hz bins over one second
    assert abs(int(pcm.max()) - 16384) < 200
