"""``vbeam live`` with real ROS 1: roscore on loopback, rosbag play --clock of the sample bag, rosbag record."""

import json
import signal
import subprocess
import sys

import numpy as np

from tests.live.replay import messages
from tests.live.rosenv import (
    ROOT,
    needs_ros,
    ros_env,
    roscore,
    set_param,
    start,
    stop,
    subscribed,
    vbeam_live,
)
from vbcli.audio import read_audio
from vbcli.live import messages as m
from vbcli.take import TABLES, Take, read_table

pytestmark = needs_ros


def recorded(bag):
    rows, pcm, info = [], [], []
    for topic, msgtype, _, raw in messages(bag):
        if topic == "/vbeam_live/aoi":
            assert msgtype == m.AOI_TYPE
            rows.append(m.aoi_row(raw))
        elif topic == "/vbeam_live/audio":
            pcm.append(np.asarray(m.deserialize(raw, msgtype).data, np.uint8).view("<i2"))
        elif topic == "/vbeam_live/audio_info":
            info.append(m.deserialize(raw, msgtype))
    return rows, (np.concatenate(pcm) / 32768.0 if pcm else np.zeros(0)), info


def aligned_snr_db(ref, test, max_lag=400):
    """SNR of ``test`` against ``ref`` after the best integer alignment within +-max_lag samples."""
    n = min(ref.size, test.size) - 2 * max_lag
    core = ref[max_lag : max_lag + n]
    best = -np.inf
    for lag in range(-max_lag, max_lag + 1):
        seg = test[max_lag + lag : max_lag + lag + n]
        err = np.sum((core - seg) ** 2)
        best = max(best, 10 * np.log10(np.sum(core**2) / max(err, 1e-30)))
    return best


def run_live(tmp_path, env, bag, live_args, record_topics):
    live = vbeam_live(["-v", "--audio-out", "plain", "--idle-exit", "3", "--timeout", "60", *live_args], env,
                      tmp_path / "live.log")
    try:
        subscribed(env, "/kinect/audio", "/vbeam_live")
        rec = start(["rosbag", "record", "-O", str(tmp_path / "out.bag"), *record_topics], env, tmp_path / "rec.log")
        try:
            subscribed(env, "/vbeam_live/audio", "/record")
            subprocess.run(["rosbag", "play", "-q", "--clock", "-d", "1", str(bag)], env=env, check=True,
                           capture_output=True, timeout=120)
            rc = live.wait(60)
        finally:
            stop(rec)
    finally:
        stop(live)
    return rc, (tmp_path / "live.log").read_text()


def test_live_on_the_replayed_bag_matches_the_offline_pipeline(tmp_path, sample):
    bag, take = sample
    with roscore(tmp_path) as env:
        set_param(env, "/use_sim_time", True)
        rc, log = run_live(tmp_path, env, bag, ["--method", "ds-aoi", "--record", str(tmp_path / "rec")],
                           ["/vbeam_live/aoi", "/vbeam_live/audio", "/vbeam_live/audio_info"])
    assert rc == 0, log
    rows, beam, info = recorded(tmp_path / "out.bag")
    offline = read_table(take / "aoi.csv", TABLES["aoi"])
    by_stamp = {int(s): a for s, a in zip(offline["stamp_ns"], offline["aoi_deg"], strict=True)}
    matched = [(r.degrees, by_stamp[r.stamp_ns]) for r in rows if r.stamp_ns in by_stamp]
    assert len(matched) >= 0.95 * len(by_stamp)
    live_deg, off_deg = np.array(matched).T
    both = np.isfinite(off_deg)
    assert np.array_equal(np.isfinite(live_deg), both)
    assert np.max(np.abs(live_deg[both] - off_deg[both])) <= 0.5
    want, rate = read_audio(take / "beams" / "ds-aoi.wav")
    want = want.reshape(-1)
    assert info and int(info[0].sample_rate) == rate and int(info[0].channels) == 1
    assert abs(beam.size - want.size) <= 2048  # the node publishes every sample it received
    assert aligned_snr_db(want, beam) >= 30.0
    assert "0 gaps" in log and f"{want.size} samples in" in log, log
    # --record: the take (what extract makes of the heard messages) with the live AOI and beam, scoreable
    rec = Take.open(tmp_path / "rec")
    assert rec.manifest.streams.audio.samples == want.size
    assert set(rec.manifest.streams.beams) == {"live-ds-aoi"}
    assert rec.manifest.streams.base_pose is not None  # /tf, subscribed because of --record
    live_wav, _ = read_audio(tmp_path / "rec" / "beams" / "live-ds-aoi.wav")
    assert live_wav.size == want.size and aligned_snr_db(want, live_wav.reshape(-1)) >= 30.0
    assert np.array_equal(live_wav.reshape(-1), beam)  # what was published, sample for sample
    assert rec.manifest.streams.beams["live-ds-aoi"].sample_rate_hz == int(info[0].sample_rate) == rate
    assert (tmp_path / "rec.bag").is_file()
    check = subprocess.run([sys.executable, "-m", "vbcli", "validate", str(tmp_path / "rec")], env=env,
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr


def test_live_beamformit_aoi_matches_the_offline_b_aoi_made_with_its_choices(tmp_path, sample):
    """--method beamformit-aoi through a real master: the offline B+AOI with the live reference channel (1) and
    gain (1), up to the offline last hop (which reads to the end of the file; a stream cannot)."""
    bag, take = sample
    with roscore(tmp_path) as env:
        set_param(env, "/use_sim_time", True)
        rc, log = run_live(tmp_path, env, bag, ["--method", "beamformit-aoi", "--record", str(tmp_path / "rec")],
                           ["/vbeam_live/audio"])
    assert rc == 0, log
    _, beam, _ = recorded(tmp_path / "out.bag")
    want = read_audio(take / "beams" / "beamformit-aoi-live.wav")[0].reshape(-1)
    end = ((want.size - 8000) // 4000 - 1) * 4000  # the offline last hop's first sample (hops of 250 ms)
    assert abs(beam.size - want.size) <= 2048 and end > 0.8 * want.size
    assert aligned_snr_db(want[:end], beam[:end]) >= 30.0
    assert "0 beam frames steered before their AOI was final" in log, log
    # --record: the live choices in the beam's sidecar (1-based channel; 250.75-500.75 ms behind)
    side = json.loads((tmp_path / "rec" / "beams" / "live-beamformit-aoi.json").read_text())
    assert side["parameters"]["reference_channel"] == 1 and side["parameters"]["gain"] == 1.0
    assert side["parameters"]["latency_ms"] == [250.75, 500.75]


def test_no_master_is_a_clear_error(tmp_path):
    env = ros_env(tmp_path, 9)  # nothing listens on port 9
    proc = subprocess.run([sys.executable, "-m", "vbcli", "live"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1
    assert "no ROS master at http://127.0.0.1:9 (ROS_MASTER_URI)" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_topic_that_never_appears_and_sigterm(tmp_path):
    with roscore(tmp_path) as env:
        proc = subprocess.run([sys.executable, "-m", "vbcli", "live", "--audio-topic", "/nothing/here",
                               "--timeout", "1.5"], env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 1, proc.stderr
        assert "topic /nothing/here did not appear within 1.5 s (--timeout)" in proc.stderr
        assert "/rosout" in proc.stderr  # what is published, named
        live = vbeam_live(["--timeout", "60"], env, tmp_path / "term.log")
        subscribed(env, "/kinect/audio", "/vbeam_live")
        assert stop(live, signal.SIGTERM) == 143
        assert "Traceback" not in (tmp_path / "term.log").read_text()
        live = vbeam_live(["--timeout", "60"], env, tmp_path / "int.log")
        subscribed(env, "/kinect/audio", "/vbeam_live")
        assert stop(live, signal.SIGINT) == 0  # Ctrl-C: the normal end of a live node
        text = (tmp_path / "int.log").read_text()
        assert "Traceback" not in text and "vbeam_live: 0 audio messages" in text




def test_the_servo_turns_the_head_to_an_off_axis_target(tmp_path):
    """The node's head commands, fed back by a simulated head joint (tests/live/fake_head.py), centre a fixed
    target seen 20 deg off axis: its AOI falls below 5 deg."""
    import json

    with roscore(tmp_path) as env:
        live = vbeam_live(["-v", "--servo", "--camera-info-topic", "none", "--audio-info-topic", "none",
                           "--idle-exit", "2", "--timeout", "60"], env, tmp_path / "live.log")
        try:
            subscribed(env, "/kinect/audio", "/vbeam_live")
            head = subprocess.run([sys.executable, str(ROOT / "tests" / "live" / "fake_head.py"), "--target-deg",
                                   "20", "--seconds", "6", "--out", str(tmp_path / "head.json")], env=env,
                                  capture_output=True, text=True, timeout=120)
            assert head.returncode == 0, head.stderr
            assert live.wait(60) == 0, (tmp_path / "live.log").read_text()
        finally:
            stop(live)
    got = json.loads((tmp_path / "head.json").read_text())
    aoi = [s["aoi"] for s in got["seen"] if s["state"] == "tracked"]
    assert len(aoi) > 30 and got["commands"] >= 1
    assert abs(aoi[0]) > 15.0  # off axis before the head moves
    assert max(abs(a) for a in aoi[-15:]) < 5.0  # the last second: centred
    assert abs(np.degrees(got["pan"]) - 20.0) < 5.0
