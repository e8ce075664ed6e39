"""Benchmark of ``beamformit``: real-time factor on 10 min and peak memory on 1 h of 4-channel 16 kHz audio.

    python benchmarks/bench_beamformit.py          # both
    python benchmarks/bench_beamformit.py 600      # only the 10-minute figure

The input (speech-like noise bursts arriving with integer delays, plus
independent noise) is generated block by block into /tmp, so generating it
does not inflate the peak memory either.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import report, single_thread, timed  # noqa: E402

single_thread()

import numpy as np  # noqa: E402
import soundfile as sf  # noqa: E402

FS = 16000
LAGS = (0, 3, -5, 7)


def make_input(path: Path, seconds: int, seed: int = 0) -> Path:
    """Write a 4-channel 16-bit WAV: bursts of filtered noise (speech-like on/off) with delays, plus noise."""
    if path.exists() and sf.info(str(path)).frames == seconds * FS:
        return path
    rng = np.random.default_rng(seed)
    block = 10 * FS
    shift = [lag - min(LAGS) for lag in LAGS]
    pad = max(shift)
    prev = np.zeros(pad)
    with sf.SoundFile(str(path), "w", FS, len(LAGS), "PCM_16") as handle:
        for _ in range(seconds * FS // block):
            src = rng.standard_normal(block)
            src = np.convolve(src, np.ones(8) / 8, mode="same")
            env = np.repeat(rng.random(block // 4000) < 0.6, 4000).astype(float)
            src *= 0.3 * env
            full = np.concatenate([prev, src])
            chans = [full[pad - e : pad - e + block] for e in shift]
            prev = full[-pad:]
            x = np.stack(chans) + 0.01 * rng.standard_normal((len(LAGS), block))
            handle.write(np.clip(x, -1, 1).T)
    return path


def main(argv: list[str]) -> int:
    import time

    from vbcli.dsp.beamformit import BeamformItConfig, beamformit

    durations = [int(a) for a in argv] or [600, 3600]
    for seconds in durations:
        wav = make_input(Path(f"/tmp/vbeam_bench_bfit_{seconds}s.wav"), seconds)
        out = Path(f"/tmp/vbeam_bench_bfit_{seconds}s_out.wav")
        repeats = 5 if seconds <= 600 else 1  # best of 5: the machine is shared
        configs = (
            ("default", BeamformItConfig()),
            ("kaldi", BeamformItConfig.kaldi()),
            ("kaldi 50ms", BeamformItConfig.kaldi().replace(window_size=50, scroll_size=25)),  # the paper's dynamic case
        )
        for name, cfg in configs:
            best = (float("inf"), 0.0)
            for _ in range(repeats):
                cpu0 = time.process_time()
                result, wall = timed(lambda cfg=cfg, wav=wav, out=out: beamformit(wav, out, cfg, overwrite=True))
                best = min(best, (wall, time.process_time() - cpu0))
            exact = float(np.mean(np.all(result.delays == np.array(LAGS) - LAGS[result.reference], axis=1)))
            report("beamformit", f"{name} {seconds // 60} min 4ch", float(seconds), best[0],
                   f"cpu {best[1]:.2f} s ({seconds / best[1]:.0f}x)  reference ch{result.reference}  "
                   f"exact delays {100 * exact:.1f}% of frames")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
