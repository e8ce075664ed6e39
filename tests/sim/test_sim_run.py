"""End-to-end runs of the simulator on tiny scenes: bags decode, truth fits, physics checks."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf
from rosbags.highlevel import AnyReader

from vbcli.bag.types import typestore_for
from vbcli.geometry import KINECT
from vbcli.sim.run import START_NS, AcousticParams, SimRequest, SimResult, simulate
from vbcli.sim.scene import mic_positions
from vbcli.take import TABLES, TRUTH_FILES, read_table

from .conftest import TINY, TINY_ACOUSTICS, tiny_request

TOPICS = {
    "/kinect/audio": "audio_common_msgs/msg/AudioData",
    "/kinect/audio_info": "audio_common_msgs/msg/AudioInfo",
    "/head_mount_kinect/rgb/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/head_mount_kinect/rgb/camera_info": "sensor_msgs/msg/CameraInfo",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/tf": "tf2_msgs/msg/TFMessage",
}


def read_bag(path: Path, ros: str = "ros1") -> tuple[dict[str, list[tuple[int, object]]], np.ndarray]:
    """All messages decoded, by topic, and the audio as ``(4, n)`` floats."""
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path], default_typestore=typestore_for(ros)) as reader:  # type: ignore[arg-type]
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        last = 0
        for conn, stamp, raw in reader.messages():
            assert stamp >= last
            last = stamp
            out.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    pcm = np.concatenate([np.frombuffer(m.data.tobytes(), "<i2") for _, m in out["/kinect/audio"]])  # type: ignore[attr-defined]
    return out, pcm.reshape(-1, 4).T / 32768.0


def test_bag_topics_stamps_and_truth(tiny_run: SimResult) -> None:
    msgs, audio = read_bag(tiny_run.bag)
    stamps = [s for s, _ in msgs["/kinect/audio"]]
    assert stamps == [START_NS + k * 64_000_000 for k in range(len(stamps))]  # first-sample stamps, 1024 frames
    assert all(len(m.data) == 1024 * 4 * 2 for _, m in msgs["/kinect/audio"])  # type: ignore[attr-defined]
    info = msgs["/kinect/audio_info"][0][1]
    assert (info.channels, info.sample_rate, info.sample_format, info.coding_format) == (4, 16000, "S16LE", "wave")  # type: ignore[attr-defined]
    stamp, img_msg = msgs["/head_mount_kinect/rgb/image_raw/compressed"][1]
    assert img_msg.format == "jpeg"  # type: ignore[attr-defined]
    img = cv2.imdecode(np.frombuffer(img_msg.data.tobytes(), np.uint8), cv2.IMREAD_COLOR)  # type: ignore[attr-defined]
    assert img.shape == (480, 640, 3)
    assert stamp == START_NS + round(1e9 / TINY.fps)
    hdr = img_msg.header.stamp  # type: ignore[attr-defined]
    assert hdr.sec * 1_000_000_000 + hdr.nanosec == stamp
    cam = msgs["/head_mount_kinect/rgb/camera_info"][0][1]
    assert list(cam.K[[0, 2, 4, 5]]) == [525.0, 319.5, 525.0, 239.5]  # type: ignore[attr-defined]
    js = msgs["/joint_states"][0][1]
    assert js.name[:2] == ["head_pan_joint", "head_tilt_joint"] and len(js.name) > 2  # type: ignore[attr-defined]
    tf = msgs["/tf"][-1][1].transforms[0]  # type: ignore[attr-defined]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")

    truth = tiny_run.truth_dir
    assert sorted(p.name for p in truth.iterdir()) == sorted(TRUTH_FILES.values())
    clean, fs = sf.read(truth / TRUTH_FILES["clean"])
    assert fs == 16000 and len(clean) == audio.shape[1]
    segs = [line.split() for line in (truth / "segments").read_text().splitlines()]
    text = dict(line.split(maxsplit=1) for line in (truth / "text").read_text().splitlines())
    assert len(segs) == 2 and all(s[0] in text for s in segs)
    for utt, _, a, b in segs:
        assert utt.split("-")[1] == "NST1" and utt.split("-")[0] in ("slt", "rms", "awb", "kal16")
        i, j = int(float(a) * fs), int(float(b) * fs)
        inside = np.mean(clean[i:j] ** 2)
        assert inside > 100 * np.mean(clean[: int(0.25 * fs)] ** 2 + 1e-20)  # speech is where segments say
    aoi = read_table(truth / TRUTH_FILES["aoi"], TABLES["truth_aoi"])
    pos = read_table(truth / TRUTH_FILES["positions"], TABLES["positions"])
    # AOI column agrees with the positions (head fixed: AOI = atan of lateral offset over depth)
    expect = np.degrees(np.arctan2(pos["array_x_m"] - pos["target_x_m"], pos["target_y_m"] - pos["array_y_m"]))
    assert np.allclose(aoi["aoi_deg"], expect, atol=1e-6)
    assert tiny_run.mean_abs_aoi_deg == pytest.approx(np.mean(np.abs(aoi["aoi_deg"])))


@pytest.mark.parametrize("fmt", ["ros2-sqlite3", "ros2-mcap"])
def test_ros2_formats_decode(tmp_path: Path, fmt: str) -> None:
    res = simulate(tiny_request(tmp_path / "run", fmt=fmt, utterances=1))
    msgs, audio = read_bag(res.bag, "ros2")
    assert audio.shape[1] == round(res.duration_s * 16000)
    assert len(msgs["/head_mount_kinect/rgb/image_raw/compressed"]) == res.frames
    assert (tmp_path / "run.truth" / "segments").is_file()


def test_same_seed_same_bag(tmp_path: Path, tiny_run: SimResult) -> None:
    again = simulate(tiny_request(tmp_path / "again.bag"))
    assert again.bag.read_bytes() == tiny_run.bag.read_bytes()
    for name in TRUTH_FILES.values():
        a, b = (r.truth_dir / name for r in (again, tiny_run))
        if name != "scene.json":
            assert a.read_bytes() == b.read_bytes(), name


def test_other_seed_other_bag_and_the_measured_snr(tmp_path: Path, tiny_run: SimResult) -> None:
    snr = 5.0  # the paper's
    res = simulate(tiny_request(tmp_path / "snr.bag", seed=4, snr_db=snr, robot_noise=False))
    assert res.bag.read_bytes() != tiny_run.bag.read_bytes()
    _, audio = read_bag(res.bag)
    clean, _ = sf.read(res.truth_dir / "clean.wav")
    noise = audio[0] - clean  # without robot noise, all that is not speech comes from the noise loudspeakers
    mask = np.zeros(len(clean), bool)
    for line in (res.truth_dir / "segments").read_text().splitlines():
        _, _, a, b = line.split()
        mask[int(round(float(a) * 16000)):int(round(float(b) * 16000))] = True
    measured = 10 * math.log10(np.sum(clean[mask] ** 2) / np.sum(noise[mask] ** 2))
    assert measured == pytest.approx(snr, abs=0.5)
    print(f"measured SNR {measured:.3f} dB for {snr} dB requested")
    assert 10 * math.log10(np.mean(clean[mask] ** 2)) == pytest.approx(-26.0, abs=0.1)  # speech level at ch1


def _gcc_phat_delay(x: np.ndarray, ref: np.ndarray, up: int = 64, max_lag: int = 15) -> float:
    n = 2 * len(x)
    r = np.fft.rfft(x, n) * np.conj(np.fft.rfft(ref, n))
    r /= np.abs(r) + 1e-12
    cc = np.fft.irfft(r, n * up)
    m = max_lag * up
    cc = np.concatenate([cc[-m:], cc[: m + 1]])
    return (int(np.argmax(cc)) - m) / up


def test_static_array_delays_match_the_geometry(tmp_path: Path) -> None:
    dx = 0.6  # AOI about -16 deg
    req = SimRequest("NST-1", 2, 5, tmp_path / "static.bag", scene=replace(TINY, snr_db=40.0, robot_noise=False),
                     acoustics=AcousticParams(early_s=0.03, anchors=1), static_array=True, static_dx_m=dx)
    res = simulate(req)
    _, audio = read_bag(res.bag)
    mics = mic_positions(req.scene, KINECT.positions, dx, 0.0)
    dist = np.linalg.norm(mics - np.asarray(req.scene.target_xyz), axis=1)
    geometric = (dist - dist[0]) / 343.0 * 16000  # samples, + = lags ch1
    for n in range(1, 4):
        assert _gcc_phat_delay(audio[n], audio[0]) == pytest.approx(geometric[n], abs=0.25)
    assert abs(geometric[3]) > 2.5  # the test is not trivially at broadside


def test_vbst_servo_on_the_real_detector_reduces_the_aoi(tmp_path: Path) -> None:
    req = tiny_request(tmp_path / "vbst.bag", utterances=2, fps=15.0)
    req = SimRequest("VbST-1", req.utterances, req.seed, req.output, scene=req.scene, acoustics=req.acoustics)
    res = simulate(req)  # the detector of `vbeam track` on the rendered, JPEG-decoded frames
    assert res.detections >= 0.9 * res.frames
    assert res.mean_abs_aoi_deg < 0.4 * res.head_fixed_mean_abs_aoi_deg
    aoi = read_table(res.truth_dir / TRUTH_FILES["aoi"], TABLES["truth_aoi"])
    assert np.max(np.abs(aoi["head_pan_rad"])) > 0.2  # the head really turned


def test_robot_fan_level_at_the_reference_mic(tmp_path: Path) -> None:
    req = SimRequest("NST-1", 1, 6, tmp_path / "fans.bag", scene=replace(TINY, snr_db=90.0),
                     acoustics=TINY_ACOUSTICS, static_array=True)
    res = simulate(req)
    _, audio = read_bag(res.bag)
    clean, _ = sf.read(res.truth_dir / "clean.wav")
    robot = (audio[0] - clean)[8000:]  # standing still: fans only (the loudspeakers are 90 dB down)
    assert 10 * math.log10(np.mean(robot**2)) == pytest.approx(TINY.robot_fan_dbfs, abs=0.5)


def _si_sdr(est: np.ndarray, ref: np.ndarray) -> float:
    target = (est @ ref) / (ref @ ref) * ref
    return float(10 * np.log10(np.sum(target**2) / np.sum((est - target) ** 2)))


def test_early_image_is_the_speech_through_direct_path_and_first_early_s(tmp_path: Path) -> None:
    """clean_early.wav = dry speech * (ISM response at ch1 cut early_s after its direct sound), sample-aligned
    with the bag; clean.wav = dry speech * the full response (independent reference: build_rirs + a hard cut)."""
    import json

    from scipy.signal import fftconvolve

    from vbcli.sim.acoustics import ImageSet, build_rirs, image_sources
    from vbcli.sim.speech import iter_flite_utterances

    early_s = 0.03
    scene = replace(TINY, snr_db=90.0, robot_noise=False)
    req = SimRequest("NST-1", 1, 8, tmp_path / "early.bag", scene=scene,
                     acoustics=AcousticParams(early_s=early_s, anchors=1), static_array=True)
    res = simulate(req)
    _, audio = read_bag(res.bag)
    clean, fs = sf.read(res.truth_dir / TRUTH_FILES["clean"])
    early, fs_e = sf.read(res.truth_dir / TRUTH_FILES["clean_early"])
    direct_img, fs_d = sf.read(res.truth_dir / TRUTH_FILES["clean_direct"])
    assert fs == fs_e == fs_d == 16000 and len(early) == len(clean) == len(direct_img) == audio.shape[1]
    # the dry speech as the simulator drew it (first spawned seed), placed after the lead-in
    rng = np.random.default_rng(np.random.SeedSequence(8).spawn(6)[0])
    dry = np.zeros(len(clean))
    u = next(iter(iter_flite_utterances(1, rng)))
    at = int(round(scene.lead_in_s * fs))
    dry[at:at + len(u.audio)] = u.audio
    absorption = json.loads((res.truth_dir / TRUTH_FILES["scene"]).read_text())["acoustics"]["energy_absorption"]
    mic = mic_positions(scene, KINECT.positions, 0.0, 0.0)[KINECT.reference][None]
    full = build_rirs(image_sources(scene.room_m, scene.rt60_s, scene.target_xyz, fs=fs, absorption=absorption),
                      mic, fs, int(0.5 * fs))[0]
    direct = float(np.linalg.norm(mic[0] - np.asarray(scene.target_xyz))) / 343.0
    cut = full * (np.arange(len(full)) < round((direct + early_s) * fs))
    want_early = fftconvolve(dry, cut)[: len(clean)]
    want_full = fftconvolve(dry, full)[: len(clean)]
    # the direct path alone: the speech delayed by the mic's distance and scaled by 1 / distance
    dist = float(np.linalg.norm(mic[0] - np.asarray(scene.target_xyz)))
    path = build_rirs(ImageSet(np.asarray(scene.target_xyz, float)[:, None], np.ones(1)), mic, fs, int(0.1 * fs))[0]
    assert abs(np.argmax(np.abs(path)) - dist / 343.0 * fs) <= 1
    assert np.sum(path**2) == pytest.approx(1 / dist**2, rel=0.05)
    want_direct = fftconvolve(dry, path)[: len(clean)]
    assert _si_sdr(direct_img, want_direct) > 25.0
    assert _si_sdr(direct_img, want_early) < _si_sdr(early, want_early) - 10  # no reflections in it
    assert _si_sdr(early, want_early) > 25.0  # the 2.5 ms split ramp is the only difference
    assert _si_sdr(clean, want_full) > 25.0
    assert _si_sdr(clean, want_early) < 15.0  # clean.wav really is reverberant
    # less reverberation: after the speech stops, the early image is silent 60 ms on, clean.wav is not
    last = at + int(np.nonzero(np.abs(u.audio) > 1e-4 * np.max(np.abs(u.audio)))[0][-1])  # the speech's offset
    stop = last + int(round((direct + early_s + 0.005) * fs))
    tail = slice(stop, stop + int(0.15 * fs))
    print(f"tail energy after the offset: clean {np.sum(clean[tail] ** 2):.3g}, early {np.sum(early[tail] ** 2):.3g}")
    assert np.sum(early[tail] ** 2) < 1e-6 * np.sum(clean[tail] ** 2)
    before = clean[last - int(0.15 * fs):last]  # the last 150 ms of speech
    print(f"clean.wav tail / last speech: {10 * np.log10(np.sum(clean[tail] ** 2) / np.sum(before ** 2)):.1f} dB")
    assert np.sum(clean[tail] ** 2) > 1e-5 * np.sum(before**2)  # the reverberant tail (-37 dB here)
    # sample-aligned with the bag's ch1 (noise 90 dB down): the cross-correlation peaks at lag 0
    seg = slice(at, at + fs)
    assert np.argmax(np.correlate(audio[0, seg], early[seg], "full")) - (fs - 1) == 0
    assert _si_sdr(audio[0], clean) > 40.0
