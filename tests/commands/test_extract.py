"""``vbeam extract`` through the CLI: exit codes and messages."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from tests.bag.bagmaker import T0, Spec, jpeg, write_bag
from vbcli.bag import types as T
from vbcli.bag.writer import BagWriter
from vbcli.cli import cli
from vbcli.take import TABLES, Take, read_table
from vbcli.takecheck import validate_take


def run(*args: object) -> object:
    return CliRunner().invoke(cli, ["extract", *map(str, args)])


def test_extract_and_list(tmp_path: Path) -> None:
    bag = tmp_path / "r"
    write_bag(bag, Spec(fmt="ros2-sqlite3", chunks=10, frames=3, joints=4))
    res = run(bag, "-o", tmp_path / "take")
    assert res.exit_code == 0, res.output
    assert "audio     audio.wav: 4 ch, 16000 Hz" in res.output
    assert validate_take(tmp_path / "take") == []
    res = run("--list", bag)
    assert res.exit_code == 0
    assert "/kinect/audio" in res.output and "AudioDataStamped" in res.output and "Hz" in res.output
    res = run("--list", "--json", bag)
    info = json.loads(res.output)
    assert {t["topic"]: t["count"] for t in info["topics"]}["/joint_states"] == 4


def test_exit_codes_and_messages(tmp_path: Path) -> None:
    bag = tmp_path / "r.bag"
    write_bag(bag, Spec(chunks=4, info=False))
    res = run(bag, "-o", tmp_path / "t")
    assert res.exit_code == 2 and "no AudioInfo" in res.output and "--audio-format" in res.output
    res = run(bag, "-o", tmp_path / "t", "--audio-format", "S16LE", "--channels", "4", "--rate", "16000")
    assert res.exit_code == 0, res.output
    res = run(bag, "-o", tmp_path / "t", "--audio-format", "S16LE", "--channels", "4", "--rate", "16000")
    assert res.exit_code == 1 and "output exists" in res.output and "--overwrite" in res.output
    res = run(bag, "-o", tmp_path / "u", "--audio-topic", "/missing")
    assert res.exit_code == 1 and "/missing is not in the bag" in res.output and "/kinect/audio" in res.output
    res = run(bag)
    assert res.exit_code == 2 and "-o TAKE" in res.output
    res = run(tmp_path / "nothing.bag", "-o", tmp_path / "v")
    assert res.exit_code == 1 and "bag not found" in res.output
    assert "Traceback" not in res.output


def test_truncated_exit_status(tmp_path: Path) -> None:
    write_bag(tmp_path / "full.bag", Spec(chunks=300))
    data = (tmp_path / "full.bag").read_bytes()
    (tmp_path / "cut.bag").write_bytes(data[: len(data) // 2])
    res = run(tmp_path / "cut.bag", "-o", tmp_path / "t")
    assert res.exit_code == 1 and "reading stopped at byte" in res.output and "--allow-truncated" in res.output
    res = run(tmp_path / "cut.bag", "-o", tmp_path / "t2", "--allow-truncated")
    assert res.exit_code == 0 and "reading stopped" in res.output


def test_ambiguous_images(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "i.bag") as bag:
        for topic in ("/cam_a/image/compressed", "/cam_b/image/compressed"):
            bag.write(topic, T.COMPRESSED_IMAGE, T0, bag.msgs.compressed_image(T0, "cam", jpeg(0)))
    res = run(tmp_path / "i.bag", "-o", tmp_path / "t")
    assert res.exit_code == 2 and "2 image topics" in res.output and "--image-topic" in res.output
    res = run(tmp_path / "i.bag", "-o", tmp_path / "t", "--image-topic", "/cam_b/image/compressed")
    assert res.exit_code == 0, res.output


def test_plain_recording_with_frames_and_refs(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    audio = rng.uniform(-0.5, 0.5, (16000, 4)).astype(np.float32)
    sf.write(str(tmp_path / "rec.wav"), audio, 16000, subtype="FLOAT")
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(4):
        (frames / f"img{i:03d}.jpg").write_bytes(jpeg(i))
    refs = tmp_path / "refs"
    refs.mkdir()
    (refs / "text").write_text("a-1 hello\n")
    (refs / "segments").write_text("a-1 rec 0.1 0.5\n")
    res = run(tmp_path / "rec.wav", "-o", tmp_path / "t", "--geometry", "kinect", "--channel-order", "4,3,2,1",
              "--frames", frames, "--fps", "10", "--refs", refs)
    assert res.exit_code == 0, res.output
    take = Take.open(tmp_path / "t")
    out, _ = sf.read(str(take.file("audio.wav")), dtype="float32")
    np.testing.assert_array_equal(out, audio)
    m = take.manifest
    assert m.streams.audio is not None and m.streams.audio.sample_format == "FLOAT"
    assert m.geometry["channel_names"] == ["ch4", "ch3", "ch2", "ch1"]
    idx = read_table(take.file("frames.csv"), TABLES["frames"])
    assert list(idx["stamp_ns"]) == [0, 100_000_000, 200_000_000, 300_000_000]
    assert take.file(idx["file"][3]).read_bytes() == jpeg(3)
    assert m.streams.references is not None and m.streams.references.utterances == 1
    assert validate_take(tmp_path / "t") == []
    res = run(tmp_path / "rec.wav", "-o", tmp_path / "t2", "--frames", frames)
    assert res.exit_code == 2 and "--fps" in res.output


def test_plain_recording_with_video(tmp_path: Path) -> None:
    sf.write(str(tmp_path / "rec.wav"), np.zeros((8000, 2), np.int16), 16000, subtype="PCM_16")
    writer = cv2.VideoWriter(str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (32, 24))
    for i in range(6):
        writer.write(np.full((24, 32, 3), 40 * i, np.uint8))
    writer.release()
    res = run(tmp_path / "rec.wav", "-o", tmp_path / "t", "--video", tmp_path / "v.avi", "--start-ns", T0)
    assert res.exit_code == 0, res.output
    take = Take.open(tmp_path / "t")
    idx = read_table(take.file("frames.csv"), TABLES["frames"])
    assert list(idx["stamp_ns"]) == [T0 + k * 200_000_000 for k in range(6)]
    img = cv2.imread(str(take.file(idx["file"][5])))
    assert abs(int(img.mean()) - 200) <= 3
    assert take.manifest.time_base_ns == T0 and take.manifest.geometry["name"] == "unknown"


def test_stm_refs_truth_dir_and_frames_named_by_stamp(tmp_path: Path) -> None:
    bag = tmp_path / "r.bag"
    write_bag(bag, Spec(chunks=40))
    stm = tmp_path / "ref.stm"
    stm.write_text(";; comment\nrec 1 spk1-a 0.20 0.90 <o,f0,male> hello world\n"
                   "rec 1 inter_segment_gap 0.90 1.00\nrec 1 spk2-b 1.00 2.00 good morning\n")
    truth = tmp_path / "truthdir"
    truth.mkdir()
    (truth / "scene.json").write_text('{"seed": 1}')
    res = run(bag, "-o", tmp_path / "t", "--refs", stm, "--truth", truth)
    assert res.exit_code == 0, res.output
    take = Take.open(tmp_path / "t")
    text = take.file("refs/text").read_text().splitlines()
    # one utterance-id convention for STM (docs/format.md): <speaker>-<file>-<begin cs>, as score --refs
    assert text == ["spk1-a-rec-0000020 hello world", "spk2-b-rec-0000100 good morning"]
    assert take.file("refs/segments").read_text().splitlines()[1] == "spk2-b-rec-0000100 rec 1.0000 2.0000"
    assert take.file("refs/utt2spk").read_text().splitlines()[0] == "spk1-a-rec-0000020 spk1-a"
    assert take.manifest.streams.truth is not None and take.manifest.streams.truth.scene is not None
    assert validate_take(tmp_path / "t") == []
    # a plain recording whose frames are named by their ROS time
    sf.write(str(tmp_path / "rec.flac"), np.zeros((16000, 4), np.int16), 16000, subtype="PCM_16")
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in (2, 0, 1):
        (frames / f"{T0 + k * 33_333_333}.jpg").write_bytes(jpeg(k))
    res = run(tmp_path / "rec.flac", "-o", tmp_path / "p", "--frames", frames, "--start-ns", T0)
    assert res.exit_code == 0, res.output
    idx = read_table(tmp_path / "p" / "frames.csv", TABLES["frames"])
    assert list(idx["stamp_ns"]) == [T0, T0 + 33_333_333, T0 + 66_666_666]
    assert (tmp_path / "p" / idx["file"][1]).read_bytes() == jpeg(1)


def test_an_stm_file_names_utterances_alike_through_extract_and_score(tmp_path: Path) -> None:
    """extract --refs made <spk>-<rec>-<index> ids and score --refs <spk>-<rec>-<begin cs>: the same
    STM file scored two ways gave two sets of utterance ids."""
    bag = tmp_path / "r.bag"
    write_bag(bag, Spec(chunks=40))
    stm = tmp_path / "ref.stm"
    stm.write_text("rec 1 bob 1.00 1.80 good morning\nrec 1 ann 0.20 0.90 hello world\n")
    assert run(bag, "-o", tmp_path / "t", "--refs", stm).exit_code == 0
    decode = ["--channel", "1", "--decoder", "command", "--command", f"{sys.executable} -c \"print('hi')\" {{wav}}",
              "-j", "1", "-o", "-", "--overwrite"]
    ids = []
    for refs in ([], ["--refs", str(stm)]):
        res = CliRunner().invoke(cli, ["score", str(tmp_path / "t"), *decode, *refs])
        assert res.exit_code == 0, res.output
        ids.append([u["id"] for u in json.loads(res.output)["utterances"]])
    assert ids[0] == ids[1] == ["ann-rec-0000020", "bob-rec-0000100"]


def test_geometry_mismatch_is_a_usage_error(tmp_path: Path) -> None:
    write_bag(tmp_path / "s.bag", Spec(channels=2, chunks=4))
    res = run(tmp_path / "s.bag", "-o", tmp_path / "t", "--geometry", "kinect")
    assert res.exit_code == 2 and "2 channels" in res.output and "4 microphones" in res.output
    res = run(tmp_path / "s.bag", "-o", tmp_path / "t", "--channel-order", "1,1")
    assert res.exit_code == 2 and "permutation" in res.output
    assert not (tmp_path / "t").exists()


def test_mp3_delay_option_values(tmp_path: Path) -> None:
    bag = tmp_path / "r.bag"
    write_bag(bag, Spec(chunks=4))
    res = run(bag, "-o", tmp_path / "t", "--mp3-delay", "-5")
    assert res.exit_code == 2 and "'-5' is not 'auto' or a whole number of samples" in res.output
    res = run(bag, "-o", tmp_path / "t", "--mp3-delay", "auto")
    assert res.exit_code == 0, res.output
    res = run(bag, "-o", tmp_path / "u", "--mp3-delay", "1105")  # PCM: ignored (with a warning)
    assert res.exit_code == 0
    assert read_wav_frames(tmp_path / "t") == read_wav_frames(tmp_path / "u") == 4 * 1024


def read_wav_frames(take: Path) -> int:
    return sf.info(str(take / "audio.wav")).frames


def test_a_wrong_rate_exits_1_and_a_huge_one_is_a_usage_error(tmp_path: Path,
                                                               caplog: pytest.LogCaptureFixture) -> None:
    write_bag(tmp_path / "r.bag", Spec(chunks=40))
    res = run(tmp_path / "r.bag", "-o", tmp_path / "t", "--rate", "24000")
    assert res.exit_code == 1, res.output
    assert "the stamps imply 16000 Hz" in res.output and "--rate 16000" in res.output
    for huge in ("99999999999", "1" + "0" * 30):
        res = run(tmp_path / "r.bag", "-o", tmp_path / "t", "--rate", huge)
        assert res.exit_code == 2 and "--rate" in res.output and "Traceback" not in res.output, res.output
    assert not (tmp_path / "t").exists()
    res = run(tmp_path / "r.bag", "-o", tmp_path / "t", "--clock", "samples", "--rate", "24000")
    assert res.exit_code == 0, res.output  # told to trust the samples: warned, not refused
    assert "stamps span 2.496 s (they imply 16000 Hz): frames and joints drift against it" in caplog.text


def test_a_plain_recording_needs_no_frames(tmp_path: Path) -> None:
    """--help said plain recordings need --frames or --video; one WAV with its references is enough."""
    sf.write(str(tmp_path / "rec.wav"), np.zeros((16000, 4), np.int16), 16000, subtype="PCM_16")
    refs = tmp_path / "refs"
    refs.mkdir()
    (refs / "text").write_text("a-1 hello\n")
    (refs / "segments").write_text("a-1 rec 0.1 0.5\n")
    res = run(tmp_path / "rec.wav", "-o", tmp_path / "t", "--refs", refs)
    assert res.exit_code == 0, res.output
    assert Take.open(tmp_path / "t").manifest.streams.frames is None
    text = " ".join(CliRunner().invoke(cli, ["extract", "--help"]).output.split())
    assert "with --frames DIR or --video FILE" not in text
    assert "one audio file (.wav/.flac/...), on its own or with its frames (--frames DIR or --video FILE)" in text
