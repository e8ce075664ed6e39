"""Decoding speed of ``vbeam score``: real-time factor on one core, speed-up with 2 jobs.

About two minutes of flite speech (Harvard sentences, voice slt, 16 kHz)
are cut by their segments and decoded with the bundled PocketSphinx model,
first in this process (1 job), then with 2 worker processes.  Prints the
real-time factor, the seconds of decoding per second of audio, the speed-up
and the WER.  Needs flite.

    python benchmarks/bench_score.py [--seconds 120]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import report, single_thread, timed  # noqa: E402

single_thread()

import numpy as np  # noqa: E402
import soundfile as sf  # noqa: E402

from vbcli.asr.decoders import DecoderSpec, decode_cuts  # noqa: E402
from vbcli.asr.refs import Utterance  # noqa: E402
from vbcli.asr.scoring import score_utterances  # noqa: E402
from vbcli.asr.segment import AudioSource, cut_by_segments  # noqa: E402

HARVARD = [
    "the birch canoe slid on the smooth planks", "glue the sheet to the dark blue background",
    "it is easy to tell the depth of a well", "these days a chicken leg is a rare dish",
    "rice is often served in round bowls", "the juice of lemons makes fine punch",
    "the box was thrown beside the parked truck", "the hogs were fed chopped corn and garbage",
    "four hours of steady work faced us", "a large size in stockings is hard to sell",
    "the boy was there when the sun rose", "a rod is used to catch pink salmon",
    "the source of the huge river is the clear spring", "kick the ball straight and follow through",
    "help the woman get back to her feet", "a pot of tea helps to pass the evening",
    "smoky fires lack flame and heat", "the soft cushion broke the man's fall",
    "the salt breeze came across from the sea", "the girl at the booth sold fifty bonds",
    "the small pup gnawed a hole in the sock", "the fish twisted and turned on the bent hook",
    "press the pants and sew a button on the vest", "the swan dive was far short of perfect",
    "the beauty of the view stunned the young boy", "two blue fish swam in the tank",
    "her purse was full of useless trash", "the colt reared and threw the tall rider",
    "it snowed rained and hailed the same morning", "read verse out loud for pleasure",
    "hoist the load to your left shoulder", "take the winding path to reach the lake",
    "note closely the size of the gas tank", "wipe the grease off his dirty face",
    "mend the coat before you go out", "the wrist was badly strained and hung limp",
    "the stray cat gave birth to kittens", "the young girl gave no clear response",
    "the meal was cooked before the bell rang", "what joy there is in living",
]


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the decoding workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def corpus(workdir: Path, seconds: float, rate: int = 16000):
    flite = shutil.which("flite")
    if flite is None:
        sys.exit("bench_score: flite is not installed (Debian package flite)")
    parts, refs, pos = [np.zeros(rate // 2)], [], rate // 2
    i = 0
    while pos / rate < seconds:
        text = HARVARD[i % len(HARVARD)]
        wav = workdir / "s.wav"
        subprocess.run([flite, "-voice", "slt", "-t", text, "-o", str(wav)], check=True)
        x, r = sf.read(str(wav), dtype="float64")
        if r != rate:
            sys.exit(f"bench_score: flite wrote {r} Hz, expected {rate}")
        refs.append(Utterance(f"slt-{i:04d}", "slt", text, pos / rate, (pos + x.size) / rate, "bench"))
        parts += [x, np.zeros(rate // 2)]
        pos += x.size + rate // 2
        i += 1
    path = workdir / "speech.wav"
    sf.write(str(path), np.concatenate(parts), rate, subtype="PCM_16")
    return path, refs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="audio to synthesise (s)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-score-") as tmp:
        path, refs = corpus(Path(tmp), args.seconds)
        source = AudioSource(path)
        cuts = cut_by_segments(refs, source.rate, source.samples, 0.1)
        speech_s = sum(c.stop - c.start for c in cuts) / source.rate
        print(f"# {len(cuts)} utterances, {speech_s:.1f} s decoded of {source.duration_s:.1f} s audio, "
              f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}", flush=True)
        walls = {}
        for jobs in (1, 2):
            cpu0 = _cpu_s()
            hyps, wall = timed(lambda jobs=jobs: decode_cuts(DecoderSpec(), source, cuts, jobs=jobs))
            cpu = _cpu_s() - cpu0
            walls[jobs] = wall
            wer = score_utterances(refs, hyps).totals.wer_percent
            report("score", f"pocketsphinx, {jobs} job{'s' if jobs > 1 else ''}", speech_s, wall,
                   f"{wall / speech_s:.3f} s wall and {cpu / speech_s:.3f} s CPU per s of audio  WER {wer:.2f} %")
        print(f"# speed-up with 2 jobs: {walls[1] / walls[2]:.2f}x (load average {os.getloadavg()[0]:.2f})",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
