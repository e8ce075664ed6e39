"""Round trips: bags written with BagWriter come back out of extract_bag exactly."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import lameenc
import numpy as np
import pytest
import soundfile as sf

from tests.bag.bagmaker import T0, Spec, chunk_ns, jpeg, raw_image, write_bag
from vbcli.bag import types as T
from vbcli.bag.extract import ExtractOptions, extract_bag, list_bag
from vbcli.bag.mp3 import Mp3FrameCounter
from vbcli.bag.writer import BagWriter
from vbcli.errors import AudioFormatError, BagError, OutputExistsError, UsageError
from vbcli.fsio import fingerprint_file, sha256_file
from vbcli.take import SCHEMA_VERSION, TABLES, Gap, Take, read_table
from vbcli.takecheck import validate_take

FORMATS = ["ros1", "ros2-sqlite3", "ros2-mcap"]


def bag_path(tmp: Path, fmt: str, name: str = "rec") -> Path:
    return tmp / (f"{name}.bag" if fmt == "ros1" else name)


def read_wav(take: Path, dtype: str = "int16") -> np.ndarray:
    data, _ = sf.read(str(take / "audio.wav"), dtype=dtype, always_2d=True)
    return data


@pytest.mark.parametrize("fmt", FORMATS)
def test_four_channels_sample_exact_with_gaps_frames_joints(tmp_path: Path, fmt: str) -> None:
    spec = Spec(fmt=fmt, drop=(3, 10, 11), frames=6, joints=12, tf=5)
    bag = bag_path(tmp_path, fmt)
    sig = write_bag(bag, spec)
    res = extract_bag([bag], tmp_path / "take")
    m = res.manifest
    a = m.streams.audio
    assert a is not None and a.channels == 4 and a.sample_rate_hz == 16000 and a.sample_format == "PCM_16"
    expected = sig.copy()
    for i in spec.drop:
        expected[i * spec.chunk:(i + 1) * spec.chunk] = 0
    out = read_wav(tmp_path / "take")
    assert out.shape == expected.shape
    np.testing.assert_array_equal(out, expected)  # sample-exact, channels in order
    assert a.gaps == (
        Gap("gap", 3 * 1024, 1024, chunk_ns(spec, 4)),
        Gap("gap", 10 * 1024, 2048, chunk_ns(spec, 12)),
    )
    assert m.time_base_ns == T0 == a.start_ns
    assert m.source.stamps == "header"
    assert m.geometry["name"] == "kinect"
    take = Take.open(tmp_path / "take")
    frames = read_table(take.file("frames.csv"), TABLES["frames"])
    assert list(frames["stamp_ns"]) == [T0 + k * 100_000_000 for k in range(6)]
    assert (take.file(frames["file"][2])).read_bytes() == jpeg(2)
    assert m.streams.frames is not None and (m.streams.frames.width, m.streams.frames.height) == (64, 48)
    joints = take.read_table(m.streams.joints)  # type: ignore[arg-type]
    assert list(joints) == ["stamp_ns", "head_pan_joint_rad", "head_tilt_joint_rad"]  # the head by default
    assert list(joints["stamp_ns"]) == [T0 + k * 20_000_000 for k in range(12)]
    np.testing.assert_allclose(joints["head_pan_joint_rad"], 0.01 * np.arange(12))
    pose = take.read_table(m.streams.base_pose)  # type: ignore[arg-type]
    np.testing.assert_allclose(pose["x_m"], 0.01 * np.arange(5))
    np.testing.assert_allclose(pose["yaw_rad"], 0.02 * np.arange(5))
    intr = take.intrinsics()
    assert intr is not None and (intr.fx, intr.fy, intr.cx, intr.cy) == (525.0, 526.0, 31.5, 23.5)
    assert intr.distortion == (0.1, -0.2, 0.0, 0.0, 0.01)
    assert validate_take(tmp_path / "take") == []


def test_overlap_is_trimmed_and_recorded(tmp_path: Path) -> None:
    spec = Spec(repeat=(5,), chunks=12)
    sig = write_bag(tmp_path / "r.bag", spec)
    a = extract_bag([tmp_path / "r.bag"], tmp_path / "t").manifest.streams.audio
    assert a is not None
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert a.gaps == (Gap("overlap", 6 * 1024, 1024, chunk_ns(spec, 5)),)


def test_jitter_within_tolerance_is_ignored(tmp_path: Path) -> None:
    rate, chunk = 16000, 512
    rng = np.random.default_rng(3)
    sig = rng.integers(-3000, 3000, (chunk * 20, 2)).astype(np.int16)
    with BagWriter(tmp_path / "j.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(2, rate))
        for i in range(20):
            jitter = int(rng.integers(-3_000_000, 3_000_000))  # +-3 ms < half a chunk (16 ms)
            t = T0 + round(i * chunk * 1e9 / rate) + (jitter if i else 0)
            bag.write("/a", T.AUDIO_DATA_STAMPED, t + 10, bag.msgs.audio_data_stamped(t, sig[i * chunk:(i + 1) * chunk].tobytes()))
    a = extract_bag([tmp_path / "j.bag"], tmp_path / "t", ExtractOptions(geometry=None)).manifest.streams.audio
    assert a is not None and a.gaps == ()
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)


def test_end_stamps(tmp_path: Path) -> None:
    spec = Spec(stamp_end=True, drop=(4,), chunks=10)
    write_bag(tmp_path / "e.bag", spec)
    m = extract_bag([tmp_path / "e.bag"], tmp_path / "t", ExtractOptions(audio_stamp="end")).manifest
    assert m.time_base_ns == T0
    assert m.streams.audio is not None and m.streams.audio.gaps == (Gap("gap", 4096, 1024, chunk_ns(spec, 6)),)


def test_backwards_stamps_are_an_error(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(1, 16000))
        for i, t in enumerate([T0, T0 + 64_000_000, T0 + 20_000_000]):
            bag.write("/a", T.AUDIO_DATA_STAMPED, T0 + i, bag.msgs.audio_data_stamped(t, bytes(2048)))
    with pytest.raises(BagError, match=r"go backwards at message 3"):
        extract_bag([tmp_path / "b.bag"], tmp_path / "t")
    assert not (tmp_path / "t").exists()
    assert not list(tmp_path.glob(".t.partial*"))


@pytest.mark.parametrize(("channels", "sample_format"), [(1, "S16LE"), (2, "S16LE"), (2, "S32LE"), (3, "F32LE")])
def test_unstamped_pcm_44k(tmp_path: Path, channels: int, sample_format: str) -> None:
    spec = Spec(channels=channels, rate=44100, sample_format=sample_format, stamped=False, chunk=441, chunks=30,
                drop=(7, 8, 9, 10, 11, 12))  # 60 ms: more than the 50 ms jitter allowed for receive times
    sig = write_bag(tmp_path / "m.bag", spec)
    m = extract_bag([tmp_path / "m.bag"], tmp_path / "t").manifest
    a = m.streams.audio
    assert a is not None and (a.channels, a.sample_rate_hz) == (channels, 44100)
    assert m.source.stamps == "receive"
    assert a.sample_format == {"S16LE": "PCM_16", "S32LE": "PCM_32", "F32LE": "FLOAT"}[sample_format]
    expected = sig.copy()
    expected[7 * 441:13 * 441] = 0
    dtype = {"S16LE": "int16", "S32LE": "int32", "F32LE": "float32"}[sample_format]
    np.testing.assert_array_equal(read_wav(tmp_path / "t", dtype), expected)
    assert [(g.start_sample, g.length_samples) for g in a.gaps] == [(7 * 441, 6 * 441)]


def test_per_channel_topics_in_numeric_order(tmp_path: Path) -> None:
    spec = Spec(channels=11, per_channel=True, chunks=8, chunk=256, drop=(3,))
    sig = write_bag(tmp_path / "p.bag", spec)
    m = extract_bag([tmp_path / "p.bag"], tmp_path / "t", ExtractOptions(audio_topic="audio/channel*")).manifest
    expected = sig.copy()
    expected[3 * 256:4 * 256] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), expected)  # channel10 after channel9
    assert m.source.topics["ch11"] == "/audio/channel10"
    assert m.geometry["name"] == "unknown"
    assert m.streams.audio is not None and [(g.start_sample, g.length_samples) for g in m.streams.audio.gaps] == [(768, 256)]
    # the same topics are found without the option
    m2 = extract_bag([tmp_path / "p.bag"], tmp_path / "t2").manifest
    assert m2.source.topics["ch2"] == "/audio/channel1"


def test_no_audio_info_needs_options(tmp_path: Path) -> None:
    spec = Spec(info=False, chunks=6)
    sig = write_bag(tmp_path / "n.bag", spec)
    with pytest.raises(UsageError, match="no AudioInfo") as err:
        extract_bag([tmp_path / "n.bag"], tmp_path / "t")
    assert "--audio-format --channels --rate" in str(err.value)
    opts = ExtractOptions(audio_format="S16LE", channels=4, rate=16000)
    m = extract_bag([tmp_path / "n.bag"], tmp_path / "t", opts).manifest
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert m.streams.audio is not None and "--audio-format" in m.source.notes


def test_payload_size_disagrees_with_audio_info(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "s.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(4, 16000))
        bag.write("/a", T.AUDIO_DATA_STAMPED, T0, bag.msgs.audio_data_stamped(T0, bytes(8 * 100 + 6)))
    with pytest.raises(AudioFormatError, match=r"806 bytes is not a whole number of frames of 4 channels x 2 bytes"):
        extract_bag([tmp_path / "s.bag"], tmp_path / "t")


def test_unknown_sample_format(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "u.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(1, 16000, sample_format="S12LE"))
        bag.write("/a", T.AUDIO_DATA_STAMPED, T0, bag.msgs.audio_data_stamped(T0, bytes(64)))
    with pytest.raises(AudioFormatError, match="unknown audio sample format 'S12LE'"):
        extract_bag([tmp_path / "u.bag"], tmp_path / "t")


@pytest.mark.parametrize("channels", [1, 2])
def test_mp3_audio_data(tmp_path: Path, channels: int) -> None:
    rate = 16000 if channels == 1 else 44100
    t = np.arange(rate * 2) / rate
    tone = (8000 * np.sin(2 * np.pi * 440 * t)).astype(np.int16)
    pcm = np.repeat(tone[:, None], channels, axis=1)
    enc = lameenc.Encoder()
    enc.set_bit_rate(64 if channels == 1 else 128)
    enc.set_in_sample_rate(rate)
    enc.set_channels(channels)
    enc.set_quality(2)
    step = rate // 10
    with BagWriter(tmp_path / "mp3.bag") as bag:
        bag.write("/audio/audio_info", T.AUDIO_INFO, T0,
                  bag.msgs.audio_info(channels, rate, coding_format="mp3", bitrate=64000))
        for i in range(0, len(pcm), step):
            data = enc.encode(pcm[i:i + step].tobytes())
            if data:
                bag.write("/audio/audio", T.AUDIO_DATA, T0 + i * 10**9 // rate, bag.msgs.audio_data(bytes(data)))
        bag.write("/audio/audio", T.AUDIO_DATA, T0 + 2 * 10**9, bag.msgs.audio_data(bytes(enc.flush())))
    m = extract_bag([tmp_path / "mp3.bag"], tmp_path / "t").manifest
    a = m.streams.audio
    assert a is not None and (a.channels, a.sample_rate_hz) == (channels, rate)
    out = read_wav(tmp_path / "t").astype(float)
    assert abs(len(out) - len(pcm)) < 3000  # encoder delay and padding
    spec = np.abs(np.fft.rfft(out[:, 0]))
    assert abs(np.argmax(spec) * rate / len(out) - 440) < 5
    assert np.sqrt(np.mean(out**2)) == pytest.approx(8000 / np.sqrt(2), rel=0.1)
    assert "MP3" in m.source.notes


@pytest.mark.parametrize("fmt", FORMATS)  # ROS 1 and MCAP: copied by the workers; sqlite3: written here
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "16UC1", "mono16", "32FC1"])
def test_raw_images_lossless(tmp_path: Path, encoding: str, fmt: str) -> None:
    bag = bag_path(tmp_path, fmt, "i")
    write_bag(bag, Spec(fmt=fmt, chunks=4, frames=3, raw_images=encoding))
    m = extract_bag([bag], tmp_path / "t").manifest
    take = Take.open(tmp_path / "t")
    frames = read_table(take.file("frames.csv"), TABLES["frames"])
    img = cv2.imread(str(take.file(frames["file"][1])), cv2.IMREAD_UNCHANGED)
    want = raw_image(1, encoding)
    if encoding == "rgb8":
        want = want[..., ::-1]  # stored so that cv2 reads BGR
    np.testing.assert_array_equal(img, want)
    assert m.streams.frames is not None
    assert m.streams.frames.encoding == {"32FC1": "tiff", "rgb8": "ppm", "bgr8": "ppm"}.get(encoding, "pgm")
    assert frames["file"][1].endswith("." + m.streams.frames.encoding)


def test_thinning(tmp_path: Path) -> None:
    write_bag(tmp_path / "f.bag", Spec(chunks=4, frames=20))
    every = extract_bag([tmp_path / "f.bag"], tmp_path / "a", ExtractOptions(every=3)).manifest.streams.frames
    assert every is not None and every.count == 7
    fps = extract_bag([tmp_path / "f.bag"], tmp_path / "b", ExtractOptions(max_fps=4)).manifest.streams.frames
    stamps = read_table(tmp_path / "b" / "frames.csv", TABLES["frames"])["stamp_ns"]
    assert fps is not None and fps.count == 8
    slots = (stamps - stamps[0]) // 250_000_000  # at most one frame per 1/max_fps slot
    assert list(slots) == list(range(8))


def test_start_end_cut_audio_and_sidecar(tmp_path: Path) -> None:
    spec = Spec(chunks=50, frames=20)
    sig = write_bag(tmp_path / "sim.bag", spec)
    truth = tmp_path / "sim.truth"
    truth.mkdir()
    (truth / "text").write_text("spk-a hello there\nspk-b good bye\n")
    (truth / "segments").write_text("spk-a sim 0.10 0.90\nspk-b sim 1.60 2.40\n")
    (truth / "utt2spk").write_text("spk-a spk\nspk-b spk\n")
    rows = {"stamp_ns": [T0 + k * 100_000_000 for k in range(32)], "aoi_deg": [float(k) for k in range(32)],
            "head_pan_rad": [0.0] * 32, "in_view": [1] * 32}
    from vbcli.take import write_table

    write_table(truth / "truth_aoi.csv", TABLES["truth_aoi"], rows)
    clean = np.arange(len(sig), dtype=np.int16)[:, None]
    sf.write(str(truth / "clean.wav"), clean, 16000, subtype="PCM_16")
    sf.write(str(truth / "clean_early.wav"), -clean, 16000, subtype="PCM_16")
    sf.write(str(truth / "clean_direct.wav"), clean // 2, 16000, subtype="PCM_16")
    (truth / "scene.json").write_text('{"room": [6, 5, 3]}')
    # the whole bag: the sidecar comes as it is
    m = extract_bag([tmp_path / "sim.bag"], tmp_path / "all").manifest
    assert m.streams.references is not None and m.streams.references.utterances == 2
    assert (tmp_path / "all/refs/segments").read_text() == (truth / "segments").read_text()
    assert m.streams.truth is not None and m.streams.truth.clean is not None
    assert m.streams.truth.clean_early is not None and m.streams.truth.clean_early.file.path == "truth/clean_early.wav"
    # from 1.0 s to 2.5 s of the bag (the bag starts 1 us before the audio, at the AudioInfo)
    m = extract_bag([tmp_path / "sim.bag"], tmp_path / "cut", ExtractOptions(start_s=1.0, end_s=2.5)).manifest
    a = m.streams.audio
    assert a is not None
    first = int(np.ceil((1.0e9 - 1000) * 16000 / 1e9 / 1024))  # first chunk received at or after 1 s
    assert m.time_base_ns == chunk_ns(spec, first)
    shift = first * 1024
    out = read_wav(tmp_path / "cut")
    np.testing.assert_array_equal(out, sig[shift:shift + len(out)])
    segs = (tmp_path / "cut/refs/segments").read_text().split()
    assert segs[0] == "spk-b" and float(segs[2]) == pytest.approx(1.6 - shift / 16000, abs=1e-4)
    assert (tmp_path / "cut/refs/text").read_text() == "spk-b good bye\n"
    c, _ = sf.read(str(tmp_path / "cut/truth/clean.wav"), dtype="int16")
    np.testing.assert_array_equal(c, clean[shift:shift + len(out), 0])
    c, _ = sf.read(str(tmp_path / "cut/truth/clean_early.wav"), dtype="int16")
    np.testing.assert_array_equal(c, -clean[shift:shift + len(out), 0])  # cut sample-aligned like clean.wav
    assert m.streams.truth is not None and m.streams.truth.clean_direct is not None
    c, _ = sf.read(str(tmp_path / "cut/truth/clean_direct.wav"), dtype="int16")
    np.testing.assert_array_equal(c, clean[shift:shift + len(out), 0] // 2)
    tab = read_table(tmp_path / "cut/truth/truth_aoi.csv", TABLES["truth_aoi"])
    assert tab["stamp_ns"][0] >= m.time_base_ns and tab["stamp_ns"][-1] <= m.time_base_ns + a.duration_s * 1e9
    frames = read_table(tmp_path / "cut/frames.csv", TABLES["frames"])
    assert frames["stamp_ns"][0] == T0 + 10 * 100_000_000  # frames keep their own stamps
    assert validate_take(tmp_path / "cut") == []


def test_truncated_ros1_bag(tmp_path: Path) -> None:
    spec = Spec(chunks=400, chunk=1024)
    sig = write_bag(tmp_path / "full.bag", spec)
    data = (tmp_path / "full.bag").read_bytes()
    (tmp_path / "cut.bag").write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(BagError, match=r"(?s)reading stopped at byte \d+.*--allow-truncated") as err:
        extract_bag([tmp_path / "cut.bag"], tmp_path / "t")
    assert "messages read" in str(err.value)
    assert validate_take(tmp_path / "t") == []  # the readable part, complete as far as it goes
    m = extract_bag([tmp_path / "cut.bag"], tmp_path / "t2", ExtractOptions(allow_truncated=True)).manifest
    out = read_wav(tmp_path / "t2")
    assert 0.4 * len(sig) < len(out) < 0.65 * len(sig)
    np.testing.assert_array_equal(out, sig[: len(out)])
    assert "truncated" in m.source.notes
    assert list_bag([tmp_path / "cut.bag"])["format"] == "ros1 (index missing: chunks read by scanning)"
    assert list_bag([tmp_path / "full.bag"])["format"] == "ros1"


def test_empty_and_missing(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "empty.bag"):
        pass
    with pytest.raises(BagError, match="empty"):
        extract_bag([tmp_path / "empty.bag"], tmp_path / "t")
    write_bag(tmp_path / "x.bag", Spec(chunks=3))
    with pytest.raises(BagError, match=r"(?s)topic /nope is not in the bag; it has:\n.*/kinect/audio"):
        extract_bag([tmp_path / "x.bag"], tmp_path / "t", ExtractOptions(audio_topic="/nope"))
    with pytest.raises(BagError, match="bag not found"):
        extract_bag([tmp_path / "none.bag"], tmp_path / "t")


def test_ambiguous_audio_topics(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "two.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(1, 16000))
        for topic in ("/left/audio", "/right/audio"):
            bag.write(topic, T.AUDIO_DATA_STAMPED, T0, bag.msgs.audio_data_stamped(T0, bytes(64)))
    with pytest.raises(UsageError, match=r"2 audio topics.*/left/audio, /right/audio") as err:
        extract_bag([tmp_path / "two.bag"], tmp_path / "t")
    assert "--audio-topic" in str(err.value)
    m = extract_bag([tmp_path / "two.bag"], tmp_path / "t", ExtractOptions(audio_topic="/right/audio")).manifest
    assert m.source.topics["audio"] == "/right/audio"


def test_existing_output_kept(tmp_path: Path) -> None:
    write_bag(tmp_path / "x.bag", Spec(chunks=3))
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "keep").write_text("mine")
    with pytest.raises(OutputExistsError):
        extract_bag([tmp_path / "x.bag"], tmp_path / "t")
    assert (tmp_path / "t" / "keep").read_text() == "mine"
    extract_bag([tmp_path / "x.bag"], tmp_path / "t", overwrite=True)
    assert not (tmp_path / "t" / "keep").exists()


def test_list_bag(tmp_path: Path) -> None:
    write_bag(tmp_path / "l", Spec(fmt="ros2-mcap", chunks=20, frames=3))
    info = list_bag([tmp_path / "l"])
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/kinect/audio"]["count"] == 20
    assert topics["/kinect/audio"]["type"] == "audio_common_msgs/msg/AudioDataStamped"
    assert topics["/camera/rgb/image_raw/compressed"]["count"] == 3
    assert info["duration_s"] == pytest.approx(19 * 0.064 + 0.002, abs=2e-3)


def test_channel_order_reorders_geometry(tmp_path: Path) -> None:
    write_bag(tmp_path / "x.bag", Spec(chunks=3))
    m = extract_bag([tmp_path / "x.bag"], tmp_path / "t", ExtractOptions(channel_order="4,3,2,1")).manifest
    assert m.geometry["channel_names"] == ["ch4", "ch3", "ch2", "ch1"]
    assert m.geometry["mics_m"][0][0] == pytest.approx(-0.113)
    assert m.streams.audio is not None and m.streams.audio.channel_names == ("ch4", "ch3", "ch2", "ch1")


def test_mp3_decoder_reads_a_stream_from_memory() -> None:
    enc = lameenc.Encoder()
    enc.set_in_sample_rate(16000)
    enc.set_channels(1)
    data = enc.encode(np.zeros(16000, np.int16).tobytes()) + enc.flush()
    pcm, rate = sf.read(io.BytesIO(bytes(data)), dtype="int16")
    assert rate == 16000 and len(pcm) >= 16000


ODAS_FRAME = "odas_ros/msg/AudioFrame"
ODAS_DEF = "string format\nuint32 channel_count\nuint32 sampling_frequency\nuint32 frame_sample_count\nuint8[] data\n"


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_odas_frames_from_definitions_in_the_bag(tmp_path: Path, fmt: str) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(ODAS_DEF, ODAS_FRAME))  # only the writer knows the type
    writer = BagWriter(bag_path(tmp_path, fmt), fmt)
    writer.store = store
    rng = np.random.default_rng(5)
    sig = rng.integers(-30000, 30000, (1024 * 10, 4)).astype(np.int16)
    frame = store.types[ODAS_FRAME]
    with writer as bag:
        for i in range(10):
            if i == 6:
                continue
            msg = frame(format="signed_16", channel_count=4, sampling_frequency=16000, frame_sample_count=1024,
                        data=np.frombuffer(sig[i * 1024:(i + 1) * 1024].tobytes(), np.uint8))
            bag.write("/odas/raw", ODAS_FRAME, T0 + i * 64_000_000, msg)
    m = extract_bag([bag_path(tmp_path, fmt)], tmp_path / "t").manifest
    expected = sig.copy()
    expected[6 * 1024:7 * 1024] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), expected)
    assert m.source.stamps == "receive"
    assert m.streams.audio is not None and [(g.start_sample, g.length_samples) for g in m.streams.audio.gaps] == [(6144, 1024)]


def test_zero_header_stamps_fall_back_to_receive_times(tmp_path: Path) -> None:
    sig = np.arange(1024 * 6 * 2, dtype=np.int16).reshape(-1, 2)
    with BagWriter(tmp_path / "z.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(2, 16000))
        for i in range(6):
            bag.write("/a", T.AUDIO_DATA_STAMPED, T0 + i * 64_000_000,
                      bag.msgs.audio_data_stamped(0, sig[i * 1024:(i + 1) * 1024].tobytes()))
    m = extract_bag([tmp_path / "z.bag"], tmp_path / "t").manifest
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert m.source.stamps == "receive" and m.time_base_ns == T0


def test_stamps_that_do_not_advance_are_refused(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "s.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(1, 16000))
        for i in range(6):
            bag.write("/a", T.AUDIO_DATA_STAMPED, T0 + i, bag.msgs.audio_data_stamped(T0 + i * 1000, bytes(2048)))
    with pytest.raises(BagError, match="do not advance"):
        extract_bag([tmp_path / "s.bag"], tmp_path / "t")


def test_truncated_mcap_bag(tmp_path: Path) -> None:
    spec = Spec(fmt="ros2-mcap", chunks=400, frames=40)
    sig = write_bag(tmp_path / "full", spec)
    mcap = tmp_path / "full" / "full.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(BagError, match=r"(?s)reading stopped at byte \d+.*--allow-truncated"):
        extract_bag([tmp_path / "full"], tmp_path / "t")
    m = extract_bag([tmp_path / "full"], tmp_path / "t2", ExtractOptions(allow_truncated=True)).manifest
    out = read_wav(tmp_path / "t2")
    assert 0.3 * len(sig) < len(out) < 0.65 * len(sig)
    np.testing.assert_array_equal(out, sig[: len(out)])
    assert m.streams.frames is not None and m.streams.frames.count > 5
    assert validate_take(tmp_path / "t2") == []


def test_audio_capture_layout_prefers_the_stamped_topic(tmp_path: Path) -> None:
    """audio_capture publishes audio, audio_stamped and audio_info: the stamped copy is taken."""
    sig = np.arange(512 * 8, dtype=np.int16)[:, None]
    with BagWriter(tmp_path / "ac.bag") as bag:
        bag.write("/audio/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(1, 16000))
        for i in range(8):
            t = T0 + i * 32_000_000
            payload = sig[i * 512:(i + 1) * 512].tobytes()
            bag.write("/audio/audio", T.AUDIO_DATA, t + 5_000_000, bag.msgs.audio_data(payload))
            bag.write("/audio/audio_stamped", T.AUDIO_DATA_STAMPED, t + 5_000_000,
                      bag.msgs.audio_data_stamped(t, payload))
    m = extract_bag([tmp_path / "ac.bag"], tmp_path / "t").manifest
    assert m.source.topics["audio"] == "/audio/audio_stamped" and m.source.stamps == "header"
    assert m.time_base_ns == T0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)


HARK_VAL = "float32[] wavedata\n"
HARK_WAVE = "std_msgs/Header header\nint32 count\nint32 nch\nint32 length\nint32 data_bytes\nhark_msgs/HarkWaveVal[] src\n"


def test_hark_wave(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(HARK_VAL, "hark_msgs/msg/HarkWaveVal"))
    store.register(get_types_from_msg(HARK_WAVE, "hark_msgs/msg/HarkWave"))
    writer = BagWriter(tmp_path / "h.bag")
    writer.store = store
    sig = np.random.default_rng(2).integers(-32768, 32767, (512 * 6, 8)).astype(np.float32)
    wave, val = store.types["hark_msgs/msg/HarkWave"], store.types["hark_msgs/msg/HarkWaveVal"]
    with writer as bag:
        for i in range(6):
            if i == 3:
                continue
            t = T0 + i * 32_000_000
            block = sig[i * 512:(i + 1) * 512]
            msg = wave(header=bag.msgs.header(t, "mic"), count=i, nch=8, length=512, data_bytes=512 * 8 * 4,
                       src=[val(wavedata=np.ascontiguousarray(block[:, c])) for c in range(8)])
            bag.write("/HarkWave", "hark_msgs/msg/HarkWave", t, msg)
    m = extract_bag([tmp_path / "h.bag"], tmp_path / "t").manifest
    expected = sig / 32768
    expected[3 * 512:4 * 512] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t", "float32"), expected)
    a = m.streams.audio
    assert a is not None and (a.channels, a.sample_rate_hz, a.sample_format) == (8, 16000, "FLOAT")
    assert [(g.start_sample, g.length_samples) for g in a.gaps] == [(1536, 512)]


def test_camera_info_beside_the_image_topic(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "c.bag") as bag:
        for ns, fx in (("/kinect/rgb", 525.0), ("/kinect/depth", 570.0)):
            bag.write(f"{ns}/camera_info", T.CAMERA_INFO, T0, bag.msgs.camera_info(T0, ns, 64, 48, fx, fx, 31.5, 23.5))
        bag.write("/kinect/rgb/image_raw", T.IMAGE, T0, bag.msgs.image(T0, "rgb", raw_image(0, "rgb8"), "rgb8"))
    m = extract_bag([tmp_path / "c.bag"], tmp_path / "t").manifest
    assert m.source.topics["camera_info"] == "/kinect/rgb/camera_info"
    intr = Take.open(tmp_path / "t").intrinsics()
    assert intr is not None and intr.fx == 525.0


def test_split_ros1_bags_read_as_one(tmp_path: Path) -> None:
    sig = np.random.default_rng(9).integers(-999, 999, (1024 * 10, 4)).astype(np.int16)
    for part, chunks in (("a", range(0, 5)), ("b", range(5, 10))):
        with BagWriter(tmp_path / f"rec_{part}.bag") as bag:
            bag.write("/audio_info", T.AUDIO_INFO, T0 + chunks[0], bag.msgs.audio_info(4, 16000))
            for i in chunks:
                t = T0 + i * 64_000_000
                bag.write("/a", T.AUDIO_DATA_STAMPED, t, bag.msgs.audio_data_stamped(t, sig[i * 1024:(i + 1) * 1024].tobytes()))
    m = extract_bag([tmp_path / "rec_a.bag", tmp_path / "rec_b.bag"], tmp_path / "t").manifest
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert len(m.source.files) == 2 and m.streams.audio is not None and m.streams.audio.gaps == ()


def test_nothing_in_the_span(tmp_path: Path) -> None:
    write_bag(tmp_path / "x.bag", Spec(chunks=5))
    with pytest.raises(BagError, match=r"nothing to extract between 50 s and 60 s"):
        extract_bag([tmp_path / "x.bag"], tmp_path / "t", ExtractOptions(start_s=50, end_s=60))
    assert not (tmp_path / "t").exists()


def test_joints_all_with_changing_name_order(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "j.bag") as bag:
        m = bag.msgs
        bag.write("/joint_states", T.JOINT_STATE, T0, m.joint_state(T0, ["a_joint", "b_joint"], [1.0, 2.0]))
        bag.write("/joint_states", T.JOINT_STATE, T0 + 10, m.joint_state(T0 + 10, ["b_joint", "a_joint"], [3.0, 4.0]))
        bag.write("/joint_states", T.JOINT_STATE, T0 + 20, m.joint_state(T0 + 20, ["b_joint"], [5.0]))
    mf = extract_bag([tmp_path / "j.bag"], tmp_path / "t", ExtractOptions(joints="all")).manifest
    tab = Take.open(tmp_path / "t").read_table(mf.streams.joints)  # type: ignore[arg-type]
    np.testing.assert_array_equal(tab["a_joint_pos"], [1.0, 4.0, np.nan])
    np.testing.assert_array_equal(tab["b_joint_pos"], [2.0, 3.0, 5.0])
    write_bag(tmp_path / "pr2.bag", Spec(chunks=2, joints=3))
    cols = extract_bag([tmp_path / "pr2.bag"], tmp_path / "pr2", ExtractOptions(joints="all")).manifest.streams.joints
    assert cols is not None and cols.columns == ("stamp_ns", "torso_lift_joint_m", "head_pan_joint_rad",
                                                 "head_tilt_joint_rad")
    with pytest.raises(BagError, match=r"joints c_joint are not in the JointState messages"):
        extract_bag([tmp_path / "j.bag"], tmp_path / "u", ExtractOptions(joints="a_joint,c_joint"))


def test_mp3_dropped_packets_become_a_gap_in_time(tmp_path: Path) -> None:
    """Packets of 2.0-2.5 s are lost: the burst at 3.0 s stays at 3.0 s, not 2.5 s."""
    rate = 16000
    t = np.arange(rate * 4) / rate
    pcm = np.zeros(len(t), np.int16)
    for onset in (1.0, 3.0):
        sel = (t >= onset) & (t < onset + 0.2)
        pcm[sel] = (12000 * np.sin(2 * np.pi * 1000 * t[sel])).astype(np.int16)
    enc = lameenc.Encoder()
    enc.set_bit_rate(64)
    enc.set_in_sample_rate(rate)
    enc.set_channels(1)
    enc.set_quality(2)
    step = rate // 10  # 100 ms of input per packet
    with BagWriter(tmp_path / "mp3gap.bag") as bag:
        bag.write("/audio/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(1, rate, coding_format="mp3"))
        for k, i in enumerate(range(0, len(pcm), step)):
            data = bytes(enc.encode(pcm[i:i + step].tobytes()))
            if data and not 20 <= k < 25:  # packets 20..24 (2.0-2.5 s) are lost
                bag.write("/audio/audio", T.AUDIO_DATA, T0 + i * 10**9 // rate, bag.msgs.audio_data(data))
    m = extract_bag([tmp_path / "mp3gap.bag"], tmp_path / "t").manifest
    a = m.streams.audio
    assert a is not None
    gaps = [g for g in a.gaps if g.kind == "gap"]
    assert len(gaps) == 1
    assert abs(gaps[0].length_samples - 0.5 * rate) < 3 * 576
    out = read_wav(tmp_path / "t")[:, 0].astype(float)
    env = np.convolve(np.abs(out), np.ones(160) / 160, mode="same")
    onsets = np.flatnonzero((env[1:] > 3000) & (env[:-1] <= 3000)) / rate
    onsets = onsets[onsets < 3.6]  # (the stream's cut-off last frame may click)
    assert len(onsets) == 2
    assert onsets[0] == pytest.approx(1.0, abs=0.01)  # the codec delay (69 ms) is removed
    assert onsets[1] - onsets[0] == pytest.approx(2.0, abs=0.01)


def test_mp3_without_audio_info_is_recognised(tmp_path: Path) -> None:
    enc = lameenc.Encoder()
    enc.set_bit_rate(64)
    enc.set_in_sample_rate(16000)
    enc.set_channels(1)
    pcm = (3000 * np.sin(np.arange(32000) * 0.3)).astype(np.int16)
    counter = Mp3FrameCounter()
    with BagWriter(tmp_path / "m.bag") as bag:
        for i in range(0, 32000, 3200):
            data = bytes(enc.encode(pcm[i:i + 3200].tobytes()))
            counter.feed(data)
            if data:
                bag.write("/audio", T.AUDIO_DATA, T0 + i * 62500, bag.msgs.audio_data(data))
    a = extract_bag([tmp_path / "m.bag"], tmp_path / "t").manifest.streams.audio
    assert a is not None and (a.channels, a.sample_rate_hz) == (1, 16000)
    assert a.samples == counter.frames * 576 - 1105  # the frames the stream holds, less the codec delay
    # PCM without AudioInfo is not mistaken for MP3
    write_bag(tmp_path / "p.bag", Spec(info=False, chunks=3))
    with pytest.raises(UsageError, match="no AudioInfo"):
        extract_bag([tmp_path / "p.bag"], tmp_path / "u")


def test_a_lone_late_or_early_stamp_is_not_a_gap(tmp_path: Path) -> None:
    """Chunk 7 stamped 40 ms late and chunk 11 45 ms early (tolerance 32 ms), chunks 15-16 lost."""
    sig = np.random.default_rng(4).integers(-9999, 9999, (1024 * 24, 4)).astype(np.int16)
    with BagWriter(tmp_path / "o.bag") as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(4, 16000))
        for i in range(24):
            if i in (15, 16):
                continue
            t = T0 + i * 64_000_000 + {7: 40_000_000, 11: -45_000_000}.get(i, 0)
            bag.write("/a", T.AUDIO_DATA_STAMPED, T0 + i * 64_000_000 + 10**6,
                      bag.msgs.audio_data_stamped(t, sig[i * 1024:(i + 1) * 1024].tobytes()))
    a = extract_bag([tmp_path / "o.bag"], tmp_path / "t").manifest.streams.audio
    assert a is not None and a.gaps == (Gap("gap", 15 * 1024, 2048, T0 + 17 * 64_000_000),)
    expected = sig.copy()
    expected[15 * 1024:17 * 1024] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), expected)


def test_source_files_fingerprinted_or_hashed_in_full(tmp_path: Path) -> None:
    bag = bag_path(tmp_path, "ros1")
    write_bag(bag, Spec(chunks=10))
    quick = extract_bag([bag], tmp_path / "quick").manifest
    (f,) = quick.source.files
    assert f.sha256 is None and f.fingerprint == fingerprint_file(bag) and f.bytes == bag.stat().st_size
    assert quick.provenance[-1].inputs == {str(bag): f.fingerprint}
    full = extract_bag([bag], tmp_path / "full", ExtractOptions(source_hash="full")).manifest
    (g,) = full.source.files
    assert g.sha256 == sha256_file(bag) and g.fingerprint == f.fingerprint
    assert full.provenance[-1].inputs == {str(bag): g.sha256}
    # the take reads back (schema 1.2 with optional sha256)
    assert Take.open(tmp_path / "quick").manifest.source.files == quick.source.files


def test_split_bags_whose_connection_ids_mean_other_topics(tmp_path: Path) -> None:
    """ROS 1 connection ids restart in every file: file b numbers its topics the other way round."""
    sig = np.random.default_rng(4).integers(-999, 999, (1024 * 10, 4)).astype(np.int16)
    for part, chunks in (("a", range(0, 5)), ("b", range(5, 10))):
        with BagWriter(tmp_path / f"rec_{part}.bag") as bag:
            if part == "b":  # /joint_states becomes connection 0 here
                bag.write("/joint_states", T.JOINT_STATE, T0 + chunks[0],
                          bag.msgs.joint_state(T0 + chunks[0], ["head_pan_joint"], [0.5]))
            bag.write("/audio_info", T.AUDIO_INFO, T0 + chunks[0], bag.msgs.audio_info(4, 16000))
            for i in chunks:
                t = T0 + i * 64_000_000
                bag.write("/a", T.AUDIO_DATA_STAMPED, t, bag.msgs.audio_data_stamped(t, sig[i * 1024:(i + 1) * 1024].tobytes()))
                bag.write("/joint_states", T.JOINT_STATE, t + 1, bag.msgs.joint_state(t, ["head_pan_joint"], [0.01 * i]))
    m = extract_bag([tmp_path / "rec_a.bag", tmp_path / "rec_b.bag"], tmp_path / "t").manifest
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert m.streams.joints is not None and m.streams.joints.rows == 11


@pytest.mark.parametrize(("order", "name"), [(None, "ch2"), ("4,3,2,1", "ch3")])
def test_per_channel_gap_names_its_channel(tmp_path: Path, order: str | None, name: str) -> None:
    """channel1 (the 2nd topic) loses chunk 4, every channel chunk 7, channel3 its last chunk."""
    spec = Spec(channels=4, per_channel=True, chunks=10, chunk=256, drop=(7,), lane_drop=((1, 4), (3, 9)))
    sig = write_bag(tmp_path / "p.bag", spec)
    m = extract_bag([tmp_path / "p.bag"], tmp_path / "t",
                    ExtractOptions(audio_topic="audio/channel*", channel_order=order)).manifest
    a = m.streams.audio
    assert a is not None
    last = a.channel_names[3]
    assert a.gaps == (Gap("gap", 4 * 256, 256, chunk_ns(spec, 5), name),
                      Gap("gap", 7 * 256, 256, chunk_ns(spec, 8), None),
                      Gap("gap", 9 * 256, 256, chunk_ns(spec, 8), last))
    expected = sig.copy()
    expected[4 * 256:5 * 256, 1] = 0
    expected[7 * 256:8 * 256] = 0
    expected[9 * 256:, 3] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), expected)  # the other channels keep their audio
    assert validate_take(tmp_path / "t") == []
    stored = Take.open(tmp_path / "t").manifest
    assert stored.version == SCHEMA_VERSION and stored.streams.audio is not None
    assert [g.channel for g in stored.streams.audio.gaps] == [name, None, last]


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_compressed_depth_png_behind_its_header(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(6)
    depths = [rng.integers(0, 8000, (24, 32), dtype=np.uint16) for _ in range(3)]
    bag = bag_path(tmp_path, fmt)
    with BagWriter(bag, fmt) as w:
        for k, d in enumerate(depths):
            ok, png = cv2.imencode(".png", d)
            header = np.array([0], "<i4").tobytes() + np.array([0.0, 0.0], "<f4").tobytes()  # format, quantisation
            t = T0 + k * 100_000_000
            w.write("/camera/depth/image_raw/compressedDepth", T.COMPRESSED_IMAGE, t,
                    w.msgs.compressed_image(t, "depth", header + png.tobytes(), "16UC1; compressedDepth png"))
    m = extract_bag([bag], tmp_path / "t").manifest
    assert m.streams.frames is not None and m.streams.frames.encoding == "png"
    frames = read_table(Take.open(tmp_path / "t").file("frames.csv"), TABLES["frames"])
    for rel, want in zip(frames["file"], depths, strict=True):
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "t" / rel), cv2.IMREAD_UNCHANGED), want)


def test_compressed_frames_that_are_no_image_format_are_refused(tmp_path: Path) -> None:
    bag = tmp_path / "odd.bag"
    with BagWriter(bag) as w:
        w.write("/camera/image/compressed", T.COMPRESSED_IMAGE, T0, w.msgs.compressed_image(T0, "c", b"\x00\x01junk", "jpeg"))
    with pytest.raises(BagError, match=r"format 'jpeg' is not an image format OpenCV reads \(data starts 00016a756e6b\)"):
        extract_bag([bag], tmp_path / "t")
    assert not (tmp_path / "t").exists()


def test_a_rate_the_stamps_disagree_with_is_refused(tmp_path: Path) -> None:
    """An AudioInfo of 48 kHz on 16 kHz audio zero-filled two thirds of the take; --rate 24000 a third."""
    sig = write_bag(tmp_path / "w.bag", Spec(info_rate=48000))
    with pytest.raises(BagError, match=r"the stamps imply 16000 Hz \(39936 samples in 2\.496 s of stamps\), but the "
                       r"audio is read at 48000 Hz \(AudioInfo on /audio_info\)") as err:
        extract_bag([tmp_path / "w.bag"], tmp_path / "t")
    assert "--rate 16000" in str(err.value) and "--clock samples" in str(err.value)
    assert not (tmp_path / "t").exists()
    m = extract_bag([tmp_path / "w.bag"], tmp_path / "t", ExtractOptions(rate=16000)).manifest  # the fix it names
    assert m.streams.audio is not None and m.streams.audio.gaps == ()
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    write_bag(tmp_path / "r.bag", Spec())
    with pytest.raises(BagError, match=r"imply 16000 Hz .* read at 24000 Hz \(AudioInfo on /audio_info overridden"):
        extract_bag([tmp_path / "r.bag"], tmp_path / "u", ExtractOptions(rate=24000))
    with pytest.raises(BagError, match=r"imply 16000 Hz .* read at 14000 Hz"):  # too low: trimmed, not filled
        extract_bag([tmp_path / "r.bag"], tmp_path / "u", ExtractOptions(rate=14000))


def test_lost_audio_is_not_taken_for_a_wrong_rate(tmp_path: Path) -> None:
    """A quarter of the chunks lost in one run: the stamps over the bag imply 12 kHz, over each second 16 kHz."""
    spec = Spec(chunks=80, drop=tuple(range(20, 40)), channels=1)
    sig = write_bag(tmp_path / "l.bag", spec)
    a = extract_bag([tmp_path / "l.bag"], tmp_path / "t").manifest.streams.audio
    assert a is not None and a.gaps == (Gap("gap", 20 * 1024, 20 * 1024, chunk_ns(spec, 40)),)
    expected = sig.copy()
    expected[20 * 1024:40 * 1024] = 0
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), expected)


def burst_bag(path: Path, sig: np.ndarray, chunk: int, burst: int, rate: int = 16000) -> None:
    """A recorder that stamps its chunks when it receives them, ``burst`` at a time (header = receive time)."""
    with BagWriter(path) as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0, bag.msgs.audio_info(sig.shape[1], rate))
        for i in range(len(sig) // chunk):
            received = T0 + round((i // burst + 1) * burst * chunk * 1e9 / rate) + (i % burst) * 100_000
            bag.write("/a", T.AUDIO_DATA_STAMPED, received,
                      bag.msgs.audio_data_stamped(received, sig[i * chunk:(i + 1) * chunk].tobytes()))


def test_stamps_in_bursts_name_the_sample_clock(tmp_path: Path) -> None:
    """Bursts of 4 chunks stamped at receive time: refused with a hint at --clock samples, which reads them."""
    sig = np.random.default_rng(6).integers(-9999, 9999, (1024 * 48, 2)).astype(np.int16)
    burst_bag(tmp_path / "b.bag", sig, 1024, 4)
    with pytest.raises(BagError, match="the stamps do not advance with the samples") as err:
        extract_bag([tmp_path / "b.bag"], tmp_path / "t")
    assert "--clock samples" in str(err.value) and "--gap-tolerance" in str(err.value)
    assert "check --rate" not in str(err.value)
    m = extract_bag([tmp_path / "b.bag"], tmp_path / "t", ExtractOptions(clock="samples")).manifest
    a = m.streams.audio
    assert a is not None and a.gaps == () and a.samples == len(sig)
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig)
    assert m.time_base_ns == T0 + round(4 * 1024 * 1e9 / 16000)  # the first stamp is sample 0
    assert "--clock samples" in m.source.notes
    assert m.provenance[-1].parameters["clock"] == "samples"


def test_non_finite_samples_are_refused(tmp_path: Path) -> None:
    """--audio-format F32LE on S16 data made NaN and infinities out of the integer pairs."""
    write_bag(tmp_path / "s.bag", Spec(info=False, chunks=8))
    with pytest.raises(AudioFormatError, match=r"/kinect/audio message 1 \(stamp \d+ ns\): sample \d+ of channel \d "
                       r"is (nan|-?inf) .*not finite\): the data is not F32LE, 4 ch, 16000 Hz audio") as err:
        extract_bag([tmp_path / "s.bag"], tmp_path / "t",
                    ExtractOptions(audio_format="F32LE", channels=4, rate=16000))
    assert "--audio-format (S16LE" in str(err.value)
    assert not (tmp_path / "t").exists()


def info_change_bag(path: Path, bitrate_only: bool = False) -> np.ndarray:
    """1.5 s of mono 16 kHz, then an AudioInfo of stereo (or only a new bitrate) and 1.5 s of stereo."""
    rng = np.random.default_rng(8)
    sig = rng.integers(-9999, 9999, (1024 * 48, 2)).astype(np.int16)
    with BagWriter(path) as bag:
        bag.write("/audio_info", T.AUDIO_INFO, T0 - 1000, bag.msgs.audio_info(1, 16000, bitrate=256000))
        for i in range(48):
            t = T0 + i * 64_000_000
            if i == 24:
                bag.write("/audio_info", T.AUDIO_INFO, t - 1000,
                          bag.msgs.audio_info(1 if bitrate_only else 2, 16000, bitrate=512000))
            block = sig[i * 1024:(i + 1) * 1024, :1 if i < 24 or bitrate_only else 2]
            bag.write("/a", T.AUDIO_DATA_STAMPED, t + 10, bag.msgs.audio_data_stamped(t, block.tobytes()))
    return sig


def test_audio_info_changing_mid_bag_is_refused(tmp_path: Path) -> None:
    sig = info_change_bag(tmp_path / "c.bag")
    change = T0 + 24 * 64_000_000 - 1000
    with pytest.raises(AudioFormatError, match=rf"/audio_info: the AudioInfo changes at {change} ns \(1\.536 s into "
                       r"the bag\) from wave, S16LE, 1 ch, 16000 Hz to wave, S16LE, 2 ch, 16000 Hz") as err:
        extract_bag([tmp_path / "c.bag"], tmp_path / "t")
    assert "--end 1.536 and --start 1.536" in str(err.value)
    assert not (tmp_path / "t").exists()
    before = extract_bag([tmp_path / "c.bag"], tmp_path / "a", ExtractOptions(end_s=1.536)).manifest.streams.audio
    assert before is not None and before.channels == 1
    np.testing.assert_array_equal(read_wav(tmp_path / "a"), sig[:24 * 1024, :1])
    after = extract_bag([tmp_path / "c.bag"], tmp_path / "b", ExtractOptions(start_s=1.536)).manifest.streams.audio
    assert after is not None and after.channels == 2  # the AudioInfo in effect at --start
    np.testing.assert_array_equal(read_wav(tmp_path / "b"), sig[24 * 1024:])


def test_audio_info_bitrate_change_is_noted(tmp_path: Path) -> None:
    sig = info_change_bag(tmp_path / "c.bag", bitrate_only=True)
    m = extract_bag([tmp_path / "c.bag"], tmp_path / "t").manifest
    np.testing.assert_array_equal(read_wav(tmp_path / "t"), sig[:, :1])
    assert f"/audio_info: AudioInfo bitrate 256000 -> 512000 bit/s at {T0 + 24 * 64_000_000 - 1000} ns" in m.source.notes
