"""The sample clock, sample formats and per-channel assembly."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vbcli.bag.audio import (
    Assembler,
    AudioFormat,
    SampleClock,
    StampRate,
    channel_number,
    check_finite,
    describe_gaps,
    likely_rate,
    merge_lanes,
)
from vbcli.errors import AudioFormatError, BagError
from vbcli.take import Gap

RATE = 16000


@settings(max_examples=60, deadline=None)
@given(st.integers(64, 2048), st.lists(st.booleans(), min_size=2, max_size=40),
       st.integers(-2_000_000, 2_000_000), st.integers(-20, 20))
def test_clock_recovers_dropped_chunks(n: int, dropped: list[bool], base_offset: int, jitter_us: int) -> None:
    """Chunks of n samples, some dropped: each run of k dropped chunks is one gap of k*n samples."""
    dropped[0] = False
    base = 1_700_000_000_000_000_000 + base_offset
    clock = SampleClock(RATE, base, None, "first", "/a")
    expected = []
    run = 0
    for i, gone in enumerate(dropped):
        if gone:
            run += 1
            continue
        if run:
            expected.append(("gap", (i - run) * n, run * n))
            run = 0
        stamp = base + round(i * n * 1e9 / RATE) + (jitter_us * 1000 if i else 0)  # +-20 us of jitter
        clock.place(stamp, n)
    kept = len(dropped) - run  # trailing drops are not seen
    assert clock.written == kept * n
    assert [(g.kind, g.start_sample, g.length_samples) for g in clock.gaps] == expected


def test_clock_overlap_and_backwards() -> None:
    clock = SampleClock(RATE, 0, None, "first", "/a")
    assert clock.place(0, 1000) == (0, 0)
    assert clock.place(round(400 * 1e9 / RATE), 1000) == (0, 600)  # repeats 600 samples
    assert clock.gaps[0].kind == "overlap" and clock.gaps[0].length_samples == 600
    assert clock.written == 1400
    assert clock.place(round(1400 * 1e9 / RATE) + 10_000_000, 1000) == (0, 0)  # 160 samples of jitter
    with pytest.raises(BagError, match="backwards"):
        clock.place(10, 1000)


def test_clock_end_stamps() -> None:
    clock = SampleClock(RATE, 0, None, "end", "/a")
    assert clock.first_sample_ns(64_000_000, 1024) == 0


def test_decode_formats() -> None:
    x = np.array([[1, -2], [300, -32768]], np.int16)
    assert np.array_equal(AudioFormat(2, RATE, "S16LE").decode(x.tobytes(), "m"), x)
    assert np.array_equal(AudioFormat(2, RATE, "S16BE").decode(x.byteswap().tobytes(), "m"), x)
    v = np.array([1, -1, 8388607, -8388608], np.int32)
    packed = b"".join(int(s).to_bytes(3, "little", signed=True) for s in v)
    assert np.array_equal(AudioFormat(1, RATE, "S24LE").decode(packed, "m")[:, 0], v << 8)
    with pytest.raises(AudioFormatError, match="not a whole number of frames"):
        AudioFormat(2, RATE, "S16LE").decode(b"\0" * 6, "m")
    with pytest.raises(AudioFormatError, match="unknown audio sample format"):
        AudioFormat(2, RATE, "U7")


def test_assembler_aligns_lanes() -> None:
    out: list[np.ndarray] = []
    asm = Assembler(2, np.dtype(np.int16), out.append)
    a = np.arange(10, dtype=np.int16)[:, None]
    asm.push(0, 0, a[:6])
    assert out == []  # lane 1 has nothing yet
    asm.push(1, 2, a[:3])  # two zeros then 3 samples
    asm.push(0, 0, a[6:])
    assert asm.finish() == [0, 5]
    got = np.concatenate(out)
    assert got.shape == (10, 2)
    assert np.array_equal(got[:, 0], a[:, 0])
    assert np.array_equal(got[:, 1], [0, 0, 0, 1, 2, 0, 0, 0, 0, 0])


def test_channel_number() -> None:
    assert channel_number("/audio/channel12") == 12
    assert channel_number("/mic3/raw") == 3
    assert channel_number("/audio") is None


def test_mp3_frame_counter_and_splice() -> None:
    import lameenc

    from vbcli.bag.mp3 import Edit, Mp3FrameCounter, splice

    enc = lameenc.Encoder()
    enc.set_bit_rate(128)
    enc.set_in_sample_rate(44100)
    enc.set_channels(2)
    data = bytes(enc.encode(np.zeros((44100, 2), np.int16).tobytes())) + bytes(enc.flush())
    counter = Mp3FrameCounter()
    total = sum(counter.feed(data[i:i + 1000]) for i in range(0, len(data), 1000))  # frames split across packets
    assert (counter.rate, counter.channels) == (44100, 2)
    assert total == counter.frames * 1152 and 44100 <= total < 44100 + 4 * 1152
    x = np.arange(20).reshape(-1, 1)
    out = np.concatenate(list(splice([x[:7], x[7:13], x[13:]], [Edit(5, zeros=3), Edit(10, trim=4), Edit(20, zeros=2)])))
    assert list(out[:, 0]) == [0, 1, 2, 3, 4, 0, 0, 0, 5, 6, 7, 8, 9, 14, 15, 16, 17, 18, 19, 0, 0]


def test_confirmation_by_the_next_chunk() -> None:
    n = 1000
    clock = SampleClock(RATE, 0, None, "first", "/a")
    clock.place(0, n)
    late = round(1600 * 1e9 / RATE)  # 600 samples late (tolerance 500)
    # the next chunk is back on time: offset(next) - n = 0 -> a lone outlier
    assert clock.place(late, n, confirm=0) == (0, 0)
    # a real gap: the next chunk is late too (by 700): the smaller offset is the gap
    clock2 = SampleClock(RATE, 0, None, "first", "/a")
    clock2.place(0, n)
    assert clock2.place(late, n, confirm=700) == (600, 0)
    assert clock2.gaps[0].length_samples == 600


def test_merge_lanes_names_one_channel_and_joins_all() -> None:
    lanes = ["/a/ch0", "/a/ch1", "/a/ch2"]
    gaps = [Gap("gap", 512, 256, 30 + i, lane) for i, lane in enumerate(lanes)]  # the same gap in every lane
    gaps += [Gap("gap", 1024, 256, 50, "/a/ch1"), Gap("gap", 1024, 256, 51, "/a/ch2")]  # in two of three
    assert merge_lanes(gaps, lanes) == [Gap("gap", 512, 256, 30, None), Gap("gap", 1024, 256, 50, "/a/ch1"),
                                        Gap("gap", 1024, 256, 51, "/a/ch2")]
    assert merge_lanes([Gap("overlap", 9, 3, 1)], ["/a"]) == [Gap("overlap", 9, 3, 1)]


def test_describe_gaps_says_where_and_which_channel() -> None:
    gaps = [Gap("gap", 100 * i, 10, 0, "ch2" if i % 2 else None) for i in range(7)] + [Gap("overlap", 5, 2, 0)]
    text = describe_gaps(gaps, most=5)
    assert text.startswith("7 gaps (70 samples zero-filled: 10 at sample 0 in all channels, 10 at sample 100 in ch2,")
    assert "10 at sample 400 in all channels, 2 more), 1 overlaps (2 samples trimmed: 2 at sample 5 in all" in text
    assert describe_gaps([]) == "0 gaps (0 samples zero-filled), 0 overlaps (0 samples trimmed)"


def test_clock_rounds_mp3_gaps_to_whole_frames() -> None:
    clock = SampleClock(RATE, 0, 100, "first", "/mp3", channel="ch1")
    clock.place(0, 576, quantum=576)
    late = 576 + 1000  # 1000 samples missing by the stamp: whole 576-sample frames are lost, so 2 frames
    assert clock.place(round(late * 1e9 / RATE), 576, quantum=576) == (1152, 0)
    assert clock.gaps == [Gap("gap", 576, 1152, round(late * 1e9 / RATE), "ch1")]


def chunk_stamps(n: int, chunks: int, rate: int) -> list[int]:
    return [round(i * n * 1e9 / rate) for i in range(chunks)]


def test_stamp_rate_is_the_samples_per_second_of_stamp_time() -> None:
    steady = StampRate()
    for t in chunk_stamps(1024, 80, 16000):
        steady.add(t, 1024)
    assert steady.overall() == pytest.approx(16000) and steady.local() == pytest.approx(16000)
    assert steady.disagrees(16000) is None and steady.disagrees(17000) is None  # within 10 %
    assert steady.disagrees(48000) == pytest.approx(16000) and steady.disagrees(14000) == pytest.approx(16000)
    lossy = StampRate()  # a quarter of the chunks lost in one run: the overall rate is low, the local one right
    for i, t in enumerate(chunk_stamps(1024, 80, 16000)):
        if not 20 <= i < 40:
            lossy.add(t, 1024)
    overall, local = lossy.overall(), lossy.local()
    assert overall is not None and overall < 13000 and local == pytest.approx(16000)
    assert lossy.disagrees(16000) is None
    bursts = StampRate()  # stamped in bursts of 4 chunks when received: the local rates scatter, the overall holds
    stamps = chunk_stamps(1024, 160, 16000)
    for i in range(160):
        bursts.add(stamps[i // 4 * 4 + 3] + i % 4, 1024)
    assert bursts.overall() == pytest.approx(16000, rel=0.03) and bursts.disagrees(16000) is None
    short = StampRate()  # under a second of stamps: no verdict
    for t in chunk_stamps(1024, 10, 16000):
        short.add(t, 1024)
    assert short.disagrees(48000) is None
    frozen = StampRate()  # stamps that hardly advance (0.6 ms per chunk) imply no audio rate: left to the overlap check
    for i in range(2000):
        frozen.add(i * 600_000, 1024)
    assert (frozen.local() or 0) > 1_000_000 and frozen.disagrees(16000) is None
    assert likely_rate(15990.0) == 16000 and likely_rate(44050.2) == 44100 and likely_rate(30000.4) == 30000


def test_clock_samples_ignores_the_stamps_after_the_first() -> None:
    clock = SampleClock(RATE, 0, None, "first", "/a", clock="samples")
    assert [clock.place(t, 1000) for t in (0, 0, 10**9, 5 * 10**8)] == [(0, 0)] * 4  # early, late, backwards
    assert clock.written == 4000 and clock.gaps == []
    assert clock.stamp_rate.total == 4000


def test_non_finite_float_samples_are_refused() -> None:
    fmt = AudioFormat(2, RATE, "F32LE", origin="--audio-format")
    x = np.zeros((4, 2), np.float32)
    check_finite(x, "/a message 1", fmt)
    check_finite(np.full((2, 2), 7, np.int16), "/a message 1", fmt)  # integers are always finite
    x[2, 1] = np.inf
    with pytest.raises(AudioFormatError, match=r"/a message 1: sample 2 of channel 2 is inf \(1 of 8 samples") as err:
        check_finite(x, "/a message 1", fmt)
    assert "--audio-format" in str(err.value)


def test_stamp_rate_says_both_estimates_when_they_differ() -> None:
    lossy = StampRate()
    for i, t in enumerate(chunk_stamps(1024, 80, 16000)):
        if not 20 <= i < 40:
            lossy.add(t, 1024)
    assert lossy.describe() == "60416 samples in 5.056 s of stamps, 16000 Hz in the median second"
    assert lossy.disagrees(48000) == pytest.approx(16000)
