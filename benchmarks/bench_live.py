"""``vbeam live`` on a replayed bag: added latency, CPU, samples in = out.

    python benchmarks/bench_live.py [--minutes 10] [--method ds-aoi]

Makes a ROS 1 bag (in /tmp) of ``--minutes`` of 4-channel 16 kHz S16LE audio
in 1024-sample AudioData chunks (noise), an AudioInfo, and 640x480 JPEG frames
at 15 fps showing the STOP sign at a bearing sweeping +-25 deg (the ``sign``
detector finds it in every frame); starts ``roscore`` on a free loopback port,
``vbeam live`` (``--method``, ``--detector sign``) and a probe node in this
process, and ``rosbag play --clock``s the bag in real time (``/use_sim_time``: the
frames' header stamps and the audio's receive times are on the bag's clock).  The probe receives both
the input audio and the node's ``~audio``: the latency of an input message is
the time from its arrival to the arrival of the beam message holding its last
sample (both arrival times taken by the probe, on one clock).  CPU: the node
process's user + system time over the replay's wall time (100 % = one core).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from tests.live.fake_head import frame  # noqa: E402
from tests.live.rosenv import roscore, set_param, start, stop, subscribed, vbeam_live  # noqa: E402
from vbcli.bag.writer import BagWriter  # noqa: E402
from vbcli.live import messages as m  # noqa: E402

RATE, CHANNELS, CHUNK, FPS = 16000, 4, 1024, 15.0
T0 = 1_700_000_000_000_000_000


def make_bag(path: Path, minutes: float) -> int:
    """The bench bag; returns its audio samples (per channel)."""
    rng = np.random.default_rng(3)
    n_chunks = int(minutes * 60 * RATE / CHUNK)
    frames = int(n_chunks * CHUNK / RATE * FPS)
    cache: dict[float, bytes] = {}
    with BagWriter(path, "ros1", overwrite=True) as bag:
        msgs = bag.msgs
        bag.write("/kinect/audio_info", "audio_common_msgs/msg/AudioInfo", T0, msgs.audio_info(CHANNELS, RATE))
        events = [(T0 + round(k * CHUNK * 1e9 / RATE), 0, k) for k in range(n_chunks)]
        events += [(T0 + round(f * 1e9 / FPS), 1, f) for f in range(frames)]
        for t, kind, k in sorted(events):
            if kind == 0:
                pcm = rng.normal(0, 600, (CHUNK, CHANNELS)).astype("<i2").tobytes()
                bag.write("/kinect/audio", "audio_common_msgs/msg/AudioData", t, msgs.audio_data(pcm))
            else:
                bearing = round(25.0 * math.sin(2 * math.pi * k / FPS / 20.0), 1)
                if bearing not in cache:
                    cache[bearing] = frame(bearing, np.random.default_rng(0))
                bag.write("/head_mount_kinect/rgb/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t,
                          msgs.compressed_image(t, "head_mount_kinect_rgb_optical_frame", cache[bearing]))
    return n_chunks * CHUNK


class Probe:
    """Arrival times of the input audio messages and of the beam messages, with their sample counts."""

    def __init__(self) -> None:
        import rospy

        self.lock = threading.Lock()
        self.inputs: list[tuple[float, int]] = []  # (arrival s, samples so far incl. this message)
        self.outputs: list[tuple[float, int]] = []
        self._in = self._out = 0
        rospy.init_node("bench_probe", disable_signals=True)
        self.subs = [rospy.Subscriber("/kinect/audio", rospy.AnyMsg, self.on_in, queue_size=10000),
                     rospy.Subscriber("/vbeam_live/audio", rospy.AnyMsg, self.on_out, queue_size=10000)]

    def on_in(self, msg: object) -> None:
        now = time.monotonic()
        n = len(m.deserialize(msg._buff, m.AUDIO_DATA).data) // (2 * CHANNELS)  # type: ignore[attr-defined]
        with self.lock:
            self._in += n
            self.inputs.append((now, self._in))

    def on_out(self, msg: object) -> None:
        now = time.monotonic()
        n = len(m.deserialize(msg._buff, m.AUDIO_DATA).data) // 2  # type: ignore[attr-defined]
        with self.lock:
            self._out += n
            self.outputs.append((now, self._out))

    def latencies_ms(self) -> np.ndarray:
        out_t = np.array([t for t, _ in self.outputs])
        out_n = np.array([n for _, n in self.outputs])
        lat = []
        for t, n in self.inputs:
            j = int(np.searchsorted(out_n, n))  # the first beam message whose end reaches sample n
            if j < len(out_n):
                lat.append((out_t[j] - t) * 1e3)
        return np.array(lat)


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--method", default="ds-aoi")
    ap.add_argument("--max-wait", default="0", help="vbeam live --max-wait (1: wait for the AOI, the offline beam)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp_s:
        tmp = Path(tmp_s)
        t = time.perf_counter()
        samples = make_bag(tmp / "bench.bag", args.minutes)
        print(f"bench bag: {samples / RATE:.0f} s of audio, {int(samples / RATE * FPS)} frames at {FPS:g} fps "
              f"({(tmp / 'bench.bag').stat().st_size / 1e6:.0f} MB), made in {time.perf_counter() - t:.1f} s",
              flush=True)
        with roscore(tmp) as env:
            os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME", "ROS_HOME",
                                                    "ROS_LOG_DIR")})
            set_param(env, "/use_sim_time", True)  # frames keep their header stamps: the bag's clock
            live = vbeam_live(["--method", args.method, "--detector", "sign", "--audio-out", "plain",
                               "--max-wait", args.max_wait,
                               "--idle-exit", "3", "--timeout", "60"], env, tmp / "live.log")
            try:
                subscribed(env, "/kinect/audio", "/vbeam_live")
                probe = Probe()
                subscribed(env, "/vbeam_live/audio", "/bench_probe")
                cpu0, wall0 = cpu_s(live.pid), time.monotonic()
                play = start(["rosbag", "play", "-q", "--clock", "-d", "1", str(tmp / "bench.bag")], env, tmp / "play.log")
                rss: list[tuple[float, float]] = []  # (s since the replay started, MB): memory over the replay
                while play.poll() is None:
                    rss.append((time.monotonic() - wall0, rss_mb(live.pid)))
                    time.sleep(5.0)
                cpu1, wall1 = cpu_s(live.pid), time.monotonic()
                rc = live.wait(120)
            finally:
                stop(live)
            log = (tmp / "live.log").read_text()
        if rc != 0:
            print(log, file=sys.stderr)
            return 1
        lat = probe.latencies_ms()[:-1]  # the last message's samples wait for the end of the stream (--idle-exit)
        inner = lat[: max(1, lat.size - int(RATE / CHUNK))]  # more than 1 s before the end
        print(f"latency p99 {np.percentile(lat, 99):.1f} ms; over the messages more than 1 s before the end: "
              f"max {inner.max():.1f} ms", flush=True)
        summary = next(line for line in log.splitlines() if line.startswith("vbeam_live:"))
        print(f"live {args.method}: {samples / RATE:.0f} s replayed; latency median {np.median(lat):.1f} ms, "
              f"p95 {np.percentile(lat, 95):.1f} ms, max {lat.max():.1f} ms (message {int(np.argmax(lat)) + 1}) over "
              f"{lat.size} audio messages (the last left out: it waits for the end) (--max-wait {args.max_wait} s); "
              f"CPU {100 * (cpu1 - cpu0) / (wall1 - wall0):.1f} % of one core; probe: {probe._in} samples in, "
              f"{probe._out} out", flush=True)
        print(summary)
        early = next((mb for t, mb in rss if t >= 30), rss[-1][1])
        print(f"node memory (resident): {early:.0f} MB 30 s into the replay, {rss[-1][1]:.0f} MB at its end, "
              f"max {max(mb for _, mb in rss):.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
