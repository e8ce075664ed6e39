"""Signal-quality scoring (vbcli.dsp.metrics.score: SI-SDR, PESQ, STOI) against the length of the speech.

    python benchmarks/bench_eval.py [--seconds 20,80,215]

Each length runs in its own process (peak memory per length): speech-like audio (a harmonic tone
under a syllable-rate envelope) and a noisy copy, scored as `vbeam experiment eval` scores a beam.
215 s is the speech of a 60-utterance take (the default `make reproduce`).  PESQ and STOI run in
blocks of about 15 s, so their memory is that of one block; what still grows is the signals
themselves (8 bytes a sample).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import report, single_thread  # noqa: E402

single_thread()
FS = 16000


def one(seconds: float) -> None:
    import time

    import numpy as np

    from vbcli.dsp.metrics import quality_blocks, score

    rng = np.random.default_rng(0)
    n = int(seconds * FS)
    t = np.arange(n) / FS
    phase = 2 * np.pi * np.cumsum(140 + 30 * np.sin(2 * np.pi * 0.7 * t)) / FS
    ref = 0.1 * sum(np.sin(k * phase) / k for k in range(1, 25)) * np.clip(np.sin(2 * np.pi * 1.5 * t), 0, None) ** 2
    est = ref + 0.01 * rng.standard_normal(n)
    cpu0 = time.process_time()
    start = time.perf_counter()
    s = score(est, ref, FS)
    report("eval", f"{seconds:.0f} s of speech", seconds, time.perf_counter() - start,
           f"cpu {time.process_time() - cpu0:.1f} s  blocks {len(quality_blocks(n, FS))}  "
           f"PESQ {s.pesq_mos:.2f}  STOI {s.stoi:.3f}  SI-SDR {s.si_sdr_db:.1f} dB")


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--one":
        one(float(argv[1]))
        return 0
    lengths = argv[1].split(",") if len(argv) > 1 and argv[0] == "--seconds" else ["20", "80", "215"]
    status = 0
    for s in lengths:
        status |= subprocess.call([sys.executable, __file__, "--one", s])
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
