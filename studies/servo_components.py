"""Why the visual servo costs the AOI-steered beams: every source of a simulated take through the beam, apart.

The simulator's mix is linear (docs/format.md, "Simulator sidecar"): a take's audio is the speech
image at its gain, the noise-loudspeaker image at the SNR's gain and the robot noise at its own
level.  Delay-and-sum with delays from an AOI timeline is linear too, so the beam of the mix is the
sum of the beams of the parts.  For each condition of a finished run (``make reproduce`` with the
images kept: RESULTS/images/COND and the take RESULTS/snrS/COND), this beamforms each part with the
steering the take's own beam had (its tracked aoi.csv; ``--truth``: the true AOI) and prints, per
method and part, its power over the speech (the union of the utterances' spans) at the reference
microphone and in the beam, in dBFS, and the gain through the beam in dB, broadband and in octave
bands (the Kinect's 4 microphones span 22.6 cm: below about 500 Hz no beam of them is directional,
and the noises' power is mostly there); then the SNR gain (speech gain - noise gain) per band and
each source's direction as the array sees it: the cone angle (deg from the
plane normal to the microphone line through the array centre, + = left, as vbeam's AOI; a linear
array cannot tell directions of one cone apart), mean of its absolute value over the speech.

    python studies/servo_components.py RESULTS [--snr 15] [--condition NST-1 ...] [--method ds-aoi ...] [--truth]
        [--keep DIR]

``--keep DIR`` also writes each beam of the take's audio and of the same mix without the robot's
noise, for ``vbeam score`` (docs/reproduce.md, "Where the servo's cost comes from", decodes them).

The beam of the sum of the parts is checked against the beam of the take's audio (a take that is not
the mix of these images stops the study).
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vbcli.audio import audio_writer, iter_blocks  # noqa: E402
from vbcli.dsp.aoi import AoiTrack  # noqa: E402
from vbcli.dsp.beamformers import BEAMFORMERS  # noqa: E402
from vbcli.dsp.methods import BeamJob, BeamParams  # noqa: E402
from vbcli.sim.run import IMAGES_FILES, STEP, images_noise_gain, read_images  # noqa: E402
from vbcli.sim.scene import Scene, array_pose  # noqa: E402
from vbcli.take import Take, from_dict  # noqa: E402

BLOCK = 1 << 16
PARTS = ("speech", "loudspeakers", "robot", "noise")  # noise = loudspeakers + robot, as mixed
WITHOUT_ROBOT = "speech+loudspeakers"  # the take's mix with the robot's noise taken out
#: the beam of the parts' sum against the beam of the take's audio: int16 rounding of the take
MAX_MIX_ERROR_DB = -40.0


@dataclass(frozen=True)
class Images:
    """An images directory, its columns read in blocks at the mix's gains for ``snr_db``."""

    path: Path
    state: dict
    trajectory: np.ndarray  # base offset, speed, head pan and pan rate every STEP samples
    scene: Scene
    gains: dict[str, float]  # speech, loudspeakers, robot
    n_ch: int

    @classmethod
    def open(cls, path: Path, snr_db: float) -> Images:
        state, trajectory = read_images(path)
        return cls(path, state, trajectory, from_dict(Scene, state["scene"]),
                   {"speech": float(state["speech_gain"]), "loudspeakers": images_noise_gain(state, snr_db),
                    "robot": 1.0}, int(state["n_channels"]))

    @property
    def n_total(self) -> int:
        return int(self.state["n_total"])

    @property
    def intervals(self) -> list[tuple[int, int]]:
        return [(int(a), int(b)) for a, b in self.state["intervals"]]

    def part(self, name: str) -> Iterator[np.ndarray]:
        """``(n_ch, n)`` blocks of part ``name`` as the take mixes it."""
        c = self.n_ch
        spill = np.memmap(self.path / IMAGES_FILES["audio"], np.float32, "r").reshape(-1, 3 * c + 2)
        cols = {"speech": [(0, "speech")], "loudspeakers": [(c, "loudspeakers")], "robot": [(2 * c, "robot")],
                "noise": [(c, "loudspeakers"), (2 * c, "robot")],
                WITHOUT_ROBOT: [(0, "speech"), (c, "loudspeakers")]}[name]
        for s in range(0, self.n_total, BLOCK):
            e = min(s + BLOCK, self.n_total)
            yield sum(self.gains[g] * np.asarray(spill[s:e, k:k + c], np.float64).T for k, g in cols)


def speech_mask(start: int, n: int, intervals: Sequence[tuple[int, int]]) -> np.ndarray:
    mask = np.zeros(n, bool)
    for a, b in intervals:
        mask[max(a - start, 0):max(min(b - start, n), 0)] = True
    return mask


FRAME = 1024  # samples of a spectrum frame (64 ms at 16 kHz); BLOCK is a multiple of it
#: octave bands (Hz): name, low edge, high edge; "all" is the whole band
BANDS = (("all", 0.0, 8000.0), ("250 Hz", 177.0, 354.0), ("500 Hz", 354.0, 707.0), ("1 kHz", 707.0, 1414.0),
         ("2 kHz", 1414.0, 2828.0), ("4 kHz", 2828.0, 5657.0))


def band_powers(blocks: Iterator[np.ndarray], channel: int, intervals: Sequence[tuple[int, int]],
                rate: int = 16000) -> np.ndarray:
    """Mean power per band of ``BANDS`` (full scale = 1) of row ``channel`` of ``(rows, n)`` blocks (each
    a multiple of ``FRAME`` samples long but the last), over the Hann-windowed frames that lie inside
    ``intervals``."""
    window = np.hanning(FRAME)
    freqs = np.fft.rfftfreq(FRAME, 1 / rate)
    select = np.array([(freqs >= lo) & (freqs < hi) for _, lo, hi in BANDS], float)
    total, frames, start = np.zeros(len(BANDS)), 0, 0
    for block in blocks:
        x = block[channel]
        n = len(x) // FRAME * FRAME
        inside = speech_mask(start, n, intervals).reshape(-1, FRAME).all(axis=1)
        if inside.any():
            spectra = np.abs(np.fft.rfft(x[:n].reshape(-1, FRAME)[inside] * window, axis=1)) ** 2
            total += select @ spectra.sum(axis=0)
            frames += int(inside.sum())
        start += len(x)
    # Parseval: the frame's power is sum |X|^2 * 2 / (FRAME * sum w^2) over the positive frequencies
    return total * 2 / (FRAME * np.sum(window**2)) / frames if frames else np.full(len(BANDS), np.nan)


def db(power: float) -> float:
    return 10 * math.log10(power) if power > 0 else float("-inf")


def cone_angles(images: Images) -> dict[str, float]:
    """Mean |cone angle| (deg) over the speech of the target, each noise loudspeaker and the robot."""
    scene, traj = images.scene, images.trajectory
    pos = np.arange(len(traj)) * STEP
    rows = np.zeros(len(traj), bool)
    for a, b in images.intervals:
        rows |= (pos >= a) & (pos < b)
    dx, pan = traj[rows, 0], traj[rows, 2]
    centre, yaw = array_pose(scene, dx, pan)
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    robot_at_p2 = array_pose(scene, 0.0, 0.0)[0] + np.asarray(scene.robot_noise_offset_m)
    points = {"target": np.broadcast_to(np.asarray(scene.target_xyz, float), centre.shape),
              "robot": robot_at_p2 + np.stack([dx, np.zeros_like(dx), np.zeros_like(dx)], axis=-1)}
    for k in range(scene.noise_sources):
        points[f"loudspeaker {k + 1}"] = np.broadcast_to(np.asarray(getattr(scene, f"noise{k + 1}_m"), float),
                                                         centre.shape)
    out = {}
    for name, p in points.items():
        u = p - centre
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        out[name] = float(np.mean(np.abs(np.degrees(np.arcsin(np.sum(u * left, axis=-1))))))
    return out


def steering(take: Take, truth: bool) -> AoiTrack:
    """The take's AOI timeline: the tracked one (its aoi.csv), or with ``truth`` the true one."""
    streams = take.manifest.streams
    if not truth and streams.aoi is None:
        raise SystemExit(f"{take.path}: no tracked AOI; run `vbeam track {take.path}` first, or give --truth")
    table = take.read_table(streams.truth.aoi if truth else streams.aoi)
    return AoiTrack.from_table({k: table[k] for k in ("stamp_ns", "aoi_deg")}, take.manifest.time_base_ns,
                               streams.audio.sample_rate_hz)


def beam_of(method: str, audio: Path, take: Take, aoi: AoiTrack, out: Path) -> Path:
    entry = BEAMFORMERS.entry(method)
    job = BeamJob(audio, take.geometry, aoi if entry.needs_aoi else None,
                  BeamParams(c=take.geometry.speed_of_sound_m_s))
    entry.build().run(job, out, "FLOAT", None)
    return out


def study(images_dir: Path, take_dir: Path, snr: float, methods: Sequence[str], truth: bool,
          keep: Path | None = None) -> list[dict]:
    """The rows of every method and part for the take ``take_dir`` mixed from ``images_dir`` at ``snr`` dB.

    ``keep``: a folder that receives, per method, the beam of the take's audio (``COND-METHOD.wav``)
    and the beam of the same mix without the robot's noise (``COND-METHOD-without-robot.wav``), to decode.
    """
    images = Images.open(images_dir, snr)
    take = Take.open(str(take_dir))
    condition = str(images.state["request"]["condition"])
    rate = take.manifest.streams.audio.sample_rate_hz
    aoi = steering(take, truth)
    ref = take.geometry.reference
    common = {"condition": condition, "snr_db": snr, "aoi": "truth" if truth else "tracked"}
    rows = []
    with tempfile.TemporaryDirectory(prefix="vbeam-servo-") as tmp:
        wavs = {}
        for part in PARTS + ((WITHOUT_ROBOT,) if keep else ()):
            wavs[part] = Path(tmp) / f"{part}.wav"
            with audio_writer(wavs[part], rate, images.n_ch, "FLOAT") as handle:
                for block in images.part(part):
                    handle.write(block.T)
        mix = take.file(take.manifest.streams.audio.file.path)
        inputs = {part: band_powers(images.part(part), ref, images.intervals) for part in PARTS}
        for method in methods:
            beams = {p: beam_of(method, w, take, aoi, Path(tmp) / f"{method}-{p}.wav") for p, w in wavs.items()}
            whole = beam_of(method, mix, take, aoi, Path(tmp) / f"{method}-mix.wav")
            residual = (a - b - c for a, b, c in zip(iter_blocks(whole, BLOCK), iter_blocks(beams["speech"], BLOCK),
                                                     iter_blocks(beams["noise"], BLOCK), strict=False))
            mismatch = db(band_powers(residual, 0, images.intervals)[0]) - \
                db(band_powers(iter_blocks(whole, BLOCK), 0, images.intervals)[0])
            if mismatch > MAX_MIX_ERROR_DB:
                raise SystemExit(f"{take.path}: its audio is not the mix of {images.path} at {snr:g} dB "
                                 f"(beam residual {mismatch:.1f} dB): give the SNR the take was mixed at")
            if keep:
                keep.mkdir(parents=True, exist_ok=True)
                shutil.move(whole, keep / f"{condition}-{method}.wav")
                shutil.move(beams[WITHOUT_ROBOT], keep / f"{condition}-{method}-without-robot.wav")
            gain = {}
            for part in PARTS:
                p_in = inputs[part]
                p_out = band_powers(iter_blocks(beams[part], BLOCK), 0, images.intervals)
                gain[part] = [db(o) - db(i) for o, i in zip(p_out, p_in, strict=True)]
                for k, (band, _, _) in enumerate(BANDS):
                    rows.append({**common, "method": method, "part": part, "band": band,
                                 "input_dbfs": round(db(p_in[k]), 2), "beam_dbfs": round(db(p_out[k]), 2),
                                 "gain_db": round(gain[part][k], 2)})
            for k, (band, _, _) in enumerate(BANDS):
                rows.append({**common, "method": method, "part": "snr gain (speech - noise)", "band": band,
                             "input_dbfs": "", "beam_dbfs": "",
                             "gain_db": round(gain["speech"][k] - gain["noise"][k], 2)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--snr", type=float, default=15.0, help="the SNR folder (dB) whose takes are studied")
    parser.add_argument("--condition", action="append", help="default: NST-1 NST-2 VbST-1 VbST-2")
    parser.add_argument("--method", action="append", help="linear methods only (default: ds-aoi ds)")
    parser.add_argument("--truth", action="store_true", help="steer with the true AOI, not the tracked one")
    parser.add_argument("--keep", type=Path, help="write the beams with and without the robot's noise here")
    args = parser.parse_args()
    conditions = args.condition or ["NST-1", "NST-2", "VbST-1", "VbST-2"]
    methods = args.method or ["ds-aoi", "ds"]
    writer = csv.DictWriter(sys.stdout, ["condition", "snr_db", "aoi", "method", "part", "band", "input_dbfs",
                                         "beam_dbfs", "gain_db"])
    writer.writeheader()
    angles = {}
    for cond in conditions:
        writer.writerows(study(args.results / "images" / cond, args.results / f"snr{args.snr:g}" / cond, args.snr,
                               methods, args.truth, args.keep))
        sys.stdout.flush()
        angles[cond] = cone_angles(Images.open(args.results / "images" / cond, args.snr))
    print("\ncondition,source,mean_abs_cone_angle_deg")
    for cond, a in angles.items():
        for name, value in a.items():
            print(f"{cond},{name},{value:.2f}")


if __name__ == "__main__":
    main()
