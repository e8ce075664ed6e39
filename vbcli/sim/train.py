"""Environment-matched training material for acoustic-model adaptation (``vbeam simulate --train``).

The paper's recogniser was trained on *environment-based training* data
(EbT, docs/testbed.md): clean speech convolved with Kinect impulse responses
measured at 11 angles between -150 and 150 deg at 1, 2 and 3 m, a quarter of
it noise-free, the rest with robot and restaurant noise at 10-20 dB SNR.
This module renders its counterpart in the simulated testbed room:

* **Static scenes**, one per (angle, distance) pair, as the measured
  responses were: the speech loudspeaker stays where the test scenes have
  it (``Scene.target_xyz``); the robot stands ``d`` metres in front of it
  (toward ``-y``, as in the tests) with its array turned so that the
  loudspeaker is at AOI ``theta`` (MRA azimuth ``90 deg - theta``).  Each
  pose's room responses (image-source model, the test scenes' calibrated
  absorption, full length ``RT60 + 50 ms``) to the four Kinect microphones
  are computed once, for the speech loudspeaker, the testbed's two noise
  loudspeakers and the robot's body.
* **Utterances**: sentences of the pool's train split (never a sentence of
  the test scenes; ``training_sentences``) read by the flite voices in turn
  (or a user corpus), each in one pose (the 33 poses in shuffled
  rounds, so they are used equally), convolved with its responses, the
  active speech at the reference microphone at ``Scene.speech_level_dbfs``.
* **Noise**: ``clean_share`` of the utterances (chosen at random, exactly
  ``clean_share n`` rounded half up) have none; the others get restaurant noise from
  noise loudspeaker 1, or 1 and 2 (even odds), at an SNR drawn uniformly in
  ``snr_db`` (the test scenes' definition: speech image over summed
  noise-loudspeaker images, power at the reference microphone over the
  speech), plus the robot's noise at its own level (fans, and motion noise
  for a base speed drawn uniformly up to ``vmax``).
* **Layout**: utterance after utterance, each with ``pad_s`` of its scene's
  background before it and its reverberation tail (``RT60 + 50 ms``) after
  it; ``segments`` span the speech as its direct sound reaches the
  reference microphone.

Output: a take (docs/format.md) with the 4-channel ``audio.wav`` (PCM_16),
``refs/`` (text, segments, utt2spk) and ``truth/scene.json`` (schema
``vbeam.train-scene``: every utterance's sentence id, voice, AOI, distance,
noise, SNR and the seed), which ``vbeam adapt`` reads.

Efficiency: the cost is one FFT convolution per source and utterance; the
responses are cached per pose (33 poses, about 1 MB each).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import fftconvolve

from vbcli import __version__
from vbcli.audio import audio_writer
from vbcli.errors import SimulationError, UsageError
from vbcli.fsio import write_text
from vbcli.geometry import KINECT, ArrayGeometry
from vbcli.sim.acoustics import (
    build_rirs,
    calibrated_absorption,
    image_sources,
    lattice_images,
    sabine,
)
from vbcli.sim.noise import RestaurantNoise, RobotNoise
from vbcli.sim.run import START_NS, _robot_gains
from vbcli.sim.scene import TRAIN_SCENE_SCHEMA, Scene, array_to_room, mic_positions
from vbcli.sim.speech import (
    FLITE_VOICES,
    Sentence,
    draw_sentences,
    flite_path,
    flite_say,
    iter_corpus_utterances,
    reference_words,
    sentences_sha256,
)
from vbcli.take import (
    AUDIO_FILE,
    AudioStream,
    ReferencesStream,
    Source,
    TruthStream,
    create_take,
    file_ref,
    new_manifest,
    provenance,
    write_manifest,
)

LOG = logging.getLogger("vbcli.sim.train")

FS = 16000
TRAIN_ANGLES_DEG = tuple(float(a) for a in range(-150, 151, 30))  # 11 angles, as EbT's measured responses
TRAIN_DISTANCES_M = (1.0, 2.0, 3.0)
SCENE_FILE = "truth/scene.json"
NOISE_SPAN_S = 600.0  # restaurant-noise material per loudspeaker; each utterance takes a random stretch


@dataclass(frozen=True)
class TrainRequest:
    utterances: int
    seed: int
    output: Path
    overwrite: bool = False
    scene: Scene = field(default_factory=Scene)
    speech_dir: str | None = None  # a user corpus instead of flite (vbcli.sim.speech.iter_corpus_utterances)
    angles_deg: tuple[float, ...] = TRAIN_ANGLES_DEG
    distances_m: tuple[float, ...] = TRAIN_DISTANCES_M
    clean_share: float = 0.25
    snr_db: tuple[float, float] = (10.0, 20.0)
    pad_s: float = 0.3
    voices: tuple[str, ...] = FLITE_VOICES


@dataclass(frozen=True)
class TrainResult:
    take: Path
    utterances: int
    clean: int
    duration_s: float
    speech_s: float
    timings_s: dict[str, float]


def training_sentences(n: int, rng: np.random.Generator) -> tuple[str, list[Sentence]]:
    """The sentences read for training and the split they come from: ``n`` of the pool's train
    split (``vbcli.sim.speech.draw_sentences``), never a sentence of the test scenes."""
    return "train", draw_sentences(n, rng, split="train")


@dataclass(frozen=True)
class Pose:
    aoi_deg: float
    distance_m: float

    def array(self, scene: Scene) -> tuple[np.ndarray, float]:
        """Array centre in the room and its MRA azimuth (rad): ``distance_m`` in front of the
        speech loudspeaker (toward -y), turned so that the loudspeaker is at ``aoi_deg``."""
        tx, ty, _ = scene.target_xyz
        centre = np.array([tx, ty - self.distance_m, scene.head_height_m])
        return centre, math.radians(90.0 - self.aoi_deg)


def _check_room(scene: Scene, poses: list[Pose]) -> None:
    room = np.asarray(scene.room_m)
    for p in poses:
        centre, yaw = p.array(scene)
        body = _robot_xyz(scene, centre, yaw)
        for name, xyz in (("array", centre), ("robot body", body)):
            if np.any(xyz[:2] < 0.2) or np.any(xyz[:2] > room[:2] - 0.2):
                raise UsageError(
                    f"training pose AOI {p.aoi_deg:g} deg at {p.distance_m:g} m puts the {name} at "
                    f"({xyz[0]:.2f}, {xyz[1]:.2f}) m, outside the {room[0]:g} x {room[1]:g} m room (0.2 m margin)",
                    hint="use distances up to the loudspeaker's distance from the wall behind the robot",
                )


def _robot_xyz(scene: Scene, centre: np.ndarray, yaw: float) -> np.ndarray:
    """The robot body's noise source: ``robot_noise_offset_m`` from the array, in the array's frame
    (the tests' robot faces +y, where the two frames agree)."""
    return array_to_room(centre, yaw, np.array([scene.robot_noise_offset_m]))[0]


@dataclass
class PoseAcoustics:
    speech: np.ndarray  # (n_mics, L) responses from the speech loudspeaker
    noise: list[np.ndarray]  # per noise loudspeaker
    robot: np.ndarray
    direct_samples: int  # speech direct-path delay to the reference microphone
    robot_gains: tuple[float, float]


class Renderer:
    """Room responses per pose (cached) and the noise material of one training run."""

    def __init__(self, req: TrainRequest, geometry: ArrayGeometry, noise_seed: np.random.SeedSequence,
                 babble: list[np.ndarray]) -> None:
        self.scene = scene = req.scene
        self.geometry = geometry
        self.mics_local = geometry.positions
        self.ref = geometry.reference
        p2 = mic_positions(scene, self.mics_local, 0.0, 0.0)[self.ref]
        # the test scenes' absorption (vbcli.sim.run), so that the room sounds the same
        self.absorption = calibrated_absorption(scene.room_m, scene.rt60_s, scene.target_xyz,
                                                (float(p2[0]), float(p2[1]), float(p2[2])), FS)
        self.length = int(round((scene.rt60_s + 0.05) * FS))
        self.noise_xyz = [scene.noise1_m, scene.noise2_m]
        seeds = noise_seed.spawn(len(self.noise_xyz) + 1)
        self.noises = [RestaurantNoise(np.random.default_rng(s), babble, NOISE_SPAN_S + 1.0) for s in seeds[:-1]]
        self.robot = RobotNoise(np.random.default_rng(seeds[-1]), scene.motion.vmax_m_s, 1.0)
        self._order = sabine(scene.rt60_s, scene.room_m)[1]
        self._cache: dict[Pose, PoseAcoustics] = {}

    def _rirs(self, source: tuple[float, float, float], mics: np.ndarray) -> np.ndarray:
        images = image_sources(self.scene.room_m, self.scene.rt60_s, source, fs=FS, absorption=self.absorption)
        return build_rirs(images, mics, FS, self.length)

    def pose(self, pose: Pose) -> PoseAcoustics:
        hit = self._cache.get(pose)
        if hit is not None:
            return hit
        centre, yaw = pose.array(self.scene)
        mics = array_to_room(centre, yaw, self.mics_local)
        speech = self._rirs(self.scene.target_xyz, mics)
        noise = [self._rirs(xyz, mics) for xyz in self.noise_xyz]
        body = _robot_xyz(self.scene, centre, yaw)
        robot = build_rirs(lattice_images(self.scene.room_m, body, self._order, self.absorption), mics, FS,
                           self.length)
        direct = float(np.linalg.norm(mics[self.ref] - np.asarray(self.scene.target_xyz))) / 343.0
        gains = _robot_gains(self.scene, robot[self.ref], self.robot)
        out = PoseAcoustics(speech, noise, robot, int(round(direct * FS)), gains)
        self._cache[pose] = out
        return out

    def render(self, dry: np.ndarray, pose: Pose, noisy: bool, snr_db: float, n_noise: int, speed: float,
               rng: np.random.Generator, pad: int) -> tuple[np.ndarray, int]:
        """One utterance's array signals ``(n_mics, n)`` and where its speech starts at the reference mic."""
        ac = self.pose(pose)
        n = pad + len(dry) + self.length
        image = np.zeros((len(self.mics_local), n))
        wet = fftconvolve(dry[None, :], ac.speech, axes=1)
        image[:, pad:pad + wet.shape[1]] = wet
        start = pad + ac.direct_samples
        active = slice(start, start + len(dry))
        p_speech = float(np.mean(image[self.ref, active] ** 2))
        if p_speech <= 0:
            raise SimulationError("a training utterance is silent at the reference microphone")
        image *= 10 ** (self.scene.speech_level_dbfs / 20) / math.sqrt(p_speech)
        if not noisy:
            return image, start
        p_speech = float(np.mean(image[self.ref, active] ** 2))
        at = int(rng.integers(0, int(NOISE_SPAN_S * FS) - n - self.length))
        noise = np.zeros_like(image)
        for k in range(n_noise):
            x = self.noises[k].render(at, n + self.length - 1)
            noise += fftconvolve(x[None, :], ac.noise[k], axes=1, mode="valid")
        p_noise = float(np.mean(noise[self.ref, active] ** 2))
        if p_noise > 0:
            image += noise * math.sqrt(p_speech / (p_noise * 10 ** (snr_db / 10)))
        if self.scene.robot_noise:
            self.robot.fan_gain, self.robot.motion_gain = ac.robot_gains
            m = n + self.length - 1
            body = self.robot.render(np.full(m, speed), np.zeros(m))
            image += fftconvolve(body[None, :], ac.robot, axes=1, mode="valid")
        return image, start


@dataclass(frozen=True)
class _Item:
    utt: str
    speaker: str
    words: str
    sentence: str | None
    audio: np.ndarray


def _items(req: TrainRequest, rng: np.random.Generator) -> tuple[str, Iterator[_Item], list[np.ndarray]]:
    """The split name, the utterances and the babble talkers' material."""
    if req.speech_dir:
        corpus = iter_corpus_utterances(req.speech_dir, req.utterances, rng)
        first = [next(corpus) for _ in range(min(24, req.utterances))]

        def from_corpus() -> Iterator[_Item]:
            for i, u in enumerate([*first, *corpus]):
                yield _Item(f"{u.speaker}-train-{i + 1:05d}", u.speaker, u.text, None, np.asarray(u.audio, float))

        return "corpus", from_corpus(), [np.asarray(u.audio, float) for u in first]
    flite_path()
    split, chosen = training_sentences(req.utterances, rng)
    _, babble_sentences = training_sentences(12, np.random.default_rng(rng.integers(2**32)))
    babble = [flite_say(s.text, req.voices[k % len(req.voices)]) for k, s in enumerate(babble_sentences)]

    def from_flite() -> Iterator[_Item]:
        for i, s in enumerate(chosen):
            voice = req.voices[i % len(req.voices)]
            spk = voice.replace("-", "_")
            yield _Item(f"{spk}-train-{i + 1:05d}", spk, reference_words(s.text), s.id, flite_say(s.text, voice))

    return split, from_flite(), babble


def check_request(req: TrainRequest) -> None:
    if req.utterances < 1:
        raise UsageError("--utterances must be at least 1")
    if not 0.0 <= req.clean_share <= 1.0:
        raise UsageError(f"clean share {req.clean_share} is not between 0 and 1")
    lo, hi = req.snr_db
    if lo > hi:
        raise UsageError(f"SNR range {lo:g}..{hi:g} dB is empty")
    if not req.angles_deg or not req.distances_m:
        raise UsageError("training needs at least one angle and one distance")


def render_training(req: TrainRequest, progress: Callable[[float, float], None] | None = None,
                    geometry: ArrayGeometry = KINECT) -> TrainResult:
    """Render ``req`` into a new take at ``req.output``; see the module docstring."""
    check_request(req)
    t0 = time.perf_counter()
    poses = [Pose(a, d) for d in req.distances_m for a in req.angles_deg]
    _check_room(req.scene, poses)
    seed_speech, seed_noise, seed_scene, seed_mix = np.random.SeedSequence(req.seed).spawn(4)
    rng_speech, rng_scene, rng_mix = (np.random.default_rng(s) for s in (seed_speech, seed_scene, seed_mix))
    n = req.utterances
    pose_order: list[int] = []
    while len(pose_order) < n:
        pose_order += [int(i) for i in rng_scene.permutation(len(poses))]
    n_clean = int(math.floor(req.clean_share * n + 0.5))
    clean = np.zeros(n, bool)
    clean[rng_scene.permutation(n)[:n_clean]] = True
    snrs = rng_scene.uniform(req.snr_db[0], req.snr_db[1], n)
    n_noise = rng_scene.integers(1, 3, n)
    speeds = rng_scene.uniform(0.0, req.scene.motion.vmax_m_s, n)
    split, items, babble = _items(req, rng_speech)
    renderer = Renderer(req, geometry, seed_noise, babble)
    pad = int(round(req.pad_s * FS))
    timings = {"setup": time.perf_counter() - t0}
    rows: list[dict[str, Any]] = []
    segments: list[str] = []
    texts: list[str] = []
    spk_lines: list[str] = []
    position = 0
    speech_samples = 0
    with create_take(req.output, req.overwrite) as take:
        with audio_writer(take / AUDIO_FILE, FS, geometry.n_mics, "PCM_16") as handle:
            for i, item in enumerate(items):
                pose = poses[pose_order[i]]
                noisy = not bool(clean[i])
                block, start = renderer.render(item.audio, pose, noisy, float(snrs[i]), int(n_noise[i]),
                                               float(speeds[i]), rng_mix, pad)
                peak = float(np.max(np.abs(block)))
                if peak >= 1.0:
                    block *= 0.99 / peak
                    LOG.warning("%s: scaled by %.2f to avoid clipping", item.utt, 0.99 / peak)
                handle.write(block.T)
                a = position + start
                segments.append(f"{item.utt} train {a / FS:.3f} {(a + len(item.audio)) / FS:.3f}\n")
                texts.append(f"{item.utt} {item.words}\n")
                spk_lines.append(f"{item.utt} {item.speaker}\n")
                rows.append({"utt": item.utt, "sentence": item.sentence, "speaker": item.speaker,
                             "aoi_deg": pose.aoi_deg, "distance_m": pose.distance_m, "noisy": noisy,
                             "snr_db": round(float(snrs[i]), 3) if noisy else None,
                             "noise_sources": int(n_noise[i]) if noisy else 0,
                             "robot_speed_m_s": round(float(speeds[i]), 4) if noisy else None})
                position += block.shape[1]
                speech_samples += len(item.audio)
                if progress:
                    progress(i + 1, n)
        timings["render"] = time.perf_counter() - t0 - timings["setup"]
        write_text(take / "refs/text", "".join(texts))
        write_text(take / "refs/segments", "".join(segments))
        write_text(take / "refs/utt2spk", "".join(spk_lines))
        doc = _scene_doc(req, split, renderer.absorption, rows)
        write_text(take / SCENE_FILE, json.dumps(doc, indent=1) + "\n")
        streams = {
            "audio": AudioStream(file=file_ref(take, AUDIO_FILE), sample_rate_hz=FS, channels=geometry.n_mics,
                                 samples=position, sample_format="PCM_16", start_ns=START_NS,
                                 channel_names=geometry.channel_names, made_by="simulate"),
            "references": ReferencesStream(text=file_ref(take, "refs/text"), utterances=len(rows),
                                           segments=file_ref(take, "refs/segments"),
                                           utt2spk=file_ref(take, "refs/utt2spk"), made_by="simulate"),
            "truth": TruthStream(scene=file_ref(take, SCENE_FILE), made_by="simulate"),
        }
        source = Source(kind="simulation", stamps="none",
                        notes=f"vbeam simulate --train: {len(rows)} utterances in {len(poses)} static poses, "
                              f"seed {req.seed}")
        manifest = new_manifest(geometry, source, START_NS).with_streams(**streams)
        manifest = manifest.with_provenance(provenance("simulate", {"train": True, "utterances": n,
                                                                    "seed": req.seed}))
        write_manifest(take, manifest)
    timings["total"] = time.perf_counter() - t0
    return TrainResult(Path(req.output), len(rows), int(n_clean), position / FS, speech_samples / FS, timings)


def _scene_doc(req: TrainRequest, split: str, absorption: float, rows: list[dict[str, Any]]) -> dict[str, Any]:
    scene = req.scene
    return {
        "schema": TRAIN_SCENE_SCHEMA, "version": "1.0", "vbeam_version": __version__, "seed": req.seed,
        "speech": req.speech_dir or "flite", "sentence_split": split,
        "sentence_pool_sha256": None if req.speech_dir else sentences_sha256(),
        "voices": list(req.voices) if not req.speech_dir else None,
        "room_m": list(scene.room_m), "rt60_s": scene.rt60_s, "energy_absorption": absorption,
        "speech_loudspeaker_xyz_m": list(scene.target_xyz),
        "noise_loudspeakers_xyz_m": [list(scene.noise1_m), list(scene.noise2_m)],
        "angles_deg": list(req.angles_deg), "distances_m": list(req.distances_m),
        "pose": "array distance_m in front of the speech loudspeaker (toward -y), MRA azimuth 90 deg - AOI",
        "clean_share": req.clean_share, "snr_range_db": list(req.snr_db),
        "snr_definition": "speech image vs summed noise-loudspeaker images, power at the reference microphone "
                          "over the speech; robot noise excluded (at its own level)",
        "speech_level_dbfs": scene.speech_level_dbfs, "robot_fan_dbfs": scene.robot_fan_dbfs,
        "robot_motion_dbfs": scene.robot_motion_dbfs, "pad_s": req.pad_s, "sample_rate_hz": FS,
        "utterances": rows,
    }

