"""Run one simulated recording: scene -> (servo loop, camera, acoustics) -> ROS bag + ground truth.

Two passes, both streaming (memory does not grow with the recording):

1. In simulated time, superblock by superblock (16384 samples): advance the
   base (open-loop trapezoid) and the head (fixed, or the visual servo fed
   with the decoded JPEG of every rendered frame), render and encode the
   frames, and render the array signals: speech image, noise-loudspeaker
   image and robot noise, spilled to a temporary float32 file beside the
   output together with the JPEG bytes.
2. The noise gain that gives the requested SNR is now known exactly; mix,
   quantise to S16LE and write every topic in time order, plus ``clean.wav``
   (and the early and direct-path speech images, ``clean_early.wav`` and ``clean_direct.wav``).

SNR (dB) = 10 log10 of (speech image power at the reference microphone) over
(summed noise-loudspeaker image power at the reference microphone), both over
the speech-active samples (the union of the ``segments`` intervals).  Robot
noise is not part of it (it is always on at its own documented level).

Clocks: ROS time of audio sample 0 = ``START_NS``; the stamp of each
``/kinect/audio`` chunk is the ROS time of its first sample; images are
stamped (header and bag time) at their capture instant ``k / fps``.
"""

from __future__ import annotations

import heapq
import json
import logging
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vbcli import __version__
from vbcli.audio import audio_writer
from vbcli.bag.types import (
    AUDIO_DATA,
    AUDIO_INFO,
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    JOINT_STATE,
    TF_MESSAGE,
)
from vbcli.bag.writer import BagWriter
from vbcli.errors import SimulationError, UsageError
from vbcli.fsio import atomic_dir, check_writable, write_text
from vbcli.geometry import KINECT, KINECT_RGB, ArrayGeometry
from vbcli.sim.acoustics import (
    MovingSourceAcoustics,
    SourceAcoustics,
    StreamingFIR,
    TimeVaryingEarly,
    anchor_weights,
    build_rirs,
    calibrated_absorption,
    image_sources,
    sabine,
)
from vbcli.sim.camera import CameraRenderer
from vbcli.sim.noise import RestaurantNoise, RobotNoise
from vbcli.sim.scene import CONDITIONS, Scene, aoi_of, array_pose, mic_positions
from vbcli.sim.speech import (
    SENTENCES_FILE,
    Utterance,
    check_split,
    flite_say,
    iter_corpus_utterances,
    iter_flite_utterances,
    sentences,
    sentences_sha256,
)
from vbcli.take import TABLES, TRUTH_FILES, from_dict, truth_dir_for, write_table
from vbcli.vision.servo import Detector, HeadServo, ServoParams

LOG = logging.getLogger("vbcli.sim")

#: An images directory (``vbeam simulate --images DIR``): what pass 1 renders, mixed by ``mix_images``.
IMAGES_FILES = {"state": "images.json", "audio": "audio.f32", "frames": "frames.jpg", "trajectory": "trajectory.npy"}
IMAGES_SCHEMA, IMAGES_VERSION = "vbeam.sim-images", "1.0"

FS = 16000
CHUNK = 1024  # frames per /kinect/audio message
BLOCK = 512  # samples between RIR updates (32 ms; <= 1.44 cm of motion at 0.45 m/s)
SUPER = 16384  # samples per processing superblock
STEP = 32  # samples per control/dynamics step (2 ms)
START_NS = 1_700_000_000_000_000_000
STATE_HZ = 50  # /joint_states, /tf and truth tables
TOPIC_AUDIO = "/kinect/audio"
TOPIC_AUDIO_INFO = "/kinect/audio_info"
TOPIC_IMAGE = "/head_mount_kinect/rgb/image_raw/compressed"
TOPIC_CAMINFO = "/head_mount_kinect/rgb/camera_info"
CAMERA_FRAME = "head_mount_kinect_rgb_optical_frame"
BASE_JOINTS = ("fl_caster_rotation_joint", "fr_caster_rotation_joint", "bl_caster_rotation_joint",
               "br_caster_rotation_joint")


@dataclass(frozen=True)
class AcousticParams:
    early_s: float = 0.05
    grid_x_m: float = 0.01
    grid_pan_deg: float = 0.5
    anchors: int = 3
    late_s: float | None = None  # default RT60 + 50 ms (the tail is then 66 dB down)
    calibrate_rt60: bool = True  # absorption such that the ISM's T30 is the RT60 (else inverse Sabine's)


@dataclass(frozen=True)
class SimRequest:
    condition: str
    utterances: int
    seed: int
    output: Path
    fmt: str = "ros1"
    overwrite: bool = False
    scene: Scene = field(default_factory=Scene)
    speech_dir: str | None = None
    split: str | None = None  # the pool's sentences to read (vbcli.sim.speech.SPLITS); None: test
    acoustics: AcousticParams = field(default_factory=AcousticParams)
    servo: ServoParams = field(default_factory=ServoParams)
    static_array: bool = False  # tests: the base stays at P2 (head fixed)
    static_dx_m: float = 0.0


@dataclass
class SimResult:
    bag: Path
    truth_dir: Path
    duration_s: float
    utterances: int
    frames: int
    mean_abs_aoi_deg: float
    mean_abs_aoi_speech_deg: float
    head_fixed_mean_abs_aoi_deg: float
    snr_db: float
    noise_gain: float
    clipped_samples: int
    rir_cache_hits: int
    rir_cache_misses: int
    detections: int = 0
    span_m: float = 0.0
    absorption: float = 0.0
    timings_s: dict[str, float] = field(default_factory=dict)


class SpeechTrack:
    """The speech loudspeaker's signal: utterances placed on the timeline (stateless)."""

    def __init__(self, placed: list[tuple[int, np.ndarray]], gain: float) -> None:
        self.placed = placed
        self.gain = gain

    def render(self, start: int, n: int) -> np.ndarray:
        out = np.zeros(n)
        end = start + n
        for at, audio in self.placed:
            stop = at + len(audio)
            if stop <= start or at >= end:
                continue
            a, b = max(start, at), min(end, stop)
            out[a - start:b - start] = audio[a - at:b - at] * self.gain
        return out


def _split(req: SimRequest) -> str | None:
    """The pool split ``req`` reads (None: its own corpus, ``--speech DIR``)."""
    if req.speech_dir:
        if req.split is not None:
            raise UsageError(f"a sentence split ({req.split}) chooses among vbeam's own sentences, but the "
                             f"speech comes from {req.speech_dir}", hint="give either the split or --speech DIR")
        return None
    return check_split(req.split or "test")


def _utterances(req: SimRequest, rng: np.random.Generator) -> Iterator[Utterance]:
    split = _split(req)
    if split is None:
        return iter_corpus_utterances(str(req.speech_dir), req.utterances, rng)
    return iter_flite_utterances(req.utterances, rng, split=split)


def _babble_voices(req: SimRequest, rng: np.random.Generator, speech: list[Utterance]
                   ) -> tuple[list[np.ndarray], list[str]]:
    """The babble's voices, and the pool sentences they read (of the speech's split; none with --speech)."""
    split = _split(req)
    if split is None:
        return [np.asarray(u.audio, float) for u in speech[:24]], []
    pool = sentences(split)
    picks = rng.choice(len(pool), 12, replace=False)
    voices = ("slt", "rms", "awb", "kal16")
    return ([flite_say(pool[int(i)].text, voices[int(rng.integers(len(voices)))]) for i in picks],
            [pool[int(i)].id for i in picks])


def _load_detector(name: str = "sign") -> Detector:
    try:
        from vbcli.vision.detectors import DETECTORS  # the detector of `vbeam track`
    except ImportError as exc:
        raise SimulationError(
            "the VbST conditions need the target detector of `vbeam track` (vbcli.vision.detectors), "
            "which is not part of this build",
            hint="use an NST condition, or a vbeam that includes `vbeam track`",
        ) from exc
    factory = DETECTORS.get(name)
    if factory is None:
        raise SimulationError(f"the servo needs a {name!r} detector, but `vbeam track` has only {sorted(DETECTORS)}",
                              hint="use --target sign with the VbST conditions")
    return factory()  # type: ignore[no-any-return]


def simulate(req: SimRequest, progress: Callable[[int, int], None] | None = None,
             detector: Detector | None = None, geometry: ArrayGeometry = KINECT) -> SimResult:
    """Simulate ``req`` and write its bag and truth folder; see the module docstring."""
    bag_path = Path(req.output)
    check_writable(bag_path, req.overwrite)
    check_writable(truth_dir_for(bag_path), req.overwrite)
    bag_path.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{bag_path.name}.sim-", dir=bag_path.parent))
    try:
        _render(req, progress, detector, geometry, work)
        return mix_images(work, req.scene.snr_db, bag_path, req.fmt, req.overwrite)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def render_images(req: SimRequest, images: str | os.PathLike[str], progress: Callable[[int, int], None] | None = None,
                  detector: Detector | None = None, geometry: ArrayGeometry = KINECT) -> Path:
    """Pass 1 of ``req`` into the directory ``images``: the per-channel speech, noise-loudspeaker and robot
    images (float32), the early and direct speech images, the JPEG frames, the trajectory and the state
    (``IMAGES_FILES``), from which ``mix_images`` makes the bag at any SNR (``req.scene.snr_db`` unused)."""
    with atomic_dir(images, req.overwrite) as tmp:
        _render(req, progress, detector, geometry, tmp)
    return Path(images)


def _render(req: SimRequest, progress: Callable[[int, int], None] | None, detector: Detector | None,
            geometry: ArrayGeometry, work: Path) -> None:
    """Pass 1 into ``work`` (module docstring)."""
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    if req.condition not in CONDITIONS:
        raise SimulationError(f"unknown condition {req.condition!r}", hint=f"use one of {sorted(CONDITIONS)}")
    scene = CONDITIONS[req.condition].apply(req.scene)
    split = _split(req)
    if req.static_array:
        scene = replace(scene, head_servo=False)
    servo: HeadServo | None = None
    if scene.head_servo:
        servo = HeadServo(detector if detector is not None else _load_detector(scene.target_marker), req.servo,
                          KINECT_RGB)

    seeds = np.random.SeedSequence(req.seed).spawn(6)
    rng_speech, rng_noise, rng_robot, rng_cam, rng_babble, _ = (np.random.default_rng(s) for s in seeds)
    # the speech material goes to a file beside the output, read back by memory map
    lengths: list[int] = []
    labels: list[tuple[str, str, str | None]] = []
    with open(work / "speech.f32", "wb") as handle:
        for u in _utterances(req, rng_speech):
            handle.write(u.audio.astype(np.float32).tobytes())
            labels.append((u.speaker, u.text, u.sentence))
            lengths.append(len(u.audio))
    store = np.memmap(work / "speech.f32", np.float32, "r")
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(int)
    speech = [Utterance(spk, text, store[offsets[i]:offsets[i + 1]], sid)
              for i, (spk, text, sid) in enumerate(labels)]
    timings["speech_synthesis"] = time.perf_counter() - t_start

    # ---- timeline
    placed: list[tuple[int, np.ndarray]] = []
    at = int(round(scene.lead_in_s * FS))
    for u in speech:
        placed.append((at, u.audio))
        at += len(u.audio) + int(round(scene.pause_s * FS))
    end = placed[-1][0] + len(placed[-1][1]) + int(round(scene.tail_s * FS))
    n_total = int(math.ceil(end / CHUNK) * CHUNK)
    n_super = int(math.ceil(n_total / SUPER))

    # ---- acoustics
    t0 = time.perf_counter()
    span = 0.0 if req.static_array else scene.span_m
    mics_local = geometry.positions
    ref = geometry.reference
    anchor_dx = np.array([req.static_dx_m]) if req.static_array or req.acoustics.anchors == 1 else \
        np.linspace(-span / 2, span / 2, req.acoustics.anchors)
    anchor_mics = [mic_positions(scene, mics_local, float(dx), 0.0) for dx in anchor_dx]
    sources_xyz = [scene.target_xyz] + scene.noise_positions()
    p2_mics = mic_positions(scene, mics_local, 0.0, 0.0)
    rx, ry, rz = (float(v) for v in p2_mics[ref])
    absorption = calibrated_absorption(scene.room_m, scene.rt60_s, scene.target_xyz, (rx, ry, rz), FS) \
        if req.acoustics.calibrate_rt60 else sabine(scene.rt60_s, scene.room_m)[0]
    late_s = req.acoustics.late_s if req.acoustics.late_s is not None else scene.rt60_s + 0.05
    # the speech source's early part ends early_s after its direct sound reaches ch1 at P2: its ch1 output
    # is the early speech image (clean_early.wav); the other sources split at early_s after emission.
    # The speech's early responses carry one row more: its direct path alone to ch1 (clean_direct.wav).
    direct_s = float(np.linalg.norm(p2_mics[ref] - np.asarray(scene.target_xyz))) / 343.0
    acoustics = [SourceAcoustics(scene.room_m, scene.rt60_s, xyz, anchor_mics, FS, BLOCK,
                                 req.acoustics.early_s + (direct_s if k == 0 else 0.0), late_s, absorption=absorption,
                                 direct_mic=ref if k == 0 else None)
                 for k, xyz in enumerate(sources_xyz)]
    late = [[StreamingFIR(a.late[k], SUPER) for k in range(len(anchor_dx))] for a in acoustics]
    centre_p2, _ = array_pose(scene, 0.0, 0.0)
    rx, ry, rz = (float(v) for v in np.asarray(centre_p2) + np.asarray(scene.robot_noise_offset_m))
    robot_xyz = (rx, ry, rz)
    robot_rir = build_rirs(image_sources(scene.room_m, scene.rt60_s, robot_xyz, fs=FS, absorption=absorption), p2_mics, FS,
                           acoustics[0].late_len)
    robot_ac = MovingSourceAcoustics(scene.room_m, absorption, robot_rir, FS, BLOCK, req.acoustics.early_s)
    acoustics.append(robot_ac)
    late.append([StreamingFIR(robot_ac.late[0], SUPER)])
    tvs = [TimeVaryingEarly(len(mics_local), a.early_len, BLOCK, a.nfft) for a in acoustics]
    robot_offset = np.asarray(robot_xyz)  # the robot body at P2; + (base offset, 0, 0) along the path
    h_speech = acoustics[0].early_rirs(p2_mics)[ref, : acoustics[0].split]
    speech_ref_energy = float(np.sum(h_speech**2) + np.sum(acoustics[0].late[len(anchor_dx) // 2][ref] ** 2))
    speech_gain = 10 ** (scene.speech_level_dbfs / 20) / math.sqrt(speech_ref_energy)
    track = SpeechTrack(placed, speech_gain)
    duration_s = n_total / FS
    voices, babble_ids = _babble_voices(req, rng_babble, speech)
    noises = [RestaurantNoise(np.random.default_rng(s), voices, duration_s + 2)
              for s in np.random.SeedSequence([req.seed, 7]).spawn(len(sources_xyz) - 1)]
    robot = RobotNoise(rng_robot, scene.motion.vmax_m_s, req.servo.vmax_rad_s)
    robot.fan_gain, robot.motion_gain = _robot_gains(scene, robot_rir[ref], robot)
    robot_feed = RobotFeed(robot, robot_ac.early_len)
    timings["acoustics_setup"] = time.perf_counter() - t0

    # segments: when each utterance's direct sound reaches the reference microphone
    segments: list[tuple[str, str, str, float, float]] = []
    intervals = []
    for i, ((start, audio), u) in enumerate(zip(placed, speech, strict=True)):
        dx0 = float(req.static_dx_m if req.static_array else scene.motion.offset(np.array([start / FS]), span)[0][0])
        delay = float(np.linalg.norm(mic_positions(scene, mics_local, dx0, 0.0)[ref] - np.asarray(scene.target_xyz))) / 343.0
        a = start + int(round(delay * FS))
        b = a + len(audio)
        intervals.append((a, b))
        utt = f"{u.speaker}-{req.condition.replace('-', '')}-{i + 1:04d}"
        segments.append((utt, u.speaker, u.text, a / FS, b / FS))

    renderer = CameraRenderer(scene, KINECT_RGB, jpeg_quality=scene.jpeg_quality)
    frame_period = 1.0 / scene.fps
    n_frames = int(math.floor((n_total / FS - 1e-9) / frame_period)) + 1

    spill_path = work / IMAGES_FILES["audio"]
    jpeg_path = work / IMAGES_FILES["frames"]
    traj = np.zeros(((n_super * SUPER + BLOCK) // STEP + 2, 4))  # per 2 ms step: dx, v, pan, pan_rate
    frame_offsets: list[tuple[int, int]] = []
    p_s = 0.0
    p_n = 0.0
    t_cam = 0.0
    t_audio = 0.0
    carry = [np.zeros((len(mics_local) + (k == 0), BLOCK)) for k in range(len(acoustics))]  # incl. the robot
    pan, rate = 0.0, 0.0
    next_frame = 0
    steps_done = 0
    with open(spill_path, "wb") as spill, open(jpeg_path, "wb") as jpegs:
        for sb in range(n_super):
            s = sb * SUPER
            last_step = (s + SUPER + BLOCK) // STEP  # one block ahead: the robot noise is rendered in order
            while steps_done <= last_step:
                t = steps_done * STEP / FS
                if req.static_array:
                    dx, v = req.static_dx_m, 0.0
                else:
                    xs, vs = scene.motion.offset(np.array([t]), span)
                    dx, v = float(xs[0]), float(vs[0])
                while next_frame < n_frames and next_frame * frame_period <= t + 0.5 * STEP / FS:
                    tc = time.perf_counter()
                    centre, yaw = array_pose(scene, dx, pan)
                    omega = abs(rate) + abs(v) / scene.target_distance_m
                    img = renderer.render(centre, float(yaw), omega, next_frame, rng_cam)
                    data = renderer.encode(img)
                    frame_offsets.append((jpegs.tell(), len(data)))
                    jpegs.write(data)
                    if servo is not None:
                        seen = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                        if seen is None:  # pragma: no cover
                            raise SimulationError(f"frame {next_frame}: JPEG did not decode")
                        servo.on_frame(next_frame * frame_period, seen)
                    next_frame += 1
                    t_cam += time.perf_counter() - tc
                traj[steps_done] = (dx, v, pan, rate)
                if servo is not None:
                    st = servo.step(t, STEP / FS)
                    pan, rate = st.pan_rad, st.rate_rad_s
                steps_done += 1
            ta = time.perf_counter()
            out = _render_audio(s, traj[:steps_done], scene, mics_local, acoustics, tvs, late, carry, anchor_dx,
                                track, noises, robot_feed, robot_offset, req.acoustics, ref)
            speech_img, noise_img, robot_img, early_img, direct_img = out
            mask = _active_mask(s, SUPER, intervals)
            p_s += float(np.sum(speech_img[ref, mask] ** 2))
            p_n += float(np.sum(noise_img[ref, mask] ** 2))
            block = np.concatenate([speech_img, noise_img, robot_img, early_img[None], direct_img[None]])
            block = block.astype(np.float32)
            spill.write(np.ascontiguousarray(block.T).tobytes())
            t_audio += time.perf_counter() - ta
            if progress:
                progress(min(s + SUPER, n_total), n_total)
    timings["camera_and_servo"] = t_cam
    timings["audio_render"] = t_audio
    # exact levels: active speech at the reference mic at speech_level_dbfs (the noise's gain, set by the
    # SNR, is the mix's: mix_images)
    n_active = sum(min(b, n_total) - a for a, b in intervals)
    speech_gain2 = 10 ** (scene.speech_level_dbfs / 20) / math.sqrt(p_s / max(n_active, 1)) if p_s > 0 else 1.0
    timings["render_total"] = time.perf_counter() - t_start
    state = {
        "schema": IMAGES_SCHEMA, "version": IMAGES_VERSION, "vbeam_version": __version__,
        "request": {"condition": req.condition, "seed": req.seed, "utterances": req.utterances,
                    "speech_dir": req.speech_dir, "acoustics": asdict(req.acoustics), "servo": asdict(req.servo)},
        "scene": asdict(scene), "split": split, "n_channels": len(mics_local), "reference": ref,
        "n_total": n_total, "frame_offsets": frame_offsets, "segments": segments, "intervals": intervals,
        "sentence_ids": [u.sentence for u in speech], "babble": babble_ids,
        "speech_power": p_s * speech_gain2**2, "noise_power": p_n, "speech_gain": speech_gain2, "span_m": span,
        "absorption": absorption, "rir_cache_hits": sum(a.hits for a in acoustics),
        "rir_cache_misses": sum(a.misses for a in acoustics), "detections": servo.state.detections if servo else 0,
        "timings_s": timings,
    }
    np.save(work / IMAGES_FILES["trajectory"], traj[:steps_done])
    write_text(work / IMAGES_FILES["state"], json.dumps(state, indent=1) + "\n", overwrite=True)
    (work / "speech.f32").unlink()  # the utterances, now in the images


def mix_images(images: str | os.PathLike[str], snr_db: float, output: str | os.PathLike[str], fmt: str = "ros1",
               overwrite: bool = False) -> SimResult:
    """Pass 2: the bag and truth folder of the images in ``images`` (``render_images``) at ``snr_db``.

    The mix is linear: the speech image at its level, the noise-loudspeaker image scaled to ``snr_db``
    below it over the speech, the robot noise at its own level; the same bytes as ``simulate`` at that
    SNR from the same request.
    """
    t_start = time.perf_counter()
    state, traj_arr = read_images(Path(images))
    bag_path = Path(output)
    truth = truth_dir_for(bag_path)
    check_writable(bag_path, overwrite)
    check_writable(truth, overwrite)
    bag_path.parent.mkdir(parents=True, exist_ok=True)
    request = state["request"]
    scene = replace(from_dict(Scene, state["scene"]), snr_db=snr_db)
    p_s, p_n = float(state["speech_power"]), float(state["noise_power"])
    noise_gain = images_noise_gain(state, scene.snr_db)
    n_total, n_ch, ref = int(state["n_total"]), int(state["n_channels"]), int(state["reference"])
    intervals = [(int(a), int(b)) for a, b in state["intervals"]]
    segments = [(str(u), str(spk), str(text), float(a), float(b)) for u, spk, text, a, b in state["segments"]]
    frame_offsets = [(int(o), int(n)) for o, n in state["frame_offsets"]]
    timings = dict(state["timings_s"])

    # ---- truth tables at STATE_HZ
    renderer = CameraRenderer(scene, KINECT_RGB, jpeg_quality=scene.jpeg_quality)
    states, truth_aoi_cols, positions_cols = _truth_tables(scene, renderer, traj_arr, n_total)
    n_state = len(states[0])
    aoi = truth_aoi_cols["aoi_deg"]
    fixed_aoi = truth_aoi_cols["head_fixed_aoi_deg"]
    t_state = np.arange(n_state) / STATE_HZ
    speech_rows = np.zeros(n_state, bool)
    for a, b in intervals:
        speech_rows |= (t_state * FS >= a) & (t_state * FS < b)
    mean_aoi = float(np.mean(np.abs(aoi)))
    mean_aoi_speech = float(np.mean(np.abs(aoi[speech_rows]))) if np.any(speech_rows) else float("nan")

    # ---- pass 2: the bag
    with atomic_dir(truth, overwrite) as tdir, BagWriter(bag_path, fmt, overwrite) as bag:
        with open(Path(images) / IMAGES_FILES["audio"], "rb") as spill, \
                open(Path(images) / IMAGES_FILES["frames"], "rb") as jpegs, \
                audio_writer(tdir / TRUTH_FILES["clean"], FS, 1, "PCM_24") as clean, \
                audio_writer(tdir / TRUTH_FILES["clean_early"], FS, 1, "PCM_24") as clean_early, \
                audio_writer(tdir / TRUTH_FILES["clean_direct"], FS, 1, "PCM_24") as clean_direct:
            clipped = _write_bag(bag, spill, jpegs, (clean, clean_early, clean_direct), frame_offsets, n_total,
                                 scene.fps, states, (float(state["speech_gain"]), noise_gain), n_ch, ref)
        _write_refs(tdir, segments)
        write_table(tdir / TRUTH_FILES["aoi"], TABLES["truth_aoi"], truth_aoi_cols, overwrite=True)
        write_table(tdir / TRUTH_FILES["positions"], TABLES["positions"], positions_cols, overwrite=True)
        snr_check = 10 * math.log10(p_s / (noise_gain**2 * p_n)) if p_n > 0 and noise_gain > 0 else float("inf")
        timings["bag_write"] = time.perf_counter() - t_start
        timings["total"] = timings["render_total"] + timings["bag_write"]
        result = SimResult(
            bag=bag_path, truth_dir=truth, duration_s=n_total / FS, utterances=len(segments),
            frames=len(frame_offsets), mean_abs_aoi_deg=mean_aoi, mean_abs_aoi_speech_deg=mean_aoi_speech,
            head_fixed_mean_abs_aoi_deg=float(np.mean(np.abs(fixed_aoi))), snr_db=snr_check,
            noise_gain=noise_gain, clipped_samples=clipped, rir_cache_hits=int(state["rir_cache_hits"]),
            rir_cache_misses=int(state["rir_cache_misses"]), detections=int(state["detections"]),
            span_m=float(state["span_m"]), absorption=float(state["absorption"]), timings_s=timings,
        )
        material = _material_json(state["split"], segments, state["sentence_ids"], state["babble"])
        write_text(tdir / TRUTH_FILES["scene"],
                   json.dumps(_scene_json(request, scene, result, material), indent=2) + "\n", overwrite=True)
    if clipped:
        LOG.warning("%d audio samples clipped at full scale", clipped)
    return result


def images_noise_gain(state: dict[str, Any], snr_db: float) -> float:
    """The gain of the noise-loudspeaker image that puts it ``snr_db`` below the speech (their powers
    at ch1 over the speech, from the images' state ``state``); 0 without noise."""
    p_s, p_n = float(state["speech_power"]), float(state["noise_power"])
    return math.sqrt(p_s / (p_n * 10 ** (snr_db / 10))) if p_n > 0 else 0.0


def read_images(images: Path) -> tuple[dict[str, Any], np.ndarray]:
    """The state and trajectory of an images directory, checked."""
    made = "make it with: vbeam simulate --condition COND --utterances N --seed S --images DIR"
    if not images.is_dir():
        raise UsageError(f"--mix-from {images}: not a directory", hint=made)
    missing = [name for name in IMAGES_FILES.values() if not (images / name).is_file()]
    if missing:
        raise SimulationError(f"{images}: not a vbeam images directory (no {', '.join(missing)})", hint=made)
    try:
        state = json.loads((images / IMAGES_FILES["state"]).read_text())
        traj = np.load(images / IMAGES_FILES["trajectory"], allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise SimulationError(f"{images}: cannot read its state: {exc}", hint=made) from exc
    if not isinstance(state, dict) or state.get("schema") != IMAGES_SCHEMA:
        raise SimulationError(f"{images / IMAGES_FILES['state']}: not a vbeam images state "
                              f"(schema {IMAGES_SCHEMA!r} expected)", hint=made)
    if str(state.get("version", "")).split(".")[0] != IMAGES_VERSION.split(".")[0]:
        raise SimulationError(f"{images}: images version {state.get('version')} is not {IMAGES_VERSION}", hint=made)
    width = 3 * int(state["n_channels"]) + 2
    size = (images / IMAGES_FILES["audio"]).stat().st_size
    rows = int(math.ceil(int(state["n_total"]) / SUPER)) * SUPER  # written superblock by superblock
    if size != rows * width * 4:
        raise SimulationError(f"{images / IMAGES_FILES['audio']}: {size} bytes, expected {rows * width * 4} "
                              f"({rows} samples x {width} float32 columns): truncated or from another run", hint=made)
    return state, traj


def _robot_gains(scene: Scene, rir_ref: np.ndarray, robot: RobotNoise) -> tuple[float, float]:
    """Gains that put this robot's fans and (at vmax) motion noise at their dBFS levels at the
    reference mic, measured on copies of its own material through its response."""
    if not scene.robot_noise:
        return 0.0, 0.0
    import copy

    from scipy.signal import fftconvolve

    n = 8 * FS  # one loop of the fan and rumble material
    probe = copy.deepcopy(robot)
    probe.fan_gain, probe.motion_gain = 1.0, 0.0
    fan = fftconvolve(probe.render(np.zeros(n + len(rir_ref)), np.zeros(n + len(rir_ref))), rir_ref)[len(rir_ref):n]
    probe = copy.deepcopy(robot)
    probe.fan_gain, probe.motion_gain = 0.0, 1.0
    speed = np.full(n + len(rir_ref), scene.motion.vmax_m_s)
    motion = fftconvolve(probe.render(speed, np.zeros_like(speed)), rir_ref)[len(rir_ref):n]
    fan_gain = 10 ** (scene.robot_fan_dbfs / 20) / math.sqrt(float(np.mean(fan**2)))
    # the fans stay on while moving: the motion part makes up the rest of the level at vmax
    target = 10 ** (scene.robot_motion_dbfs / 10) - 10 ** (scene.robot_fan_dbfs / 10)
    motion_gain = math.sqrt(max(target, 0.0) / float(np.mean(motion**2)))
    return fan_gain, motion_gain


def _truth_tables(scene: Scene, renderer: CameraRenderer, traj: np.ndarray, n_total: int
                  ) -> tuple[tuple[np.ndarray, ...], dict[str, Any], dict[str, Any]]:
    """Robot states (dx, v, pan, pan rate) at STATE_HZ and the truth_aoi / positions columns."""
    n_state = int(math.floor((n_total / FS) * STATE_HZ)) + 1
    t_state = np.arange(n_state) / STATE_HZ
    idx = np.minimum(np.round(t_state * FS / STEP).astype(int), len(traj) - 1)
    st_dx, st_v, st_pan, st_rate = (traj[idx, k] for k in range(4))
    aoi = aoi_of(scene, scene.target_xyz, st_dx, st_pan)
    fixed_aoi = aoi_of(scene, scene.target_xyz, st_dx, np.zeros_like(st_pan))
    centres, yaws = array_pose(scene, st_dx, st_pan)
    in_view = np.array([renderer.in_view(c, float(y)) for c, y in zip(centres, yaws, strict=True)], int)
    stamp_ns = START_NS + np.round(t_state * 1e9).astype(np.int64)
    truth_aoi_cols: dict[str, Any] = {
        "stamp_ns": stamp_ns, "aoi_deg": aoi, "head_pan_rad": st_pan, "in_view": in_view,
        "head_fixed_aoi_deg": fixed_aoi, "head_pan_rate_rad": st_rate,
    }
    for k, pos in enumerate(scene.noise_positions()):
        truth_aoi_cols[f"noise{k + 1}_aoi_deg"] = aoi_of(scene, pos, st_dx, st_pan)
    positions_cols: dict[str, Any] = {
        "stamp_ns": stamp_ns, "array_x_m": centres[:, 0], "array_y_m": centres[:, 1],
        "array_z_m": centres[:, 2], "array_yaw_rad": yaws,
        "base_x_m": scene.p2_x_m + st_dx, "base_y_m": np.full(n_state, scene.path_y_m),
    }
    named = [("target", scene.target_xyz)] + [(f"noise{k + 1}", p) for k, p in enumerate(scene.noise_positions())]
    for name, xyz in named:
        for axis, val in zip("xyz", xyz, strict=True):
            positions_cols[f"{name}_{axis}_m"] = np.full(n_state, float(val))
    return (st_dx, st_v, st_pan, st_rate), truth_aoi_cols, positions_cols


def _write_bag(bag: BagWriter, spill: Any, jpegs: Any, cleans: tuple[Any, Any, Any], frame_offsets: list[tuple[int, int]],
               n_total: int, fps: float, states: tuple[np.ndarray, ...], gains: tuple[float, float],
               n_ch: int, ref: int) -> int:
    """Pass 2: every topic in time order from the spills (``cleans``: the clean.wav, clean_early.wav and
    clean_direct.wav writers); returns the number of clipped samples."""
    m = bag.msgs
    width = 3 * n_ch + 2  # spill columns: speech, noise, robot images (n_ch each), early and direct images at ref
    speech_gain2, noise_gain = gains
    st_dx, _, st_pan, st_rate = states
    clipped = 0
    for stamp, kind, k in _events(n_total, len(frame_offsets), fps, len(st_dx)):
        if kind == 0:
            raw = np.frombuffer(spill.read(CHUNK * width * 4), np.float32)
            raw = raw.reshape(CHUNK, width).astype(np.float64)
            mix = speech_gain2 * raw[:, :n_ch] + noise_gain * raw[:, n_ch:2 * n_ch] + raw[:, 2 * n_ch:3 * n_ch]
            q = np.round(mix * 32768.0)
            clipped += int(np.count_nonzero((q > 32767) | (q < -32768)))
            pcm = np.clip(q, -32768, 32767).astype("<i2")
            bag.write(TOPIC_AUDIO, AUDIO_DATA, stamp, m.audio_data(pcm.tobytes()))
            cleans[0].write(speech_gain2 * raw[:, ref])
            cleans[1].write(speech_gain2 * raw[:, 3 * n_ch])
            cleans[2].write(speech_gain2 * raw[:, 3 * n_ch + 1])
        elif kind == 1:
            bag.write(TOPIC_AUDIO_INFO, AUDIO_INFO, stamp, m.audio_info(n_ch, FS, "S16LE", "wave", FS * 16 * n_ch))
        elif kind == 2:
            off, size = frame_offsets[k]
            jpegs.seek(off)
            data = jpegs.read(size)
            bag.write(TOPIC_IMAGE, COMPRESSED_IMAGE, stamp, m.compressed_image(stamp, CAMERA_FRAME, data))
            bag.write(TOPIC_CAMINFO, CAMERA_INFO, stamp, m.camera_info(
                stamp, CAMERA_FRAME, KINECT_RGB.width, KINECT_RGB.height, KINECT_RGB.fx, KINECT_RGB.fy,
                KINECT_RGB.cx, KINECT_RGB.cy))
        else:
            dx, pn, pr = float(st_dx[k]), float(st_pan[k]), float(st_rate[k])
            names = ["head_pan_joint", "head_tilt_joint", *BASE_JOINTS]
            bag.write("/joint_states", JOINT_STATE, stamp, m.joint_state(
                stamp, names, [pn, 0.0] + [-math.pi / 2] * 4, [pr, 0.0] + [0.0] * 4))
            # odom -> base_link: odom at P1's start pose; the base drives sideways (+x room = -y base)
            bag.write("/tf", TF_MESSAGE, stamp, m.tf(stamp, "odom", "base_link", 0.0,
                                                     -(dx - float(st_dx[0])), 0.0, 0.0))
    return clipped


def _active_mask(start: int, n: int, intervals: list[tuple[int, int]]) -> np.ndarray:
    mask = np.zeros(n, bool)
    for a, b in intervals:
        lo, hi = max(a, start), min(b, start + n)
        if hi > lo:
            mask[lo - start:hi - start] = True
    return mask


class RobotFeed:
    """The robot's noise at its body, rendered in order, served as ``[s - early_len + 1, s + SUPER + BLOCK)``."""

    def __init__(self, robot: RobotNoise, early_len: int) -> None:
        self.robot = robot
        self.keep = early_len - 1 + BLOCK
        self.buf: np.ndarray | None = None

    def window(self, s: int, traj: np.ndarray) -> np.ndarray:
        def render(a: int, b: int) -> np.ndarray:
            steps = np.minimum(np.arange(a, b) // STEP, len(traj) - 1)
            return self.robot.render(traj[steps, 1], traj[steps, 3])

        if self.buf is None:
            self.buf = np.concatenate([np.zeros(self.keep - BLOCK), render(0, BLOCK)])
        x = np.concatenate([self.buf, render(s + BLOCK, s + SUPER + BLOCK)])
        self.buf = x[-self.keep:].copy()
        return x


def _render_audio(s: int, traj: np.ndarray, scene: Scene, mics_local: np.ndarray, acoustics: list[SourceAcoustics],
                  tvs: list[TimeVaryingEarly], late: list[list[StreamingFIR]], carry: list[np.ndarray],
                  anchor_dx: np.ndarray, track: SpeechTrack, noises: list[RestaurantNoise], robot: RobotFeed,
                  robot_offset: np.ndarray, params: AcousticParams, ref: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Speech image, noise-loudspeaker image and robot noise ``(n_mics, SUPER)`` on ``[s, s + SUPER)``,
    and the early and direct-path speech images at microphone ``ref`` ``(SUPER,)`` each (the speech's
    early part alone; its direct path alone).

    ``acoustics``: speech, the noise loudspeakers, then the robot body (last, moving with the base);
    ``tvs`` their block convolvers.
    """
    n_m = len(mics_local)
    centres = np.arange(s + BLOCK, s + SUPER + 1, BLOCK)
    steps = np.minimum(centres // STEP, len(traj) - 1)
    keys = [(int(round(traj[i, 0] / params.grid_x_m)), int(round(np.degrees(traj[i, 2]) / params.grid_pan_deg)))
            for i in steps]
    sample_steps = np.minimum((s + np.arange(SUPER)) // STEP, len(traj) - 1)
    w_late = anchor_weights(traj[sample_steps, 0], anchor_dx)
    n_src = len(acoustics)
    images = []
    early_img = np.zeros(SUPER)
    direct_img = np.zeros(SUPER)
    for j, (ac, tv) in enumerate(zip(acoustics, tvs, strict=True)):
        le = ac.early_len
        if j == 0:
            x = track.render(s - le + 1, SUPER + BLOCK + le - 1)
        elif j < n_src - 1:
            x = noises[j - 1].render(s - le + 1, SUPER + BLOCK + le - 1)
        else:
            x = robot.window(s, traj)
        acc = np.zeros((carry[j].shape[0], SUPER + BLOCK))
        acc[:, :BLOCK] = carry[j]
        for c, key in zip(centres, keys, strict=True):
            def mics_fn(key: tuple[int, int] = key, moving: bool = j == n_src - 1) -> np.ndarray:
                dx = key[0] * params.grid_x_m
                mics = mic_positions(scene, mics_local, dx, math.radians(key[1] * params.grid_pan_deg))
                return np.vstack([mics, robot_offset + [dx, 0.0, 0.0]]) if moving else mics
            spec = ac.early_spectrum(key, mics_fn)
            lo = c - BLOCK - s  # offset of the window start in acc
            seg = x[lo:lo + le + 2 * BLOCK - 1]
            acc[:, lo:lo + 2 * BLOCK] += tv.block_output(seg, spec)
        carry[j] = acc[:, SUPER:].copy()
        img = acc[:n_m, :SUPER]
        if j == 0:
            early_img = img[ref].copy()
            direct_img = acc[n_m, :SUPER].copy()
        xs = x[le - 1:le - 1 + SUPER]
        for a, fir in enumerate(late[j]):
            img += (w_late[a][None, :] if len(late[j]) > 1 else 1.0) * fir.process(xs)
        images.append(img)
    speech_img = images[0]
    noise_img = np.sum(images[1:-1], axis=0) if n_src > 2 else np.zeros_like(speech_img)
    return speech_img, noise_img, images[-1], early_img, direct_img


def _events(n_total: int, n_frames: int, fps: float, n_state: int) -> Iterator[tuple[int, int, int]]:
    """(stamp_ns, kind, index) in time order: 0 audio chunk, 1 audio_info, 2 frame, 3 joint/tf state."""
    n_chunks = n_total // CHUNK
    streams = [
        ((START_NS + (k * CHUNK * 1_000_000_000) // FS, 0, k) for k in range(n_chunks)),
        ((START_NS + k * 1_000_000_000, 1, k) for k in range(int(n_total // FS) + 1)),
        ((START_NS + int(round(k * 1e9 / fps)), 2, k) for k in range(n_frames)),
        ((START_NS + (k * 1_000_000_000) // STATE_HZ, 3, k) for k in range(n_state)),
    ]
    yield from heapq.merge(*streams)


def _write_refs(tdir: Path, segments: list[tuple[str, str, str, float, float]]) -> None:
    rec = "kinect"
    write_text(tdir / TRUTH_FILES["segments"], "".join(f"{u} {rec} {a:.3f} {b:.3f}\n" for u, _, _, a, b in segments),
               overwrite=True)
    write_text(tdir / TRUTH_FILES["text"], "".join(f"{u} {t}\n" for u, _, t, _, _ in segments), overwrite=True)
    write_text(tdir / TRUTH_FILES["utt2spk"], "".join(f"{u} {s}\n" for u, s, _, _, _ in segments), overwrite=True)


def _material_json(split: str | None, segments: list[tuple[str, str, str, float, float]],
                   sentence_ids: list[str | None], babble_ids: list[str]) -> dict[str, Any]:
    """Which sentences were read, so that a model trained on a take can show what it heard."""
    return {
        "file": f"vbcli/{SENTENCES_FILE}" if split else None,
        "sha256": sentences_sha256() if split else None,
        "split": split,
        "utterances": [{"utt": seg[0], "sentence": sid} for seg, sid in zip(segments, sentence_ids, strict=True)],
        "babble": babble_ids,
    }


def _scene_json(req: dict[str, Any], scene: Scene, result: SimResult, material: dict[str, Any]) -> dict[str, Any]:
    return {
        "schema": "vbeam.scene", "version": "1.0", "vbeam_version": __version__,
        "condition": req["condition"], "seed": req["seed"], "utterances": req["utterances"],
        "speech": req["speech_dir"] or "flite", "sentences": material,
        "start_ns": START_NS, "sample_rate_hz": FS, "audio_chunk_frames": CHUNK,
        "audio_stamp": "ROS time of the chunk's first sample",
        "scene": scene.to_dict(), "acoustics": {**req["acoustics"], "energy_absorption": result.absorption},
        "servo": req["servo"],
        "rir_update_samples": BLOCK,
        "snr_definition": "speech image vs summed noise-loudspeaker images, power at the reference microphone "
                          "over the speech-active samples (union of segments); robot noise excluded",
        "results": {
            "duration_s": result.duration_s, "frames": result.frames,
            "mean_abs_aoi_deg": result.mean_abs_aoi_deg,
            "mean_abs_aoi_speech_deg": result.mean_abs_aoi_speech_deg,
            "head_fixed_mean_abs_aoi_deg": result.head_fixed_mean_abs_aoi_deg,
            "snr_db": result.snr_db, "noise_gain": result.noise_gain, "clipped_samples": result.clipped_samples,
            "servo_detections": result.detections,
        },
    }
