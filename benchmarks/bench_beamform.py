"""Benchmark ``vbeam beamform`` methods: real-time factor and peak memory.

    python benchmarks/bench_beamform.py              # 10-minute file: RTF of every method
    python benchmarks/bench_beamform.py --hour       # also peak memory on a one-hour file
    python benchmarks/bench_beamform.py --methods ds-aoi,mvdr-aoi
    python benchmarks/bench_beamform.py --quality 0   # SI-SDR/PESQ/STOI in a simulated room, 0 dB SNR

Inputs are generated into /tmp (4 channels, 16 kHz, PCM_16: a plane wave
at a moving AOI in white noise, with a 30 fps AOI timeline).  Every
method runs in its own single-threaded process, so each peak-memory
figure is that method's alone (ru_maxrss of the child).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import report, single_thread, timed  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

FS = 16000
TMP = Path("/tmp/vbeam-bench-beamform")


def make_input(seconds: int) -> tuple[Path, Path]:
    """A 4-channel PCM_16 WAV and an AOI CSV of ``seconds``, written in blocks (cached)."""
    import soundfile as sf

    from vbcli.geometry import KINECT, planar_delays
    from vbcli.take import TABLES, write_table

    TMP.mkdir(parents=True, exist_ok=True)
    wav, csv = TMP / f"in-{seconds}s.wav", TMP / f"aoi-{seconds}s.csv"
    if wav.is_file() and csv.is_file():
        return wav, csv
    rng = np.random.default_rng(0)
    block = 10 * FS
    tau = planar_delays(KINECT, 25.0) * FS
    with sf.SoundFile(str(wav), "w", FS, 4, "PCM_16") as handle:
        for start in range(0, seconds * FS, block):
            n = min(block, seconds * FS - start)
            t = (start + np.arange(n)) / FS
            sig = np.stack([0.3 * np.sin(2 * np.pi * 440 * (t - d / FS)) for d in tau])
            handle.write((sig + 0.05 * rng.standard_normal((4, n))).T)
    stamps = np.arange(0, seconds, 1 / 30)
    aoi = 25.0 + 10.0 * np.sin(2 * np.pi * stamps / 20)
    write_table(csv, TABLES["aoi"], {
        "stamp_ns": (stamps * 1e9).astype(np.int64), "aoi_deg": aoi, "confidence": np.ones(len(stamps)),
        "state": np.array(["tracked"] * len(stamps), dtype=object),
        "box_x_px": np.full(len(stamps), np.nan), "box_y_px": np.full(len(stamps), np.nan),
        "box_w_px": np.full(len(stamps), np.nan), "box_h_px": np.full(len(stamps), np.nan),
    }, overwrite=True)
    return wav, csv


def run_one(method: str, wav: Path, csv: Path, postfilter: bool) -> None:
    """Child process: one method on one file; prints one report line."""
    from vbcli.dsp.aoi import AoiTrack
    from vbcli.dsp.methods import BeamJob, BeamParams, beamform
    from vbcli.geometry import KINECT
    from vbcli.take import TABLES, read_table

    track = AoiTrack.from_table(read_table(csv, TABLES["aoi"]), 0, FS, source=str(csv))
    job = BeamJob(wav, KINECT, track, BeamParams(postfilter=postfilter))
    out = TMP / f"out-{method}.wav"
    cpu0 = time.process_time()
    result, wall = timed(lambda: beamform(method, job, out, "PCM_16", overwrite=True,
                                          sidecar=out.with_suffix(".json")))
    cpu = time.process_time() - cpu0
    media = result.n_samples / FS
    label = method + ("+pf" if postfilter else "")
    report("beamform", f"{label} ({media / 60:.0f} min)", media, wall,
           f"cpu {cpu:6.2f} s = {media / cpu:7.1f}x real time per core")


def quality(seconds_noise_db: float = 0.0) -> None:
    """Scores of every method on a reverberant room (pyroomacoustics) with flite speech.

    Shoebox 6 x 5 x 3 m, RT60 0.35 s; Kinect array at (3, 1.5, 1.2) m, MRA along +y;
    target (flite ``slt``) 2 m away at AOI +20 deg; a white-noise loudspeaker 2.5 m away
    at AOI -50 deg, scaled to ``seconds_noise_db`` dB SNR at the reference microphone.
    """
    import shutil
    import tempfile

    import pyroomacoustics as pra
    import soundfile as sf

    from vbcli.dsp.aoi import AoiTrack
    from vbcli.dsp.methods import BeamJob, BeamParams, beamform
    from vbcli.dsp.metrics import score
    from vbcli.geometry import KINECT

    if shutil.which("flite") is None:
        print("flite is not installed: no quality run")
        return
    tmp = Path(tempfile.mkdtemp(prefix="vbeam-quality-"))
    text = ("The robot turns its head toward the stop sign and listens to the speaker. "
            "Meanwhile the other loudspeaker keeps playing noise into the room.")
    subprocess.run(["flite", "-voice", "slt", "-t", text, "-o", str(tmp / "speech.wav")], check=True)
    speech, fs = sf.read(str(tmp / "speech.wav"))
    speech = np.concatenate([np.zeros(fs // 2), speech, np.zeros(fs // 2)])
    rng = np.random.default_rng(1)
    noise = rng.standard_normal(len(speech))
    e_abs, max_order = pra.inverse_sabine(0.35, [6.0, 5.0, 3.0])
    centre = np.array([3.0, 1.5, 1.2])
    mics = (np.asarray(KINECT.mics_m) + centre).T  # array frame x, y = room x, y (MRA along +y)

    def at(aoi: float, dist: float) -> list[float]:
        th = np.radians(aoi)
        return list(centre + dist * np.array([-np.sin(th), np.cos(th), 0.0]))

    images = []
    for src, pos in ((speech, at(20.0, 2.0)), (noise, at(-50.0, 2.5))):
        room = pra.ShoeBox([6.0, 5.0, 3.0], fs=fs, materials=pra.Material(e_abs), max_order=max_order)
        room.add_source(pos, signal=src)
        room.add_microphone_array(mics)
        room.simulate()
        images.append(room.mic_array.signals[:, : len(speech)])
    target, interf = images
    gain = np.sqrt(np.mean(target[0] ** 2) / np.mean(interf[0] ** 2) / 10 ** (seconds_noise_db / 10))
    mix = target + gain * interf
    peak = np.max(np.abs(mix)) / 0.9
    mix, clean = mix / peak, target[0] / peak
    sf.write(str(tmp / "mix.wav"), mix.T, fs, "FLOAT")
    track = AoiTrack.constant(20.0, fs)
    print(f"room RT60 0.35 s, target +20 deg, white-noise source -50 deg, {seconds_noise_db:g} dB SNR at ch1")
    print(f"{'method':<16} {'SI-SDR (dB)':>12} {'PESQ (MOS-LQO)':>15} {'STOI (0..1)':>12}")
    s0 = score(mix[0], clean, fs)
    print(f"{'(input ch1)':<16} {s0.si_sdr_db:12.2f} {s0.pesq_mos:15.2f} {s0.stoi:12.3f}")
    for name in ("ds", "ds-aoi", "mvdr-aoi", "beamformit", "beamformit-aoi"):
        for pf in (False, True):
            job = BeamJob(tmp / "mix.wav", KINECT, track, BeamParams(postfilter=pf))
            beamform(name, job, tmp / "out.wav", "FLOAT", overwrite=True)
            y, _ = sf.read(str(tmp / "out.wav"))
            sc = score(y, clean, fs)
            print(f"{name + ('+pf' if pf else ''):<16} {sc.si_sdr_db:12.2f} {sc.pesq_mos:15.2f} {sc.stoi:12.3f}")
    shutil.rmtree(tmp)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="")
    parser.add_argument("--hour", action="store_true", help="also the one-hour memory run")
    parser.add_argument("--quality", type=float, default=None, metavar="SNR_DB",
                        help="instead: scores of every method in a simulated room at this SNR")
    parser.add_argument("--one", nargs=4, metavar=("METHOD", "WAV", "CSV", "PF"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        run_one(args.one[0], Path(args.one[1]), Path(args.one[2]), args.one[3] == "1")
        return 0
    if args.quality is not None:
        quality(args.quality)
        return 0
    from vbcli.dsp.beamformers import BEAMFORMERS

    methods = args.methods.split(",") if args.methods else list(BEAMFORMERS)
    runs = [(m, False) for m in methods] + [("ds-aoi", True)]
    status = 0
    for seconds in (600,) + ((3600,) if args.hour else ()):
        wav, csv = make_input(seconds)
        for method, pf in runs:
            status |= subprocess.call([sys.executable, __file__, "--one", method, str(wav), str(csv),
                                       "1" if pf else "0"])
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
