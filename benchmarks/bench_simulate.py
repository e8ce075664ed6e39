"""Simulator speed per condition on one core: real-time factor, peak memory, where the time goes.

    python benchmarks/bench_simulate.py [--utterances N] [--conditions NST-1,VbST-1]

Each condition runs in its own process (so peak memory is per condition),
writes a ROS 1 bag into a temporary folder and prints one line.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import report, single_thread  # noqa: E402

single_thread()


def one(condition: str, utterances: int) -> None:
    import tempfile
    import time

    from vbcli.sim.run import SimRequest, simulate

    cpu0 = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        res = simulate(SimRequest(condition, utterances, 1, Path(tmp) / f"{condition}.bag"))
        size = res.bag.stat().st_size / 1e6
    cpu = time.process_time() - cpu0
    t = res.timings_s
    report("simulate", f"{condition} ({utterances} utt)", res.duration_s, t["total"],
           f"cpu {cpu:.1f} s = {res.duration_s / cpu:.1f}x real time  "
           f"mean|AOI| {res.mean_abs_aoi_deg:.2f} deg  fixed {res.head_fixed_mean_abs_aoi_deg:.2f} deg  "
           f"SNR {res.snr_db:.2f} dB  bag {size:.1f} MB  "
           f"[speech {t['speech_synthesis']:.1f} s, setup {t['acoustics_setup']:.1f} s, "
           f"camera+servo {t['camera_and_servo']:.1f} s, audio {t['audio_render']:.1f} s, "
           f"bag {t['bag_write']:.1f} s; RIR cache {res.rir_cache_hits} hits / {res.rir_cache_misses} misses]")


def main(argv: list[str]) -> int:
    import argparse
    import subprocess

    ap = argparse.ArgumentParser()
    ap.add_argument("--utterances", type=int, default=12)
    ap.add_argument("--conditions", default="NST-1,NST-2,VbST-1,VbST-2")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        one(args.one, args.utterances)
        return 0
    status = 0
    for cond in args.conditions.split(","):
        status |= subprocess.call([sys.executable, __file__, "--one", cond, "--utterances", str(args.utterances)])
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
