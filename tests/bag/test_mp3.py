"""MP3 timing: the codec delay of LAME + mpg123, LAME/Xing tags, and MP3 bags aligned to the sample."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from tests.bag.bagmaker import T0, lame_info_frame, mp3_frames, mp3_packets
from vbcli.bag import types as T
from vbcli.bag.extract import ExtractOptions, extract_bag
from vbcli.bag.mp3 import (
    DECODER_DELAY,
    LAME_ENCODER_DELAY,
    STANDARD_DELAY,
    Mp3FrameCounter,
    codec_trim,
    crc16,
    info_tag,
    is_mp3_start,
)
from vbcli.bag.writer import BagWriter


def lag_of(ref: np.ndarray, out: np.ndarray, most: int = 3000) -> int:
    """Samples by which ``out`` lags ``ref`` (peak of the cross-correlation within +-``most``)."""
    size = 1 << int(np.ceil(np.log2(len(ref) + len(out))))
    xc = np.fft.irfft(np.fft.rfft(out, size) * np.conj(np.fft.rfft(ref, size)), size)
    window = np.concatenate([xc[-most:], xc[:most + 1]])
    return int(np.argmax(np.abs(window))) - most


def bursts(rate: int, channels: int, seconds: float, onsets: tuple[float, ...], seed: int = 0) -> np.ndarray:
    """Noise bursts (50 ms Gaussian envelopes), different in each channel: (samples, channels) int16."""
    t = np.arange(round(rate * seconds)) / rate
    env = sum(np.exp(-(((t - on) / 0.05) ** 2)) for on in onsets)
    noise = np.random.default_rng(seed).standard_normal((len(t), channels))
    return (6000 * noise * np.asarray(env)[:, None]).astype(np.int16)


def mp3_bag(path: Path, pcm: np.ndarray, rate: int, step: int, lost: frozenset[int] = frozenset(),
            first: bytes = b"", flush: bool = False) -> list[bytes]:
    """An audio_capture-style bag: AudioInfo + AudioData packets stamped at their first input sample."""
    packets = mp3_packets(pcm, rate, step, kbps=64 * pcm.shape[1], flush=flush)
    with BagWriter(path) as bag:
        bag.write("/audio/audio_info", T.AUDIO_INFO, T0,
                  bag.msgs.audio_info(pcm.shape[1], rate, coding_format="mp3"))
        for k, data in enumerate(packets):
            if k == 0:
                data = first + data
            if data and k not in lost:
                bag.write("/audio/audio", T.AUDIO_DATA, T0 + k * step * 10**9 // rate, bag.msgs.audio_data(data))
    return packets


def test_crc16_is_crc16_arc() -> None:
    assert crc16(b"123456789") == 0xBB3D  # the catalogued check value of CRC-16/ARC


@pytest.mark.parametrize(("rate", "channels"), [(16000, 1), (16000, 2), (44100, 1), (44100, 2), (48000, 1),
                                                (48000, 2)])
def test_lame_and_mpg123_delay_is_576_plus_529(rate: int, channels: int) -> None:
    """The known answer the automatic trim relies on, measured on this machine's lameenc + libsndfile."""
    pcm = bursts(rate, channels, 1.0, (0.3, 0.7))
    data = b"".join(mp3_packets(pcm, rate, rate, kbps=64 * channels))
    out, got_rate = sf.read(io.BytesIO(data), dtype="float64", always_2d=True)
    assert got_rate == rate and out.shape[1] == channels
    assert LAME_ENCODER_DELAY + DECODER_DELAY == STANDARD_DELAY == 1105
    for c in range(channels):
        assert lag_of(pcm[:, c].astype(float), out[:, c]) == STANDARD_DELAY


def test_info_tag_read_as_mpg123_reads_it() -> None:
    """The test's LAME tag is real: libsndfile/mpg123 trims by it to the exact input; info_tag reads it."""
    rate = 44100
    pcm = bursts(rate, 2, 1.0, (0.4,))
    data = b"".join(mp3_packets(pcm, rate, rate, kbps=128, flush=True))
    counter = Mp3FrameCounter()
    counter.feed(data)
    padding = counter.frames * 1152 - LAME_ENCODER_DELAY - len(pcm)
    tag_frame = lame_info_frame(data, counter.frames, LAME_ENCODER_DELAY, padding)
    out, _ = sf.read(io.BytesIO(tag_frame + data), dtype="float64", always_2d=True)
    assert len(out) == len(pcm) and lag_of(pcm[:, 0].astype(float), out[:, 0]) == 0  # mpg123's gapless trim
    tag = info_tag(tag_frame, offset=100)
    assert tag is not None
    assert (tag.marker, tag.encoder, tag.frames, tag.enc_delay, tag.enc_padding, tag.samples) == (
        "Info", "LAME3.100", counter.frames, 576, padding, 1152)
    assert tag.offset == 100 + 4 + 32  # after the header and the MPEG-1 stereo side information
    bad = info_tag(lame_info_frame(data, counter.frames, 576, padding, crc_ok=False))
    assert bad is not None and bad.encoder == "LAME3.100" and bad.enc_delay is None
    assert info_tag(data[:417]) is None  # an audio frame


def test_codec_trim_choices() -> None:
    plain = codec_trim(None, 100, 16000)
    assert (plain.start, plain.end) == (1105, 0)
    assert "1105 decoded samples (69.1 ms)" in plain.note and "no LAME tag" in plain.note
    tag = info_tag(lame_info_frame(b"\xff\xfb\x90\x64", 50, 576, 1000))  # MPEG-1 128 kbit/s 44.1 kHz stereo
    assert tag is not None
    full = codec_trim(tag, 51, 44100)
    assert (full.start, full.end) == (1152 + 576 + 529, 1000 - 529)
    assert "Info tag frame (1152 samples" in full.note and "LAME3.100 tag" in full.note
    assert codec_trim(tag, 40, 44100).end == 0  # frames lost or cut: the tag's padding is not at this end
    given = codec_trim(tag, 51, 44100, delay=300)
    assert (given.start, given.end) == (1152 + 300, 0) and "--mp3-delay" in given.note
    assert codec_trim(None, 10, 16000, delay=0).start == 0


@pytest.mark.parametrize(("rate", "channels"), [(16000, 1), (44100, 2)])
def test_mp3_bag_comes_out_aligned(tmp_path: Path, rate: int, channels: int) -> None:
    pcm = bursts(rate, channels, 3.0, (0.5, 1.4, 2.5))
    mp3_bag(tmp_path / "a.bag", pcm, rate, rate // 10)
    m = extract_bag([tmp_path / "a.bag"], tmp_path / "t").manifest
    assert m.time_base_ns == T0
    out, _ = sf.read(str(tmp_path / "t/audio.wav"), dtype="float64", always_2d=True)
    for c in range(channels):
        assert abs(lag_of(pcm[:, c].astype(float), out[:, c])) <= 2  # was 1105 before the trim
    assert "the first 1105 decoded samples" in m.source.notes and "standard encoder delay 576" in m.source.notes


def test_mp3_bag_with_a_lame_tag_uses_its_delay_and_padding(tmp_path: Path) -> None:
    rate = 16000
    pcm = bursts(rate, 1, 2.0, (0.5, 1.3))
    packets = mp3_packets(pcm, rate, rate // 10, flush=True)
    counter = Mp3FrameCounter()
    for p in packets:
        counter.feed(p)
    # a stream that states a delay of 600 (one LAME does not use: it must come from the tag) and its padding
    tag = lame_info_frame(packets[0] or packets[1], counter.frames, 600, counter.frames * 576 - 600 - len(pcm))
    mp3_bag(tmp_path / "a.bag", pcm, rate, rate // 10, first=tag, flush=True)
    m = extract_bag([tmp_path / "a.bag"], tmp_path / "t").manifest
    out, _ = sf.read(str(tmp_path / "t/audio.wav"), dtype="float64", always_2d=True)
    assert lag_of(pcm[:, 0].astype(float), out[:, 0]) == 576 - 600  # trimmed by the tag's value, not LAME's
    assert m.streams.audio is not None and m.streams.audio.samples == len(pcm)  # the padding too
    assert f"the first {576 + 600 + 529} decoded samples" in m.source.notes
    assert "encoder delay 600 stated by the stream's LAME3.100 tag" in m.source.notes


@pytest.mark.parametrize(("delay", "lag"), [(0, 1105), (1000, 105)])
def test_mp3_delay_option(tmp_path: Path, delay: int, lag: int) -> None:
    rate = 16000
    pcm = bursts(rate, 1, 2.0, (0.6, 1.2))
    mp3_bag(tmp_path / "a.bag", pcm, rate, rate // 10)
    m = extract_bag([tmp_path / "a.bag"], tmp_path / "t", ExtractOptions(mp3_delay=delay)).manifest
    out, _ = sf.read(str(tmp_path / "t/audio.wav"), dtype="float64", always_2d=True)
    assert lag_of(pcm[:, 0].astype(float), out[:, 0]) == lag
    assert f"the codec delay {delay} given with --mp3-delay" in m.source.notes


def test_mp3_gap_at_its_place_after_the_trim(tmp_path: Path) -> None:
    """Packets 20-24 (2.0-2.5 s of input) are lost: zeros where their frames were, later audio aligned."""
    rate, step = 16000, 1600
    pcm = bursts(rate, 1, 4.0, (0.8, 1.6, 2.9, 3.5))
    packets = mp3_bag(tmp_path / "g.bag", pcm, rate, step, lost=frozenset(range(20, 25)))
    counter = Mp3FrameCounter()
    counted = [counter.feed(p) for p in packets]
    before, lost = sum(counted[:20]), sum(counted[20:25])
    m = extract_bag([tmp_path / "g.bag"], tmp_path / "t").manifest
    a = m.streams.audio
    assert a is not None
    assert [(g.kind, g.start_sample, g.length_samples) for g in a.gaps] == [("gap", before - 1105, lost)]
    out, _ = sf.read(str(tmp_path / "t/audio.wav"), dtype="float64", always_2d=True)
    ref = pcm[:, 0].astype(float)
    start, end = a.gaps[0].start_sample, a.gaps[0].start_sample + a.gaps[0].length_samples
    assert not out[start:end].any()
    for on in (0.8, 1.6, 2.9, 3.5):  # every burst, before and after the gap, at its sample
        sel = np.zeros_like(ref)
        span = slice(round((on - 0.15) * rate), round((on + 0.15) * rate))
        sel[span] = ref[span]
        assert abs(lag_of(sel, out[:, 0])) <= 2, on


def test_mp3_cut_mid_frame_still_decodes(tmp_path: Path) -> None:
    """--start lands inside a frame (packets are LAME's byte chunks): the partial frame is skipped."""
    rate = 16000
    pcm = bursts(rate, 1, 4.0, (1.6, 2.5, 3.3))
    mp3_bag(tmp_path / "a.bag", pcm, rate, rate // 10)
    m = extract_bag([tmp_path / "a.bag"], tmp_path / "t", ExtractOptions(start_s=1.0)).manifest
    a = m.streams.audio
    assert a is not None and "the stream starts mid-frame: its first" in m.source.notes
    out, _ = sf.read(str(tmp_path / "t/audio.wav"), dtype="float64", always_2d=True)
    first = round((m.time_base_ns - T0) * rate / 1e9)
    assert first == rate
    assert 3 * rate - 4 * 576 < a.samples < 3 * rate  # less the trim and the frames the cut stream never got
    # the time base is the first packet's stamp: late by the encoder's packet lag, under 3 frames here
    assert 0 <= lag_of(pcm[first:, 0].astype(float), out[:, 0]) < 3 * 576


def test_counter_skips_a_partial_first_frame_and_a_false_sync() -> None:
    data = b"".join(mp3_packets(bursts(16000, 1, 1.0, (0.5,)), 16000, 16000))
    whole = Mp3FrameCounter()
    whole.feed(data)
    junk = bytes(range(7, 40)) + b"\xff\xf3\x64\xc4" + bytes(20)  # a plausible MPEG-2 header not followed by one
    counter = Mp3FrameCounter()
    counted = sum(counter.feed(junk + data[i:i + 100]) if i == 0 else counter.feed(data[i:i + 100])
                  for i in range(0, len(data), 100))
    assert counter.start == len(junk) and whole.start == 0
    assert (counter.frames, counted) == (whole.frames, whole.frames * 576)


def frame_bag(path: Path, frames: list[bytes], rate: int, channels: int, info: bool = True) -> None:
    """audio_capture's normal output: one MPEG frame per AudioData message, stamped at its first sample."""
    spf = 1152 if rate >= 32000 else 576
    with BagWriter(path) as bag:
        if info:
            bag.write("/audio/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(channels, rate, coding_format="mp3"))
        for k, frame in enumerate(frames):
            bag.write("/audio/audio", T.AUDIO_DATA, T0 + k * spf * 10**9 // rate, bag.msgs.audio_data(frame))


@pytest.mark.parametrize("first", [0.0, 0.6])  # loud first frames (length estimate short) or quiet (long)
def test_vbr_stream_without_xing_header_decodes_to_its_frames(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                                first: float) -> None:
    """libsndfile's length of such a stream is a guess from the first frame's bitrate: every frame comes out."""
    rate, onsets = 44100, (first, 1.2, 1.9, 2.6)
    pcm = bursts(rate, 2, 3.0, onsets, seed=3)
    frames = mp3_frames(pcm, rate)
    assert info_tag(frames[0]) is None  # no Xing/Info frame
    assert len({f[2] >> 4 for f in frames}) > 3  # VBR: many bitrates
    frame_bag(tmp_path / "v.bag", frames, rate, 2)
    m = extract_bag([tmp_path / "v.bag"], tmp_path / "t").manifest
    a = m.streams.audio
    assert a is not None and (a.channels, a.sample_rate_hz) == (2, rate)
    out, _ = sf.read(str(tmp_path / "t/audio.wav"), dtype="float64", always_2d=True)
    assert len(out) == a.samples == len(frames) * 1152 - STANDARD_DELAY
    for c in range(2):
        ref = pcm[:, c].astype(float)
        for on in onsets:  # every burst at its sample
            sel = np.zeros_like(ref)
            span = slice(max(0, round((on - 0.15) * rate)), round((on + 0.15) * rate))
            sel[span] = ref[span]
            assert abs(lag_of(sel, out[:, c])) <= 2, on
    # after the last burst only the encoder's padding: silence, not audio repeated from earlier
    assert np.sqrt(np.mean(out[round(2.9 * rate):] ** 2)) < 1e-3 * np.sqrt(np.mean(out**2))
    assert not [r for r in caplog.records if r.levelname == "WARNING" and "MP3" in r.getMessage()]


def test_one_frame_per_message_is_recognised_as_mp3(tmp_path: Path) -> None:
    """No AudioInfo, each message one frame (audio_capture's output): the frame header says MP3."""
    rate = 44100
    pcm = bursts(rate, 2, 1.0, (0.3, 0.7))
    frames = mp3_frames(pcm, rate)
    assert is_mp3_start(frames[0]) and not is_mp3_start(frames[0][:-1])  # a whole frame, not a part of one
    frame_bag(tmp_path / "v.bag", frames, rate, 2, info=False)
    m = extract_bag([tmp_path / "v.bag"], tmp_path / "t").manifest
    a = m.streams.audio
    assert a is not None and (a.channels, a.sample_rate_hz, a.samples) == (2, rate, len(frames) * 1152 - 1105)
    assert "MP3 frame headers" in m.source.notes
