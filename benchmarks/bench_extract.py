"""Benchmark ``vbeam extract`` against plain rosbags iteration over the same bag (the floor).

    python benchmarks/bench_extract.py [--gb 2.0] [--format ros1] [--keep]

Generates a bag of about ``--gb`` GB in /tmp with BagWriter: 4-channel
16 kHz S16LE AudioDataStamped (1024-sample chunks) + AudioInfo, 640x480 JPEG
CompressedImage frames at 30 fps with CameraInfo, JointState at 100 Hz.
Then, each in its own process (so peak memory is per run):

* floor: ``AnyReader.messages`` over the same topics + ``deserialize`` of each message;
* extract: ``vbcli.bag.extract.extract_bag`` into a take in /tmp with the
  defaults (frames written, hashed and indexed by ``--jobs`` worker processes,
  one per core; audio streamed to WAV; joints to CSV; the bag fingerprinted);
* extract-full: the same with ``--source-hash full`` (the bag also hashed in full).

Each stage runs ``--runs`` times (interleaved); prints the best wall and the
best CPU time of each (extract: the process and its workers), throughput in
MB/s of bag, the ratio extract/floor by wall time (the target) and by CPU
time, the peak resident memory (extract: of the process, and of the largest
worker) and the load average before and after.  The bag and the take are
deleted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from common import peak_rss_mb, single_thread  # noqa: E402


def cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def sys_s() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_stime

T0 = 1_700_000_000_000_000_000


def make_bag(path: Path, gb: float, fmt: str, raw: bool = False) -> dict[str, float]:
    import cv2
    import numpy as np

    from vbcli.bag import types as T
    from vbcli.bag.writer import BagWriter

    rng = np.random.default_rng(0)
    jpegs = []
    for _ in range(8):
        img = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (3, 3), 0)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        jpegs.append(buf.tobytes())
    frames_raw = [cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (3, 3), 0)
                  for _ in range(4)] if raw else []
    frame_bytes = 640 * 480 * 3 if raw else sum(map(len, jpegs)) / len(jpegs)
    audio_rate = 16000 * 4 * 2  # bytes/s
    seconds = gb * 1e9 / (30 * frame_bytes + audio_rate)
    chunk = 1024
    audio = rng.integers(-3000, 3000, (chunk, 4)).astype(np.int16).tobytes()
    n_audio = int(seconds * 16000 / chunk)
    n_frames = int(seconds * 30)
    n_joints = int(seconds * 100)
    events = sorted(
        [(T0 + round(i * chunk * 1e9 / 16000), 0, i) for i in range(n_audio)]
        + [(T0 + round(k * 1e9 / 30), 1, k) for k in range(n_frames)]
        + [(T0 + k * 10_000_000, 2, k) for k in range(n_joints)]
    )
    with BagWriter(path, fmt, overwrite=True) as bag:
        m = bag.msgs
        bag.write("/kinect/audio_info", T.AUDIO_INFO, T0, m.audio_info(4, 16000))
        bag.write("/kinect/rgb/camera_info", T.CAMERA_INFO, T0,
                  m.camera_info(T0, "rgb", 640, 480, 525.0, 525.0, 319.5, 239.5))
        for t, kind, i in events:
            if kind == 0:
                bag.write("/kinect/audio", T.AUDIO_DATA_STAMPED, t + 1_000_000, m.audio_data_stamped(t, audio))
            elif kind == 1 and raw:
                bag.write("/kinect/rgb/image_raw", T.IMAGE, t + 3_000_000,
                          m.image(t, "rgb", frames_raw[i % len(frames_raw)], "rgb8"))
            elif kind == 1:
                bag.write("/kinect/rgb/image_raw/compressed", T.COMPRESSED_IMAGE, t + 3_000_000,
                          m.compressed_image(t, "rgb", jpegs[i % len(jpegs)]))
            else:
                bag.write("/joint_states", T.JOINT_STATE, t + 500_000,
                          m.joint_state(t, ["head_pan_joint", "head_tilt_joint"], [0.001 * i, 0.0]))
    return {"seconds": seconds, "frames": n_frames, "audio_msgs": n_audio}


def bag_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size


def run_floor(bag: Path) -> dict[str, float]:
    from rosbags.highlevel import AnyReader

    from vbcli.bag.types import typestore_for

    topics = {"/kinect/audio", "/kinect/audio_info", "/kinect/rgb/image_raw/compressed", "/kinect/rgb/image_raw",
              "/kinect/rgb/camera_info", "/joint_states"}
    start, cpu0, sys0 = time.perf_counter(), cpu_s(), sys_s()
    n = 0
    store = typestore_for("ros1" if bag.suffix == ".bag" else "ros2")
    with AnyReader([bag], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _t, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return {"wall_s": time.perf_counter() - start, "cpu_s": cpu_s() - cpu0, "sys_s": sys_s() - sys0, "messages": n, "peak_mb": peak_rss_mb()}


def run_hash(bag: Path) -> dict[str, float]:
    from vbcli.fsio import sha256_file

    start, cpu0, sys0 = time.perf_counter(), cpu_s(), sys_s()
    for f in ([bag] if bag.is_file() else sorted(bag.iterdir())):
        sha256_file(f)
    return {"wall_s": time.perf_counter() - start, "cpu_s": cpu_s() - cpu0, "sys_s": sys_s() - sys0, "peak_mb": peak_rss_mb()}


def children() -> tuple[float, float]:
    """CPU (user + kernel) and kernel time of this process's finished children (the frame workers)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime, r.ru_stime


def run_extract(bag: Path, out: Path, full: bool) -> dict[str, float]:
    from vbcli.bag import framesink
    from vbcli.bag.extract import ExtractOptions, extract_bag

    # the workers' own peak (VmHWM; RUSAGE_CHILDREN would count the pages they shared with this
    # process between fork and exec)
    worker_peak = [0]
    close = framesink.FrameSink.close

    def recording_close(self: framesink.FrameSink) -> int:
        n = close(self)
        worker_peak[0] = max(worker_peak[0], self.peak_kb)
        return n

    framesink.FrameSink.close = recording_close  # type: ignore[method-assign]

    opts = ExtractOptions(source_hash="full" if full else "fingerprint")
    start, cpu0, sys0 = time.perf_counter(), cpu_s(), sys_s()
    res = extract_bag([bag], out, opts, overwrite=True)
    wall = time.perf_counter() - start
    kid_cpu, kid_sys = children()
    s = res.manifest.streams
    return {"wall_s": wall, "cpu_s": cpu_s() - cpu0 + kid_cpu, "sys_s": sys_s() - sys0 + kid_sys,
            "main_cpu_s": cpu_s() - cpu0, "frames": s.frames.count if s.frames else 0,
            "audio_s": s.audio.duration_s if s.audio else 0.0, "peak_mb": peak_rss_mb(), "worker_peak_mb": worker_peak[0] / 1024.0}


def child(stage: str, bag: Path, out: Path | None = None) -> dict[str, float]:
    cmd = [sys.executable, __file__, "--stage", stage, "--bag", str(bag)] + (["--out", str(out)] if out else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    single_thread()
    ap = argparse.ArgumentParser()
    ap.add_argument("--gb", type=float, default=2.0)
    ap.add_argument("--format", default="ros1", choices=["ros1", "ros2-sqlite3", "ros2-mcap"])
    ap.add_argument("--raw-images", action="store_true", help="raw rgb8 Image frames instead of JPEG")
    ap.add_argument("--stage", choices=["make", "floor", "extract", "extract-full", "hash"])
    ap.add_argument("--bag", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--runs", type=int, default=3, help="runs of each stage; the best is reported")
    ap.add_argument("--keep", action="store_true", help="keep the generated bag (for reruns with --bag)")
    args = ap.parse_args()
    if args.stage == "floor":
        print(json.dumps(run_floor(args.bag)))
        return 0
    if args.stage == "make":
        print(json.dumps(make_bag(args.bag, args.gb, args.format, args.raw_images)))
        return 0
    if args.stage == "hash":
        print(json.dumps(run_hash(args.bag)))
        return 0
    if args.stage in ("extract", "extract-full"):
        print(json.dumps(run_extract(args.bag, args.out, args.stage == "extract-full")))
        return 0
    work = Path(tempfile.mkdtemp(prefix="vbeam-bench-extract-", dir="/tmp"))
    try:
        bag = args.bag or work / ("big.bag" if args.format == "ros1" else "big")
        if args.bag is None:
            t = time.perf_counter()
            # in a child, so that this process stays small: Linux carries the peak RSS across exec
            meta = json.loads(subprocess.run(
                [sys.executable, __file__, "--stage", "make", "--bag", str(bag), "--gb", str(args.gb),
                 "--format", args.format] + (["--raw-images"] if args.raw_images else []),
                capture_output=True, text=True, check=True).stdout.splitlines()[-1])
            print(f"generated {bag} in {time.perf_counter() - t:.1f} s: {meta['seconds']:.0f} s of recording, "
                  f"{meta['frames']} frames", flush=True)
        size_mb = bag_bytes(bag) / 1e6
        load0 = Path("/proc/loadavg").read_text().split()[0]
        child("floor", bag)  # warm the page cache, as for the runs below
        runs: dict[str, list[dict[str, float]]] = {"floor": [], "extract": [], "extract-full": [], "sha256": []}
        for _ in range(args.runs):  # interleaved, so that a burst of load hits all alike
            for stage in runs:
                shutil.rmtree(work / "take", ignore_errors=True)  # not inside the timed run (--overwrite would)
                runs[stage].append(child(stage, bag, work / "take") if stage.startswith("extract")
                                   else child("hash" if stage == "sha256" else stage, bag))
        load1 = Path("/proc/loadavg").read_text().split()[0]
        best = {k: {"wall_s": min(r["wall_s"] for r in v), "cpu_s": min(r["cpu_s"] for r in v),
                    "sys_s": min(r["sys_s"] for r in v), "peak_mb": max(r["peak_mb"] for r in v),
                    "worker_peak_mb": max(r.get("worker_peak_mb", 0.0) for r in v)}
                for k, v in runs.items()}
        ext = runs["extract"][0]
        from vbcli.bag.source import bag_format

        print(f"bag       {size_mb:8.1f} MB ({bag_format(bag)}); best of {args.runs} runs each "
              f"(wall and CPU separately), load average {load0} -> {load1} on {os.cpu_count()} cores")
        for name, what in (("floor", "AnyReader.messages + deserialize"),
                           ("extract", f"{ext.get('frames', 0):.0f} frames, {ext.get('audio_s', 0):.1f} s audio; "
                                       "CPU and peak include the frame workers"),
                           ("extract-full", "the same with --source-hash full"),
                           ("sha256", "hashing the bag file once (what --source-hash full adds)")):
            r = best[name]
            workers = f" (workers {r['worker_peak_mb']:.1f} MB)" if r["worker_peak_mb"] else ""
            print(f"{name:<12} {r['wall_s']:8.2f} s wall  {r['cpu_s']:7.2f} s cpu ({r['sys_s']:5.2f} s kernel)  "
                  f"{size_mb / r['wall_s']:8.1f} MB/s  peak {r['peak_mb']:7.1f} MB{workers}  ({what})")
            print(f"{'':<12} runs: wall " + ", ".join(f"{x['wall_s']:.2f}" for x in runs[name]) + " s; cpu "
                  + ", ".join(f"{x['cpu_s']:.2f}" for x in runs[name]) + " s")
        fl = best["floor"]
        for name in ("extract", "extract-full"):
            ex = best[name]
            print(f"ratio {name:<12} {100 * fl['wall_s'] / ex['wall_s']:6.1f} % of the floor's throughput by wall "
                  f"time, {100 * fl['cpu_s'] / ex['cpu_s']:.1f} % by CPU time (target >= 80 % by wall); "
                  "peak target <= 300 MB")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"kept {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
