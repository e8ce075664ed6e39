"""The beamforming methods of ``vbeam beamform`` (registered in ``vbcli.dsp.beamformers``).

Every method reads the multichannel file in blocks and writes one mono
beam (atomically: nothing is left behind on failure) plus what the JSON
sidecar needs: the per-window delays (samples, + = lags the reference),
weights and AOI.  Methods built on delay-and-sum or MVDR can hand their
time-aligned channels to the Zelinski post-filter (``params.postfilter``).

A method is built by its registry entry's factory (the functions at the end:
``ref``, ``ds``, ``ds_aoi``...) from its own options; what every method shares
(speed of sound, post-filter, lost-target policy) is ``BeamParams``.  See
docs/methods.md for each method's assumptions and defaults, docs/extending.md
for adding one.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

from vbcli.audio import audio_info, audio_writer
from vbcli.dsp.aoi import AoiTrack, LostPolicy
from vbcli.dsp.beamformers import BEAMFORMERS, BeamformerEntry
from vbcli.dsp.beamformit import BeamformItConfig, write_tool_files
from vbcli.dsp.beamformit import beamformit as run_beamformit
from vbcli.dsp.beamformit import output_subtype as tool_subtype
from vbcli.dsp.beamformit_stream import LIVE_GAIN, BeamformItStream
from vbcli.dsp.das import (
    DasSteering,
    SteeringFn,
    das_fn,
    delay_and_sum,
    framing_for,
    merge_steering,
)
from vbcli.dsp.mvdr import MvdrConfig, mvdr, mvdr_fn
from vbcli.dsp.ola import BlockStream, FileReader, FrameStream, Reader
from vbcli.dsp.postfilter import PostfilterConfig, postfilter
from vbcli.errors import BeamformError, UsageError
from vbcli.fsio import atomic_open, atomic_path
from vbcli.geometry import DEFAULT_SPEED_OF_SOUND, ArrayGeometry, planar_delays
from vbcli.progress import Progress

LOG = logging.getLogger("vbcli.dsp.methods")

SIDECAR_SCHEMA = "vbeam.beam"
SIDECAR_VERSION = "1.0"
#: An AOI timeline that spans less of the audio than this draws a warning.
MIN_AOI_COVERAGE = 0.9

ProgressFn = Progress


@dataclass(frozen=True)
class BeamParams:
    """What every method shares; a method's own settings are its options (its registry entry)."""

    c: float = DEFAULT_SPEED_OF_SOUND  # speed of sound (m/s)
    lost: LostPolicy = field(default_factory=LostPolicy)  # AOI methods: recorded with the beam
    postfilter: bool = False
    postfilter_config: PostfilterConfig = field(default_factory=PostfilterConfig)


@dataclass(frozen=True)
class BeamJob:
    audio: Path
    geometry: ArrayGeometry
    aoi: AoiTrack | None
    params: BeamParams


@dataclass
class BeamOutput:
    method: str
    parameters: dict[str, Any]
    sample_rate: int
    n_samples: int
    start_sample: np.ndarray  # (T,)
    delays: np.ndarray  # (T, C) samples
    weights: np.ndarray  # (T, C)
    aoi_deg: np.ndarray | None = None  # (T,)
    extra_files: list[Path] = field(default_factory=list)
    centre_sample: np.ndarray | None = None  # (T,) where each window's steering was evaluated
    tool_result: Any = None  # BeamformIt's decisions (for its .del/.del2/.weat files)
    notes: dict[str, Any] = field(default_factory=dict)
    subtype: str = "PCM_16"  # the sample format written (soundfile subtype)

    def window_arrays(self) -> dict[str, np.ndarray]:
        arrays = {
            "start_sample": np.asarray(self.start_sample, dtype=np.int64),
            "delays_samples": np.round(np.asarray(self.delays, dtype=float), 4),
            "weights": np.round(np.asarray(self.weights, dtype=float), 4),
        }
        if self.centre_sample is not None:
            arrays["centre_sample"] = np.asarray(self.centre_sample, dtype=np.int64)
        if self.aoi_deg is not None:
            arrays["aoi_deg"] = np.round(np.asarray(self.aoi_deg, dtype=float), 3)
        return arrays

    def meta(self) -> dict[str, Any]:
        return {
            "schema": SIDECAR_SCHEMA,
            "version": SIDECAR_VERSION,
            "method": self.method,
            "parameters": self.parameters,
            "sample_rate_hz": self.sample_rate,
            "samples": self.n_samples,
            **({"notes": self.notes} if self.notes else {}),
        }

    def write_sidecar(self, handle: TextIO) -> None:
        """The JSON sidecar, with the window arrays written in chunks (memory flat in their length)."""
        head = json.dumps(self.meta(), separators=(",", ":"))
        handle.write(head[:-1] + ',"windows":{')
        for i, (key, arr) in enumerate(self.window_arrays().items()):
            handle.write(("," if i else "") + json.dumps(key) + ":[")
            for a in range(0, len(arr), 8192):
                handle.write(("," if a else "") + json.dumps(arr[a : a + 8192].tolist())[1:-1])
            handle.write("]")
        handle.write("}}\n")


class Beamformer(Protocol):
    """What a beamformer entry's factory returns (``BeamMethod`` gives the defaults)."""

    @property
    def name(self) -> str: ...

    def window_samples(self, rate: int) -> int:
        """The shortest audio (samples at ``rate``) the method can analyse: one analysis window."""
        ...

    def output_subtype(self, audio: Path, requested: str | None) -> str:
        """The beam's sample format (soundfile subtype) for the input ``audio``; ``requested``: --format."""
        ...

    def run(self, job: BeamJob, wav: Path, subtype: str, progress: ProgressFn | None) -> BeamOutput:
        """Write the beam of ``job`` to ``wav`` (a temporary path) and say what was done."""
        ...

    def tool_files(self, out: BeamOutput, stem: Path, overwrite: bool) -> list[Path]:
        """Files the method writes beside the beam (``<stem>.del`` ...), after ``run``."""
        ...


class BeamMethod:
    """The defaults of a beamformer: one-sample window, 16-bit output, no tool files."""

    def window_samples(self, rate: int) -> int:
        return 1

    def output_subtype(self, audio: Path, requested: str | None) -> str:
        return requested or "PCM_16"

    def tool_files(self, out: BeamOutput, stem: Path, overwrite: bool) -> list[Path]:
        return []


# --------------------------------------------------------------------------- shared pieces


def _write_stream(wav: Path, rate: int, subtype: str, blocks: Iterator[np.ndarray]) -> int:
    """Write ``(1, n)`` blocks into the (temporary) file ``wav``; returns the sample count."""
    n = 0
    with audio_writer(wav, rate, 1, subtype, overwrite=True) as handle:
        for block in blocks:
            out = block[0]
            if subtype == "PCM_16":  # the inverse of reading 16-bit PCM as x / 32768 (round trip exact)
                out = np.clip(np.rint(out * 32768.0), -32768, 32767).astype(np.int16)
            handle.write(out)
            n += out.shape[0]
    return n


@dataclass(frozen=True)
class Windows:
    """Steering updates of the delay-and-sum methods: every ``window_ms``, changed over ``crossfade_ms``."""

    window_ms: float = 50.0  # steering update interval (ms)
    crossfade_ms: float = 12.5  # transition between two windows' steerings (ms, <= window)

    def hop(self, rate: int) -> int:
        hop = int(round(self.window_ms * 1e-3 * rate))
        if hop < 1:
            raise BeamformError(f"window {self.window_ms} ms is shorter than one sample at {rate} Hz")
        return hop

    def crossfade(self, rate: int, hop: int) -> int:
        return int(np.clip(round(self.crossfade_ms * 1e-3 * rate), 1, hop))


def _max_delay(geometry: ArrayGeometry, c: float, rate: int, pairs: bool = False) -> float:
    """The largest arrival delay in samples (fractional): from the reference microphone to any
    other, or with ``pairs`` between any two microphones. ``c`` in m/s, ``rate`` in Hz."""
    pos = geometry.positions
    origin = pos[:, None] if pairs else pos[geometry.reference]
    return float(np.max(np.linalg.norm(pos - origin, axis=-1)) / c * rate)


def _delays_fn(job: BeamJob, rate: int, fixed_deg: float | None) -> Callable[[np.ndarray], np.ndarray]:
    if fixed_deg is not None:
        return fixed_delays(job.geometry, fixed_deg, job.params.c, rate)
    if job.aoi is None:
        raise BeamformError("this method needs an AOI timeline",
                            hint="run `vbeam track TAKE` first, or pass --aoi FILE or --angle DEG")
    return job.aoi.delays_fn(job.geometry, job.params.c)


def fixed_delays(geometry: ArrayGeometry, angle_deg: float, c: float, rate: int) -> Callable[[np.ndarray], np.ndarray]:
    """``samples (B,) -> (B, C)``: the delays in samples toward one fixed angle."""
    tau = planar_delays(geometry, angle_deg, c) * rate
    return lambda s: np.broadcast_to(tau, (len(s), len(tau))).copy()


def uniform_steering(delays_of: Callable[[np.ndarray], np.ndarray], n_ch: int) -> SteeringFn:
    """Delay-and-sum's steering: the delays of ``delays_of`` and the weights ``1 / C``."""
    uniform = np.full(n_ch, 1.0 / n_ch)

    def steer(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return delays_of(s), np.tile(uniform, (len(s), 1))

    return steer


def _angles(job: BeamJob, samples: np.ndarray, fixed_deg: float | None) -> np.ndarray:
    if fixed_deg is not None:
        return np.full(len(samples), float(fixed_deg))
    if job.aoi is None:  # pragma: no cover - _delays_fn raised already
        raise BeamformError("this method needs an AOI timeline")
    return job.aoi.at(samples)


def write_beam(blocks: Iterator[np.ndarray], job: BeamJob, reader: Reader, wav: Path, subtype: str) -> int:
    """Write a method's beam to ``wav``; returns its length in samples.

    ``blocks`` are ``(1, n)`` pieces of the beam, in order; with the post-filter (``job.params.postfilter``)
    ``(1 + C, n)``: the beam, then the channels time-aligned on it and weighted as the beam weighs
    them, from which the post-filter estimates its gain.
    """
    if job.params.postfilter:
        blocks = postfilter(blocks, reader.n_samples, reader.sample_rate, reader.channels,
                            job.params.postfilter_config)
    return _write_stream(wav, reader.sample_rate, subtype, blocks)


def common_parameters(job: BeamJob) -> dict[str, Any]:
    """The sidecar parameters every method records: speed of sound, geometry, post-filter."""
    out: dict[str, Any] = {"c_m_s": job.params.c, "geometry": job.geometry.name,
                           "postfilter": job.params.postfilter}
    if job.params.postfilter:
        out["postfilter_config"] = asdict(job.params.postfilter_config)
    return out


# --------------------------------------------------------------------------- methods


@dataclass(frozen=True)
class Reference(BeamMethod):
    """One channel as it is; with the post-filter, filtered with the gain of every channel aligned on
    it for a source at ``angle_deg``."""

    channel: int | None = None  # 0-based (default: the geometry's reference)
    angle_deg: float = 0.0
    windows: Windows = Windows()
    name: str = "ref"

    def window_samples(self, rate: int) -> int:
        return self.windows.hop(rate)

    def run(self, job: BeamJob, wav: Path, subtype: str, progress: ProgressFn | None) -> BeamOutput:
        ch = job.geometry.reference if self.channel is None else self.channel
        with FileReader(job.audio) as reader:
            if not 0 <= ch < reader.channels:
                raise BeamformError(
                    f"channel {ch + 1} does not exist: {job.audio} has channels 1..{reader.channels}"
                )
            rate = reader.sample_rate
            n_ch = reader.channels
            if job.params.postfilter:
                blocks = _channel_with_aligned(reader, job, ch, self.angle_deg, self.windows, progress)
            else:
                blocks = _copy_channel(reader, ch, progress)
            n = write_beam(blocks, job, reader, wav, subtype)
        delays = np.zeros((1, n_ch))
        weights = np.eye(n_ch)[ch][None]
        return BeamOutput(self.name, {**common_parameters(job), "channel": ch + 1}, rate, n,
                          np.array([0]), delays, weights)


def _channel_with_aligned(reader: Reader, job: BeamJob, ch: int, angle_deg: float, windows: Windows,
                          progress: ProgressFn | None) -> Iterator[np.ndarray]:
    """``(1 + C, n)`` blocks for the post-filter of one channel: the channel ``ch`` itself, then every
    channel aligned on it for a source at ``angle_deg`` (weighted ``1/C`` as delay-and-sum weighs them:
    the post-filter's gain estimate, a ratio of their cross- and auto-spectra, does not depend on it)."""
    rate, n_ch = reader.sample_rate, reader.channels
    tau = planar_delays(job.geometry, angle_deg, job.params.c) * rate
    tau = tau - tau[ch]
    uniform = np.full(n_ch, 1.0 / n_ch)

    def steer(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(tau, (len(s), 1)), np.tile(uniform, (len(s), 1))

    hop = windows.hop(rate)
    aligned = delay_and_sum(reader, hop, steer, 2 * _max_delay(job.geometry, job.params.c, rate),
                            windows.crossfade(rate, hop), aligned=True, progress=progress)
    for block in aligned:
        block[0] = n_ch * block[1 + ch]  # the channel (zero delay), not the sum
        yield block


def _copy_channel(reader: Reader, ch: int, progress: ProgressFn | None, block: int = 1 << 16) -> Iterator[np.ndarray]:
    for a in range(0, reader.n_samples, block):
        b = min(reader.n_samples, a + block)
        yield reader.read(a, b)[ch : ch + 1]
        if progress is not None:
            progress(b, reader.n_samples)


@dataclass(frozen=True)
class DelayAndSum(BeamMethod):
    """Uniform-weight delay-and-sum, at a fixed angle (``ds``) or following the AOI (``ds-aoi``)."""

    name: str
    angle_deg: float | None  # None: steered by the job's AOI timeline
    windows: Windows = Windows()

    def window_samples(self, rate: int) -> int:
        return self.windows.hop(rate)

    def run(self, job: BeamJob, wav: Path, subtype: str, progress: ProgressFn | None) -> BeamOutput:
        fixed = self.angle_deg
        with FileReader(job.audio) as reader:
            rate, n_ch = reader.sample_rate, reader.channels
            hop = self.windows.hop(rate)
            steer = uniform_steering(_delays_fn(job, rate, fixed), n_ch)
            record: list[DasSteering] = []
            blocks = delay_and_sum(reader, hop, steer, _max_delay(job.geometry, job.params.c, rate),
                                   self.windows.crossfade(rate, hop), aligned=job.params.postfilter,
                                   record=record, progress=progress)
            n = write_beam(blocks, job, reader, wav, subtype)
        st = merge_steering(record)
        params = {**common_parameters(job), "window_ms": self.windows.window_ms, "window_samples": hop,
                  "crossfade_samples": self.windows.crossfade(rate, hop)}
        if fixed is not None:
            params["angle_deg"] = fixed
        else:
            params["lost"] = asdict(job.params.lost)
        # window t is centred on sample t * hop (where its steering is evaluated)
        starts = np.maximum(st.start_sample - hop // 2, 0)
        return BeamOutput(self.name, params, rate, n, starts, st.delays, st.weights,
                          _angles(job, st.start_sample, fixed), centre_sample=st.start_sample)


@dataclass(frozen=True)
class MvdrAoi(BeamMethod):
    """MVDR steered by the job's AOI timeline."""

    config: MvdrConfig = MvdrConfig()
    name: str = "mvdr-aoi"

    def window_samples(self, rate: int) -> int:
        return self.config.frame_len

    def run(self, job: BeamJob, wav: Path, subtype: str, progress: ProgressFn | None) -> BeamOutput:
        cfg = self.config
        with FileReader(job.audio) as reader:
            rate = reader.sample_rate
            delays_of = _delays_fn(job, rate, None)
            masks: list[np.ndarray] = []
            blocks = mvdr(reader, delays_of, cfg, aligned=job.params.postfilter, noise_mask=masks,
                          progress=progress)
            n = write_beam(blocks, job, reader, wav, subtype)
            n_ch = reader.channels
        hop = cfg.frame_len // 2
        starts = np.arange(0, n, hop)
        noise = np.concatenate(masks) if masks else np.zeros(0, bool)
        params = {**common_parameters(job), "frame_len": cfg.frame_len, "hop": hop,
                  "forget_s": cfg.forget_s, "loading": cfg.loading, "vad": asdict(cfg.vad),
                  "lost": asdict(job.params.lost)}
        return BeamOutput(self.name, params, rate, n, starts, delays_of(starts),
                          np.full((len(starts), n_ch), 1.0 / n_ch), job.aoi.at(starts) if job.aoi else None,
                          notes={"weights": "MVDR weights vary with frequency; 'weights' lists 1/C (its "
                                            "distortionless normalisation), not the filters",
                                 "noise_fraction": float(noise.mean()) if noise.size else 0.0})


@dataclass(frozen=True)
class BeamformItMethod(BeamMethod):
    """BeamformIt (``beamformit``) or B+AOI (``beamformit-aoi``: delays from the AOI timeline).

    ``reference`` (0-based) and ``gain`` replace the tool's choices over the whole recording (None:
    offline, the tool chooses; block by block, ``live_reference`` and ``LIVE_GAIN``)."""

    name: str
    needs_aoi: bool
    config: BeamformItConfig = BeamformItConfig()
    fractional: bool = False  # B+AOI: keep fractional delays
    reference: int | None = None
    gain: float | None = None

    def tool_config(self) -> BeamformItConfig:
        """The config the offline tool runs with: a given reference channel fixed in it."""
        if self.reference is None:
            return self.config
        return self.config.replace(do_compute_reference=0, reference_channel=self.reference)

    def live_reference(self, geometry: ArrayGeometry) -> int:
        """Block by block: ``reference``, else the config's fixed ``reference_channel``, else the
        geometry's reference microphone (0-based)."""
        if self.reference is not None:
            return self.reference
        cfg = self.config
        if cfg.do_compute_reference == 0 and cfg.reference_channel is not None:
            return cfg.reference_channel
        return geometry.reference

    def window_samples(self, rate: int) -> int:
        return int(self.config.window_size * rate // 1000)

    def output_subtype(self, audio: Path, requested: str | None) -> str:
        return tool_subtype(self.config, audio_info(audio).subtype, requested)

    def tool_files(self, out: BeamOutput, stem: Path, overwrite: bool) -> list[Path]:
        return write_tool_files(out.tool_result, stem, overwrite)

    def run(self, job: BeamJob, wav: Path, subtype: str, progress: ProgressFn | None) -> BeamOutput:
        cfg = self.tool_config()
        delays_fn = _delays_fn(job, _rate(job.audio), None) if self.needs_aoi else None
        fractional = bool(self.fractional and self.needs_aoi)
        if job.params.postfilter:
            with atomic_path(wav.with_name(wav.stem + "-bfit.wav"), overwrite=True) as raw:
                result = run_beamformit(job.audio, raw, cfg, subtype="FLOAT", overwrite=True, delays_fn=delays_fn,
                                        fractional=fractional, progress=progress, gain=self.gain)
                _postfilter_bfit(job, raw, result, wav, subtype)
        else:
            result = run_beamformit(job.audio, wav, cfg, subtype=subtype, overwrite=True, delays_fn=delays_fn,
                                    fractional=fractional, progress=progress, gain=self.gain)
        delays = result.fractional_delays if result.fractional_delays is not None else result.delays
        params = {**common_parameters(job), "config": asdict(cfg), "reference_channel": result.reference + 1,
                  "gain": result.gain}
        if self.needs_aoi:
            params["fractional"] = fractional
            params["lost"] = asdict(job.params.lost)
        fs = result.sample_rate
        centres = result.frame_starts + int(cfg.window_size * fs // 1000) // 2
        return BeamOutput(self.name, params, fs, result.n_samples, result.frame_starts,
                          np.asarray(delays, float), np.asarray(result.weights, float),
                          job.aoi.at(centres) if (self.needs_aoi and job.aoi) else None,
                          tool_result=result,
                          notes={"windows": "BeamformIt frames: frame k analyses [start, start + window) and "
                                            "its delays and weights sum the hop centred at start + scroll"})


def _rate(path: Path) -> int:
    with FileReader(path) as reader:
        return reader.sample_rate


def _postfilter_bfit(job: BeamJob, raw: Path, result: Any, wav: Path, subtype: str) -> None:
    """Post-filter BeamformIt's output ``raw`` with its channels aligned by its own delays and weights."""
    scroll = int(result.scroll_size_ms * result.sample_rate // 1000)
    delays = np.asarray(result.fractional_delays if result.fractional_delays is not None else result.delays, float)
    weights = np.asarray(result.weights, float)
    weights = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)

    def steer(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.clip(s // scroll - 1, 0, len(delays) - 1)  # hop k of the tool is centred at (k + 1) * scroll
        return delays[k], weights[k]

    with FileReader(job.audio) as reader, FileReader(raw) as beam:
        aligned = delay_and_sum(reader, scroll, steer, float(np.max(np.abs(delays))) + 1.0, aligned=True)

        def with_beam() -> Iterator[np.ndarray]:
            pos = 0
            for block in aligned:
                block[0] = beam.read(pos, pos + block.shape[1])[0]
                pos += block.shape[1]
                yield block

        write_beam(with_beam(), job, reader, wav, subtype)


# --------------------------------------------------------------------------- block by block


def stream_beam(method: Beamformer, geometry: ArrayGeometry, params: BeamParams, channels: int, rate: int,
                delays_of: Callable[[np.ndarray], np.ndarray] | None) -> tuple[BlockStream, int]:
    """``method`` on a ``BlockStream`` (fed block by block, it gives the beam ``run`` writes; B+AOI: with
    its live choices, ``vbcli.dsp.beamformit_stream``) and the hop of its steering (frame ``t`` is
    steered at sample ``t * hop + first_steer``).  ``delays_of``: the AOI's delays
    (``samples (B,) -> (B, C)``); unused by a method with a fixed angle."""
    if isinstance(method, DelayAndSum):
        hop = method.windows.hop(rate)
        if method.angle_deg is not None:
            delays_of = fixed_delays(geometry, method.angle_deg, params.c, rate)
        if delays_of is None:
            raise BeamformError(f"method {method.name} needs an AOI")
        framing = framing_for(hop, _max_delay(geometry, params.c, rate), method.windows.crossfade(rate, hop))
        fn = das_fn(hop, framing.nfft, uniform_steering(delays_of, channels))
        return FrameStream(channels, framing, fn, batch=256), hop
    if isinstance(method, MvdrAoi) and delays_of is not None:
        framing, fn = mvdr_fn(channels, rate, delays_of, method.config)
        return FrameStream(channels, framing, fn, batch=128), framing.hop
    if isinstance(method, BeamformItMethod) and method.needs_aoi and delays_of is not None:
        gain = LIVE_GAIN if method.gain is None else method.gain
        stream = BeamformItStream(channels, rate, method.config, method.live_reference(geometry), gain, delays_of,
                                  max_pair_delay(geometry, params.c, rate), method.fractional)
        return stream, stream.hop
    why = "BeamformIt's delay path (its Viterbi) needs the whole recording; " \
        if isinstance(method, BeamformItMethod) else ""
    raise BeamformError(
        f"method {method.name} cannot run block by block",
        hint=f"{why}live, use ds-aoi, beamformit-aoi (delays from the AOI), mvdr-aoi or ds, and beamform the "
        f"recorded take with `vbeam beamform --method {method.name}` afterwards")


def max_pair_delay(geometry: ArrayGeometry, c: float, rate: int) -> int:
    """The largest arrival delay between two microphones, in whole samples (rounded up, + 1 for the
    rounding of a delay to whole samples)."""
    return int(np.ceil(_max_delay(geometry, c, rate, pairs=True))) + 1


# --------------------------------------------------------------------------- the factories
# (named by the entries of vbcli.dsp.beamformers.BEAMFORMERS; their keyword arguments are the
# entries' options, as the command line gives them)


def ref(channel: int | None = None, angle_deg: float = 0.0, window_ms: float = 50.0) -> Reference:
    """``channel``: 1-based (None: the geometry's reference)."""
    return Reference(None if channel is None else channel - 1, angle_deg, Windows(window_ms))


def ds(angle_deg: float = 0.0, window_ms: float = 50.0) -> DelayAndSum:
    return DelayAndSum("ds", angle_deg, Windows(window_ms))


def ds_aoi(window_ms: float = 50.0) -> DelayAndSum:
    return DelayAndSum("ds-aoi", None, Windows(window_ms))


def mvdr_aoi() -> MvdrAoi:
    return MvdrAoi()


def _bfit_config(config: str | None, kaldi: bool) -> BeamformItConfig:
    if config and kaldi:
        raise UsageError("give --config FILE or --kaldi, not both")
    if config:
        return BeamformItConfig.from_file(config)
    return BeamformItConfig.kaldi() if kaldi else BeamformItConfig()


def beamformit(config: str | None = None, kaldi: bool = False) -> BeamformItMethod:
    return BeamformItMethod("beamformit", False, _bfit_config(config, kaldi))


def beamformit_aoi(config: str | None = None, kaldi: bool = False, fractional: bool = False,
                   reference: int | None = None, output_gain: float | None = None) -> BeamformItMethod:
    """``reference``: 1-based (None: the tool's choice offline, ``live_reference`` block by block)."""
    return BeamformItMethod("beamformit-aoi", True, _bfit_config(config, kaldi), fractional,
                            None if reference is None else reference - 1, output_gain)


# --------------------------------------------------------------------------- the entry point


def check_inputs(method: Beamformer, job: BeamJob, needs_aoi: bool) -> tuple[int, int, int]:
    """Check audio, geometry and AOI fit together; returns (channels, samples, rate)."""
    with FileReader(job.audio) as reader:
        n_ch, n, rate = reader.channels, reader.n_samples, reader.sample_rate
    if n_ch != job.geometry.n_mics:
        raise BeamformError(
            f"{job.audio}: {n_ch} audio channels but geometry {job.geometry.name!r} has "
            f"{job.geometry.n_mics} microphones",
            hint="pass --geometry FILE with one microphone per channel",
        )
    if job.params.postfilter and n_ch < 2:
        raise BeamformError(
            f"{job.audio}: --postfilter needs at least 2 channels (it compares the aligned channels); "
            f"the audio has {n_ch}",
            hint="drop --postfilter for one-channel audio",
        )
    window = max(method.window_samples(rate), 1)
    if n < window:
        raise BeamformError(
            f"{job.audio}: the audio is {n} samples ({n / rate * 1e3:.1f} ms), shorter than one "
            f"analysis window ({window} samples)",
        )
    if needs_aoi and job.aoi is None:
        raise BeamformError(
            f"method {method.name} needs an AOI timeline and there is none",
            hint="run `vbeam track TAKE` first (or pass --aoi FILE, or --angle DEG for a fixed direction)",
        )
    if needs_aoi and job.aoi is not None:
        covered = job.aoi.coverage(n)
        if covered < MIN_AOI_COVERAGE:
            LOG.warning("%s: the AOI timeline covers %.1f %% of the audio (%.3f s); outside it the first "
                        "or last angle is held", job.aoi.source, 100 * covered, n / rate)
    return n_ch, n, rate


def beamform(
    method_name: str,
    job: BeamJob,
    wav: str | Path,
    subtype: str | None = "PCM_16",
    overwrite: bool = False,
    sidecar: str | Path | None = None,
    progress: ProgressFn | None = None,
    options: Mapping[str, Any] | None = None,
) -> BeamOutput:
    """Run the method ``method_name``, built with its ``options`` (its registry entry's), on ``job``;
    write ``wav`` and its JSON ``sidecar`` atomically (``run_beamformer``)."""
    if method_name not in BEAMFORMERS:
        raise BeamformError(f"unknown method {method_name!r}", hint=f"use one of {', '.join(sorted(BEAMFORMERS))}")
    entry = BEAMFORMERS[method_name]
    return run_beamformer(entry, entry.build(**(options or {})), job, wav, subtype, overwrite, sidecar, progress)


def run_beamformer(
    entry: BeamformerEntry,
    method: Beamformer,
    job: BeamJob,
    wav: str | Path,
    subtype: str | None = "PCM_16",
    overwrite: bool = False,
    sidecar: str | Path | None = None,
    progress: ProgressFn | None = None,
) -> BeamOutput:
    """Run ``method`` (built by ``entry``) on ``job``; write ``wav`` and its JSON ``sidecar`` atomically.

    ``subtype`` is the sample format (``None``: the method's default, ``Beamformer.output_subtype``).
    Both files appear only when both are complete; neither replaces an existing file without
    ``overwrite``.
    """
    check_inputs(method, job, entry.needs_aoi)
    subtype = method.output_subtype(job.audio, subtype)
    with contextlib.ExitStack() as stack:
        tmp_json = stack.enter_context(atomic_path(sidecar, overwrite)) if sidecar is not None else None
        tmp_wav = stack.enter_context(atomic_path(wav, overwrite))
        out = method.run(job, tmp_wav, subtype, progress)
        out.subtype = subtype
        out.extra_files = method.tool_files(out, Path(wav).with_suffix(""), overwrite)
        if tmp_json is not None:
            with atomic_open(tmp_json, "w", overwrite=True) as handle:
                out.write_sidecar(handle)  # type: ignore[arg-type]
    return out
