"""BeamformIt (X. Anguera, ICSI), re-implemented stage by stage.

Weighted delay-and-sum with the tool's choices: the reference channel from
pairwise GCC-PHAT at the start, an output scale from segment maxima,
GCC-PHAT N-best delays per analysis window, a percentile noise threshold,
a two-pass (per channel N-best, then joint 2-best) restricted Viterbi,
cross-correlation channel weights with smoothing and bad-frame removal, and
a triangular overlap-add.  Facts: ``docs/beamformit.md``.

Conventions: audio ``(channels, samples)`` floats in [-1, 1); delays in
whole samples, ``d_c`` of channel ``c`` against the reference ``r`` means
``x_c[t + d_c] ~ x_r[t]`` (positive: ``c`` lags ``r``), the vbeam sign of
``vbcli.geometry.planar_delays``.  Frame ``k`` analyses samples
``[k*S, k*S + W)``; hop ``k`` sums the ``2*S`` samples from ``k*S + d_c(k)``.

Besides the stages docs/beamformit.md describes, these details of the tool's source are reproduced: the
output scale also takes the maximum of a short last segment when ``n`` is
not a multiple of the number of segments; the N-best search ignores maxima
at or below -1; the Viterbi backtrace stops at frame 1, so frame 0 keeps
its previous slot when its last segment starts there; with more than five
channels the joint pass runs in blocks and writes the last frame's
combination back over every frame; a hop that starts before the file reads
leading zeros but measures energies and cross-products over the first
``R`` (samples read) buffer samples, and the last hop reads to the end of
the file (so the output has the input's length).  The gain ramp is exact
(the tool accumulates it in float32: up to 2e-5 of the gain apart, under one
16-bit LSB).
Not implemented: the dynamic reference (``do_compute_reference = 2``), the
continuity filter (``do_acoustic_modelling = 2``), skew and UEM handling.

Memory stays flat in the input length: the signal is read in pieces (the
reference search, the scale segments, batches of frames for the GCC pass and
batches of hops for the sum pass); only per-frame arrays of shape
``(T, C, nbest)`` are kept.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import scipy.fft

from vbcli.audio import audio_info, audio_writer, check_finite, read_audio
from vbcli.dsp.gcc import fft_size, gcc_phat_lags, nbest_peaks, spectra
from vbcli.errors import BeamformError, UsageError
from vbcli.fsio import atomic_open, check_writable
from vbcli.progress import Progress

LOG = logging.getLogger("vbcli.dsp.beamformit")

DelaysFn = Callable[[np.ndarray], np.ndarray]

#: Pieces of the reference search.
REFERENCE_PIECES = 200
#: The sample format of the tool's ``output_format`` (0: the input's).  The tool writes format 1 as
#: NIST SPHERE and 3 as headerless floats; vbeam writes WAV files of the same sample format.
OUTPUT_FORMATS = {0: None, 1: "PCM_16", 2: "PCM_16", 3: "FLOAT"}
#: Weight smoothing constant of the tool (g <- 0.95 g + 0.05 l).
WEIGHT_ALPHA = 0.05
#: Work per batch: FFT points per channel in the GCC pass (48 frames of 500 ms at 16 kHz)
#: and block samples per channel in the sum pass (48 hops of 250 ms at 16 kHz).
GCC_BATCH_POINTS = 48 * 16384
SUM_BATCH_SAMPLES = 48 * 8000


@dataclass(frozen=True)
class BeamformItConfig:
    """BeamformIt's options (the tool's names); defaults are the tool's built-in ones.

    Times in ms; ``delays_margin`` is the +- search range of the delays in ms.
    """

    window_size: int = 500
    scroll_size: int = 250
    delays_margin: int = 30
    nbest_amount: int = 4
    do_compute_reference: int = 1
    reference_channel: int | None = None
    do_noise_threshold: int = 0
    noise_percent: float = 10
    min_xcorr: float = 0.1
    do_optimum_delays: int = 1
    do_acoustic_modelling: int = 1
    trans_weight_nbest: float = 25.0
    trans_weight_multi: float = 25.0
    do_adapt_weights: int = 1
    do_avoid_bad_frames: int = 0
    bad_frames_ratio: float = 10.0
    do_delays_padding: int = 1
    extra_delays_padding: int = 10
    output_format: int | None = None  # None: not set (the tool's 0: the input's sample format)

    def __post_init__(self) -> None:
        problems = []
        for name in ("window_size", "scroll_size", "delays_margin"):
            if getattr(self, name) <= 0:
                problems.append(f"{name} = {getattr(self, name)} must be > 0 ms")
        if self.nbest_amount < 2:
            problems.append(f"nbest_amount = {self.nbest_amount} must be >= 2 (the Viterbi keeps 2)")
        if self.do_compute_reference not in (0, 1):
            problems.append(
                f"do_compute_reference = {self.do_compute_reference}: only 0 (fixed) and 1 "
                "(cross-correlation at the start) are implemented"
            )
        if self.do_noise_threshold not in (0, 1, 2):
            problems.append(f"do_noise_threshold = {self.do_noise_threshold} must be 0, 1 or 2")
        if self.do_acoustic_modelling not in (0, 1):
            problems.append(
                f"do_acoustic_modelling = {self.do_acoustic_modelling}: only 0 (none) and 1 "
                "(two-pass Viterbi) are implemented"
            )
        if not 0 <= self.noise_percent < 100:
            problems.append(f"noise_percent = {self.noise_percent} must be in [0, 100)")
        if self.bad_frames_ratio <= 0:
            problems.append(f"bad_frames_ratio = {self.bad_frames_ratio} must be > 0")
        if self.do_delays_padding not in (0, 1):
            problems.append(f"do_delays_padding = {self.do_delays_padding} must be 0 or 1")
        if self.output_format not in (None, *OUTPUT_FORMATS):
            problems.append(f"output_format = {self.output_format} must be 0 (the input's format), 1 (16-bit "
                            "SPHERE), 2 (16-bit WAV) or 3 (float)")
        if self.reference_channel is not None and self.reference_channel < 0:
            problems.append(f"reference_channel = {self.reference_channel} must be >= 0 (0-based)")
        if problems:
            raise UsageError("invalid BeamformIt configuration: " + "; ".join(problems))

    @classmethod
    def kaldi(cls) -> BeamformItConfig:
        """The AMI/Kaldi recipe's settings: built-in defaults + noise threshold + bad-frame removal."""
        return cls(do_noise_threshold=1, noise_percent=10, do_avoid_bad_frames=1)

    def replace(self, **overrides: object) -> BeamformItConfig:
        return dataclasses.replace(self, **overrides)  # type: ignore[arg-type]

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], base: BeamformItConfig | None = None) -> BeamformItConfig:
        """Read a BeamformIt-style config file: ``name = value`` lines, ``#`` comments.

        Options of the tool that only concern its own file handling or
        logging (``show_id``, ``print_features``...) are accepted and ignored.
        """
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{path}: cannot read the BeamformIt config file: {exc}") from exc
        return cls.from_text(text, origin=str(path), base=base)

    @classmethod
    def from_text(cls, text: str, origin: str = "config", base: BeamformItConfig | None = None) -> BeamformItConfig:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, object] = {}
        for lineno, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            # as the tool: the name runs to the first ' ' or '=', the value is the next word
            cut = min((i for i in (line.find(" "), line.find("=")) if i >= 0), default=len(line))
            name, rest = line[:cut], line[cut:].lstrip(" =\t")
            value = rest.split()[0] if rest.split() else ""
            if not name or not value:
                raise UsageError(
                    f"{origin}:{lineno}: expected 'name = value', got {raw.strip()!r}",
                    hint="BeamformIt config lines look like 'window_size = 500'",
                )
            if name in UNSUPPORTED_TOOL_OPTIONS:
                if value.strip() not in ("0", "0.0"):
                    raise UsageError(
                        f"{origin}:{lineno}: {name} = {value} is not implemented by vbeam's BeamformIt",
                        hint=f"remove the line or set {name} = 0",
                    )
                continue
            if name in IGNORED_TOOL_OPTIONS:
                LOG.info("%s:%d: tool option %s ignored (no effect on the beamformed signal)", origin, lineno, name)
                continue
            if name not in fields:
                raise UsageError(
                    f"{origin}:{lineno}: unknown BeamformIt option {name!r}",
                    hint="valid options: " + ", ".join(sorted(fields)),
                )
            kind = float if fields[name].type in ("float", "float | None") else int
            try:
                values[name] = kind(float(value)) if kind is int else float(value)
            except ValueError:
                raise UsageError(
                    f"{origin}:{lineno}: {name} = {value!r} is not a number",
                    hint=f"{name} takes {'an integer' if kind is int else 'a number'}",
                ) from None
        return dataclasses.replace(base or cls(), **values)  # type: ignore[arg-type]


#: Tool options that only steer its own files, logging or unimplemented extras left at their defaults.
IGNORED_TOOL_OPTIONS = frozenset(
    {
        "show_id", "result_dir", "channels_file", "source_dir", "config_file", "print_features",
        "print_level", "do_use_uem_file", "do_write_sph_files", "output_second_wav",
        "do_signal_quality", "do_indiv_channels",
        "delay_variance", "ovl_variance", "skew_margin", "ref_adapt_ratio", "do_output_overlap",
    }
)
#: Tool options accepted only at 0 (their features are not implemented).
UNSUPPORTED_TOOL_OPTIONS = frozenset({"do_compute_skew", "do_output_residual"})


@dataclass(frozen=True)
class BeamformItResult:
    """What BeamformIt decided; per-frame arrays have ``T`` rows and one column per channel."""

    reference: int
    gain: float
    frame_starts: np.ndarray
    delays: np.ndarray
    values: np.ndarray
    delays2: np.ndarray
    values2: np.ndarray
    local_weights: np.ndarray
    weights: np.ndarray
    noise_frames: np.ndarray
    n_samples: int
    sample_rate: int
    scroll_size_ms: int = 250
    fractional_delays: np.ndarray | None = None
    config: BeamformItConfig = field(default_factory=BeamformItConfig)

    @property
    def n_frames(self) -> int:
        return int(self.delays.shape[0])


# --------------------------------------------------------------------------- sources


class Source(Protocol):
    n: int
    fs: int
    channels: int

    def read(self, start: int, stop: int) -> np.ndarray:
        """Samples ``[start, stop)`` as float32 ``(channels, stop - start)``, zeros outside the signal."""
        ...


def _pad(block: np.ndarray, start: int, stop: int, lo: int, channels: int) -> np.ndarray:
    out = np.zeros((channels, stop - start), dtype=np.float32)
    out[:, lo - start : lo - start + block.shape[1]] = block
    return out


class _ArraySource:
    def __init__(self, x: np.ndarray, fs: int) -> None:
        self.x = np.asarray(x, dtype=np.float32)
        self.channels, self.n = self.x.shape
        self.fs = int(fs)

    def read(self, start: int, stop: int) -> np.ndarray:
        lo, hi = max(start, 0), min(stop, self.n)
        if lo == start and hi == stop:
            return self.x[:, start:stop]
        return _pad(self.x[:, lo:max(lo, hi)], start, stop, lo, self.channels)


class _FileSource:
    def __init__(self, path: str | os.PathLike[str]) -> None:
        info = audio_info(path)
        self.path = path
        self.n = int(info.frames)
        self.fs = int(info.samplerate)
        self.channels = int(info.channels)
        self.pcm16 = info.subtype == "PCM_16"
        self.float = info.subtype in ("FLOAT", "DOUBLE")

    def read(self, start: int, stop: int) -> np.ndarray:
        lo, hi = max(start, 0), min(stop, self.n)
        if hi <= lo:
            block = np.zeros((self.channels, 0), np.float32)
        elif self.pcm16:  # the same floats as libsndfile's (x / 32768), read faster as integers
            block = read_audio(self.path, lo, hi, dtype="int16")[0].astype(np.float32)
            block *= np.float32(1 / 32768)
        else:
            block = read_audio(self.path, lo, hi, dtype="float32")[0]
            if self.float:
                check_finite(block, self.path, lo, self.fs)
        if lo == start and hi == stop:
            return block
        return _pad(block, start, stop, lo, self.channels)


# --------------------------------------------------------------------------- geometry of frames


@dataclass(frozen=True)
class Framing:
    """Sample counts of the analysis: hop ``S``, window ``W``, margin ``m``, ``T`` frames."""

    scroll: int
    window: int
    margin: int
    n_frames: int

    @classmethod
    def of(cls, n: int, fs: int, config: BeamformItConfig) -> Framing:
        per_ms = fs // 1000
        scroll = config.scroll_size * per_ms
        window = config.window_size * per_ms
        margin = config.delays_margin * per_ms
        if scroll <= 0 or window <= 0:
            raise BeamformError(f"sample rate {fs} Hz is too low for BeamformIt (under 1 sample per ms)")
        if 2 * margin + 1 > fft_size(window) // 2:
            raise UsageError(
                f"delays_margin = {config.delays_margin} ms is too large for window_size = "
                f"{config.window_size} ms",
                hint="keep the margin well under the window",
            )
        n_frames = (n - window) // scroll
        if n_frames < 1:
            raise BeamformError(
                f"audio of {n} samples ({n / fs:.3f} s) is shorter than one BeamformIt window plus "
                f"one hop ({(window + scroll) / fs:.3f} s at window_size = {config.window_size} ms, "
                f"scroll_size = {config.scroll_size} ms)",
                hint="use a longer recording or a shorter --config window_size/scroll_size",
            )
        return cls(scroll, window, margin, int(n_frames))


# --------------------------------------------------------------------------- stage 1: reference


def reference_scores(src: Source, margin_ms: int) -> np.ndarray:
    """Stage 1: each channel's mean top-2 GCC-PHAT peak with all others, shape ``(C,)``.

    200 one-second pieces at ``k * floor(n / 202)``, ``k = 1..200`` (a piece
    is skipped unless ``k*floor(n/202) + 2**ceil(log2 fs) < n``; skipped
    pieces still count in the denominator).
    """
    n, fs, chans = src.n, src.fs, src.channels
    length = fs
    half = fft_size(length) // 2
    nfft = 2 * half
    margin = margin_ms * fs // 1000
    scroll = n // (REFERENCE_PIECES + 2)
    starts = [k * scroll for k in range(1, REFERENCE_PIECES + 1) if k * scroll + half < n]
    pairs = [(a, b) for a in range(chans - 1) for b in range(a + 1, chans)]
    sums = np.zeros(len(pairs))
    batch = 8
    for i in range(0, len(starts), batch):
        pieces = np.stack([src.read(s, s + length) for s in starts[i : i + batch]])  # (P, C, L)
        unit = spectra(pieces, nfft)
        ia = [a for a, _ in pairs]
        ib = [b for _, b in pairs]
        xc = gcc_phat_lags(unit[:, ia], unit[:, ib], nfft, margin)
        _, vals = nbest_peaks(xc, margin, 2)
        sums += vals.astype(np.float64).sum(axis=(0, 2))
    pair = np.zeros((chans, chans))
    for (a, b), s in zip(pairs, sums, strict=True):
        pair[a, b] = pair[b, a] = s / (2 * REFERENCE_PIECES)
    return pair.sum(axis=1) / chans


def choose_reference(scores: np.ndarray) -> int:
    """The first channel with the highest score strictly above 0 (channel 0 if none)."""
    best, best_score = 0, 0.0
    for c, s in enumerate(scores):
        if s > best_score:
            best, best_score = c, float(s)
    return best


# --------------------------------------------------------------------------- stage 2: scale


def output_gain(src: Source) -> float:
    """Stage 2: ``0.3 N / sum_c median_c``, the median of 10 s segment maxima per channel."""
    n, fs = src.n, src.fs
    seg = 10 * fs
    n_seg = 10
    if n // seg < n_seg:
        n_seg = n // seg
        if n_seg < 1:
            n_seg, seg = 1, n
    hop = n // n_seg
    maxima = []
    start = 0
    while start < n:
        block = src.read(start, min(start + seg, n))
        maxima.append(np.abs(block).max(axis=1) if block.shape[1] else np.zeros(src.channels))
        start += hop
    med = np.sort(np.stack(maxima), axis=0)[n_seg // 2]
    total = float(np.sum(med.astype(np.float64)))
    if total == 0:
        raise BeamformError("every channel is digital silence: BeamformIt's output scale is undefined")
    return 0.3 * src.channels / total


# --------------------------------------------------------------------------- stage 3: GCC N-best


def gcc_nbest(
    src: Source, reference: int, framing: Framing, nbest: int, progress: Callable[[int], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Stage 3: N-best delays ``(T, C, nbest)`` int and values float32 of every frame.

    The reference row is delays 0 and values ``[1, 0, ...]``.
    """
    S, W, m, T = framing.scroll, framing.window, framing.margin, framing.n_frames
    chans = src.channels
    nfft = fft_size(W)
    others = [c for c in range(chans) if c != reference]
    delays = np.zeros((T, chans, nbest), dtype=np.int32)
    values = np.zeros((T, chans, nbest), dtype=np.float32)
    values[:, reference, 0] = 1.0
    batch = max(1, GCC_BATCH_POINTS // nfft)
    for k0 in range(0, T, batch):
        k1 = min(T, k0 + batch)
        chunk = src.read(k0 * S, (k1 - 1) * S + W)[others + [reference]]  # the reference last
        frames = np.lib.stride_tricks.sliding_window_view(chunk, W, axis=1)[:, ::S][:, : k1 - k0]
        spec = spectra(frames, nfft, normalise=False)  # (C, B, F)
        xc = gcc_phat_lags(spec[:-1], spec[-1:], nfft, m, normalised=False)
        d, v = nbest_peaks(xc, m, nbest)  # (C-1, B, N)
        delays[k0:k1, others] = d.transpose(1, 0, 2)
        values[k0:k1, others] = v.transpose(1, 0, 2)
        if progress:
            progress(k1 - k0)
    return delays, values


# --------------------------------------------------------------------------- stage 4: noise


def noise_threshold_value(values: np.ndarray, noise_percent: float) -> float:
    """Stage 4 threshold: ``sorted(frame sums of 1-best values != 1)[int(p T / 100)] / (C - 1)``."""
    T, chans = values.shape[:2]
    sums = np.zeros(T, dtype=np.float32)
    for c in range(chans):  # float32, channel by channel, as the tool accumulates
        first = values[:, c, 0].astype(np.float32)
        sums += np.where(first != 1, first, np.float32(0))
    sums.sort()
    return float(sums[int(noise_percent * T / 100)] / np.float32(chans - 1))


def apply_noise_threshold(
    delays: np.ndarray, values: np.ndarray, threshold: float, margin: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mark channel-frames whose 1-best value is below ``threshold`` as noise.

    A noise frame takes the previous frame's (filtered) N-best delays and
    keeps its values; a noise frame 0 becomes delays ``[0, m, m, ...]`` with
    values ``[1, 0, ...]``.

    Returns:
        delays, values (copies) and the ``(T, C)`` noise mask.
    """
    noise = values[:, :, 0] < np.float32(threshold)
    delays = delays.copy()
    values = values.copy()
    first = noise[0]
    delays[0, first] = margin
    delays[0, first, 0] = 0
    values[0, first] = 0.0
    values[0, first, 0] = 1.0
    T = delays.shape[0]
    src = np.where(noise, 0, np.arange(T)[:, None])
    src = np.maximum.accumulate(src, axis=0)
    delays = np.take_along_axis(delays, src[:, :, None], axis=0)
    return delays, values, noise


# --------------------------------------------------------------------------- stage 5: Viterbi


def _transitions(d_prev: np.ndarray, d_cur: np.ndarray) -> np.ndarray:
    """``log10((M + 1 - |d_j(k) - d_i(k-1)|) / (M + 2))`` over the last two axes ``[i, j]``.

    ``d_prev``/``d_cur``: ``(..., G, N)``; M is the largest delta over the
    ``G`` group axis and all pairs.  Returns ``(..., G, N, N)``.
    """
    delta = np.abs(d_cur[..., None, :] - d_prev[..., :, None]).astype(np.float64)
    big = delta.max(axis=(-3, -2, -1), keepdims=True)
    return np.log10((big + 1 - delta) / (big + 2))


TransitionFn = Callable[[int, int], np.ndarray]
#: Frames of transition matrices built at a time (keeps the Viterbi's memory flat in T).
VITERBI_CHUNK = 256


def restricted_viterbi(
    emission: np.ndarray, transition: np.ndarray | TransitionFn, weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """The tool's decoder: a state is entered from itself or from the previous best state only.

    ``s_k(j) = max(s_{k-1}(j) + w tr[j][j], s_{k-1}(R) + w tr[R][j]) + e_k(j)``,
    ties to the self-loop, ``R`` the first best state of frame ``k - 1``.

    Args:
        emission: ``(T, G, K)`` log scores for ``G`` independent decodes of ``K`` states.
        transition: ``(T - 1, G, K, K)`` log transitions ``[from, to]`` into frames
            ``1..T-1``, or a function ``(k0, k1)`` giving those into frames ``k0..k1-1``.
        weight: transition weight.

    Returns:
        ``R (T, G)`` the best state per frame and ``F (T, G)`` the frame where
        that state's current run began (the backtrace pointers).
    """
    T, G, K = emission.shape
    fetch: TransitionFn
    if isinstance(transition, np.ndarray):
        table = transition

        def _rows(k0: int, k1: int) -> np.ndarray:
            return table[k0 - 1 : k1 - 1]

        fetch = _rows
    else:
        fetch = transition
    score = emission[0].copy()
    start = np.zeros((G, K), dtype=np.int64)
    R = np.zeros((T, G), dtype=np.int64)
    F = np.zeros((T, G), dtype=np.int64)
    g = np.arange(G)
    diag = np.arange(K)
    for k0 in range(1, T, VITERBI_CHUNK):
        k1 = min(T, k0 + VITERBI_CHUNK)
        chunk = weight * fetch(k0, k1)
        selfs = chunk[:, :, diag, diag]
        for k in range(k0, k1):
            tr = chunk[k - k0]
            best = R[k - 1]
            stay = score + selfs[k - k0]
            move = score[g, best][:, None] + tr[g, best, :]
            keep = stay >= move
            score = np.where(keep, stay, move) + emission[k]
            start = np.where(keep, start, k)
            r = np.argmax(score, axis=1)
            R[k] = r
            F[k] = start[g, r]
    return R, F


def backtrace(R: np.ndarray, F: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """The tool's backtrace through segment starts; frame 0 keeps ``previous`` when unreached.

    ``R``, ``F``, ``previous``: ``(T, G)``.  Returns the state per frame ``(T, G)``.
    """
    T, G = R.shape
    path = previous.copy()
    for gi in range(G):
        frm = int(F[T - 1, gi])
        path[frm:, gi] = R[T - 1, gi]
        while frm > 1:
            to = frm - 1
            frm = int(F[to, gi])
            path[frm : to + 1, gi] = R[to, gi]
    return path


def _nbest_emission(values: np.ndarray) -> np.ndarray:
    """``log10(v_i / sum_j v_j)``, ``-1000`` where ``v_i <= 0`` (in place on one float64 copy)."""
    v = values.astype(np.float64)
    positive = v > 0
    out = np.full(v.shape, -1000.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v /= v.sum(axis=-1, keepdims=True)
        np.log10(v, out=out, where=positive)
    return out


def viterbi_nbest(delays: np.ndarray, values: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Pass 1: per-channel Viterbi over the N-best slots, run for the 1st and the 2nd best path.

    Returns the 1st- and 2nd-best slot per frame and channel, ``(T, C)`` each.
    """
    T, chans, _ = delays.shape

    def trans(k0: int, k1: int) -> np.ndarray:
        return _transitions(delays[k0 - 1 : k1 - 1, :, None, :], delays[k0:k1, :, None, :])[:, :, 0]

    first = backtrace(*restricted_viterbi(_nbest_emission(values), trans, weight), np.zeros((T, chans), np.int64))
    zeroed = values.copy()
    np.put_along_axis(zeroed, first[:, :, None], 0.0, axis=2)
    second = backtrace(*restricted_viterbi(_nbest_emission(zeroed), trans, weight), first)
    return first, second


def reorder_nbest(
    delays: np.ndarray, values: np.ndarray, first: np.ndarray, second: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's list becomes ``[1st, 2nd, the rest in original order]`` (truncated to N)."""
    N = delays.shape[2]
    slots = np.arange(N)
    taken = (slots == first[..., None]) | (slots == second[..., None])
    rest = np.argsort(np.where(taken, N + 1, slots), axis=-1, kind="stable")[..., : N - 2]
    order = np.concatenate([first[..., None], second[..., None], rest], axis=-1)
    return np.take_along_axis(delays, order, axis=-1), np.take_along_axis(values, order, axis=-1)


def _combinations(block: int) -> np.ndarray:
    """All 2**block slot choices, channel 0 of the block the most significant bit: ``(2**block, block)``."""
    states = np.arange(1 << block)
    return (states[:, None] >> (block - 1 - np.arange(block))[None, :]) & 1


def _blocks(chans: int, max_block: int = 5) -> list[tuple[int, int]]:
    if chans <= max_block:
        return [(0, chans)]
    size = int(chans / (chans // max_block + 1))
    out, offset = [], 0
    while offset < chans:
        block = chans - offset if offset + 2 * size > chans else size
        out.append((offset, block))
        offset += block
    return out


def viterbi_joint(delays: np.ndarray, values: np.ndarray, weight: float) -> np.ndarray:
    """Pass 2: joint Viterbi over slot 0 or 1 of every channel (blocks of <= 5 channels as the tool).

    Emission ``sum_c log10(v_c[slot])`` (``v <= 0`` adds 0); transition the
    sum over channels ``0..C-2`` (the last is left out) of the N-best
    transition of the chosen slots, M over those channels and all pairs.

    Returns the chosen slot (0 or 1) per frame and channel, ``(T, C)``.
    """
    T, chans, _ = delays.shape
    logv = np.zeros(values.shape)
    np.log10(values, out=logv, where=values > 0, dtype=np.float64)
    best = np.zeros((T, chans), dtype=np.int64)
    frames = np.arange(T)
    for offset, size in _blocks(chans):
        K = 1 << size
        bits = _combinations(size)  # (K, size)
        inside = np.zeros(chans, bool)
        inside[offset : offset + size] = True
        emission = np.zeros((T, K))
        for j in range(size):
            emission += logv[:, offset + j, :][:, bits[:, j]]
        emission += np.where(inside, 0.0, logv[frames[:, None], np.arange(chans), best]).sum(axis=1)[:, None]

        def combos(
            k0: int, k1: int, bits: np.ndarray = bits, offset: int = offset, K: int = K, fixed: np.ndarray = best
        ) -> np.ndarray:
            """The state's slot per channel for frames k0..k1-1: ``(k1 - k0, K, C)``."""
            out = np.repeat(fixed[k0:k1, None, :], K, axis=1)
            out[:, :, offset : offset + bits.shape[1]] = bits[None]
            return out

        def trans(k0: int, k1: int, combos: Callable[[int, int], np.ndarray] = combos, K: int = K) -> np.ndarray:
            if chans == 1:  # a single channel leaves no channel in the transition sum
                return np.zeros((k1 - k0, 1, K, K))
            pair = _transitions(delays[k0 - 1 : k1 - 1, : chans - 1], delays[k0:k1, : chans - 1])
            cur = combos(k0, k1)[:, :, : chans - 1]  # the current frame's combinations, for both ends
            t = np.arange(k1 - k0)[:, None, None]
            out = np.zeros((k1 - k0, K, K))
            for c in range(chans - 1):
                out += pair[t, c, cur[:, :, None, c], cur[:, None, :, c]]
            return out[:, None]

        R, F = restricted_viterbi(emission[:, None], trans, weight)
        state = backtrace(R, F, np.full((T, 1), -1))[:, 0]
        # the tool writes the last frame's combination of the state back to every frame, so
        # with several blocks the channels outside this block take their last-frame slot
        chosen = combos(T - 1, T)[0][np.maximum(state, 0)]
        best = np.where((state >= 0)[:, None], chosen, best)
    return best


def select_delays(
    delays: np.ndarray, values: np.ndarray, config: BeamformItConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stage 5: (delays, values) of the chosen and of the second-best slot, ``(T, C)`` each."""
    if config.do_optimum_delays and config.do_acoustic_modelling == 1:
        first, second = viterbi_nbest(delays, values, config.trans_weight_nbest)
        delays, values = reorder_nbest(delays, values, first, second)
        slot = viterbi_joint(delays, values, config.trans_weight_multi)
    else:
        slot = np.zeros(delays.shape[:2], dtype=np.int64)
    pick = (slot != 0).astype(np.int64)[..., None]
    delays = delays.astype(np.int64, copy=False)
    d1 = np.take_along_axis(delays, pick, axis=2)[..., 0]
    v1 = np.take_along_axis(values, pick, axis=2)[..., 0]
    d2 = np.take_along_axis(delays, 1 - pick, axis=2)[..., 0]
    v2 = np.take_along_axis(values, 1 - pick, axis=2)[..., 0]
    return d1, v1, d2, v2


# --------------------------------------------------------------------------- stages 6-7: weights and sum


def local_weights(energy: np.ndarray, cross: np.ndarray, reference: int) -> tuple[np.ndarray, np.ndarray]:
    """Stage 6 per hop: local weights and the bad-frame ratios.

    Args:
        energy: ``(B, C)`` block energies (0 already replaced by 1).
        cross: ``(B, C, C)`` block inner products.
        reference: reference channel.

    Returns:
        ``l (B, C)`` local weights and ``ratio (B, C)`` = ``v_c`` over the sum
        of positive non-reference ``v`` (inf/nan where that sum is 0).
    """
    corr = np.maximum(cross / (energy[:, :, None] * energy[:, None, :]), 0.0)
    idx = np.arange(corr.shape[1])
    corr[:, idx, idx] = 0.0
    v = corr.sum(axis=2)
    pos = v > 0
    total = np.where(pos, v, 0.0).sum(axis=1)
    nonref = np.where(pos & (idx != reference)[None, :], v, 0.0).sum(axis=1)
    flat = total == 0
    v = np.where(flat[:, None], 1.0 / corr.shape[1], v)
    total = np.where(flat, 1.0, total)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = v / nonref[:, None]
    return v / total[:, None], ratio


def ramp_units(length: np.ndarray, scroll: int, total: int) -> np.ndarray:
    """The tool's gain ramp of a block of ``length`` samples, in units of the gain step.

    It starts at 0 and rises by one step after each of the first ``scroll``
    samples, holds, and falls by one step after each of the last ``scroll``
    samples of ``length``: ``[0, 1, .., S-1, S, S-1, .., 1]`` for
    ``length = 2 S``.  Shape ``(..., total)``, zero past ``length``.
    """
    i = np.arange(total)
    length = np.asarray(length)[..., None]
    up = i < scroll
    down = ~up & (i >= length - scroll)
    change = np.where(up, 1, np.where(down, -1, 0))
    units = np.concatenate([np.zeros(change.shape[:-1] + (1,), np.int64), np.cumsum(change, axis=-1)[..., :-1]], axis=-1)
    return np.where(i < length, units, 0).astype(np.float64)


class Weights:
    """Sequential weight state of stage 6 (smoothing across hops)."""

    def __init__(self, chans: int, reference: int, config: BeamformItConfig) -> None:
        self.g = np.full(chans, 1.0 / chans, dtype=np.float32)  # float in the tool
        self.reference = reference
        self.config = config
        self.chans = chans

    def step(self, local: np.ndarray, ratio: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Applied weights ``(B, C)`` of a batch of hops, in order."""
        cfg, chans = self.config, self.chans
        out = np.empty_like(local)
        bad_limit = 1.0 / (cfg.bad_frames_ratio * (chans - 1)) if chans > 1 else -np.inf
        g = self.g
        uniform = np.full(chans, 1.0 / chans, dtype=np.float32)
        for b in range(local.shape[0]):
            # computed in double, kept in float, as the tool's weights
            g = np.where(noise[b], g, (1 - WEIGHT_ALPHA) * g.astype(np.float64) + WEIGHT_ALPHA * local[b]).astype(np.float32)
            w = g.copy() if cfg.do_adapt_weights else uniform.copy()
            if cfg.do_avoid_bad_frames:
                w[ratio[b] < bad_limit] = 0.0
            total = _sequential_sum32(w)
            out[b] = w / (total if total != 0 else np.float32(1))
        self.g = g
        return out


def _sequential_sum32(w: np.ndarray) -> np.float32:
    """Left-to-right float32 sum (numpy sums short arrays that way; longer ones pairwise)."""
    if w.size < 8:
        return np.float32(w.sum(dtype=np.float32))
    total = np.float32(0)
    for value in w:
        total = np.float32(total + value)
    return total


FRACTIONAL_TAPS = 32


def _shift_blocks(blocks: np.ndarray, frac: np.ndarray, taps: int) -> np.ndarray:
    """Shift ``(..., L + 2 taps)`` blocks by fractional ``frac (...)`` samples: ``(..., L)``.

    ``y[i] = x(i + taps + frac)`` by a Hann-windowed sinc of ``2 taps + 1``
    points (linear convolution by FFT, no wrap-around).
    """
    j = np.arange(-taps, taps + 1)
    arg = j - np.asarray(frac)[..., None]
    kernel = np.sinc(arg) * (0.5 + 0.5 * np.cos(np.pi * arg / (taps + 1)))
    n_out = blocks.shape[-1] - 2 * taps
    nfft = 1 << int(np.ceil(np.log2(blocks.shape[-1] + 2 * taps)))
    spec = scipy.fft.rfft(blocks, nfft, axis=-1, workers=1) * scipy.fft.rfft(kernel[..., ::-1], nfft, axis=-1, workers=1)
    return scipy.fft.irfft(spec, nfft, axis=-1, workers=1)[..., 2 * taps : 2 * taps + n_out]


def blocks_at(src: Source, starts: np.ndarray, length: int, frac: np.ndarray | None) -> np.ndarray:
    """``(B, C, length)`` float32 blocks of channel ``c`` from ``starts[b, c]`` (zeros outside the signal).

    With ``frac`` the blocks are read at ``starts + frac`` (windowed-sinc interpolation).
    """
    pad = FRACTIONAL_TAPS if frac is not None else 0
    lo = int(starts.min()) - pad
    chunk = src.read(lo, int(starts.max()) + length + pad)
    B, C = starts.shape
    span = length + 2 * pad
    blocks = np.empty((B, C, span), dtype=np.float32)
    rel = starts - pad - lo
    for b in range(B):
        for c in range(C):
            blocks[b, c] = chunk[c, rel[b, c] : rel[b, c] + span]
    if frac is not None:
        blocks = _shift_blocks(blocks.astype(np.float64), frac, pad).astype(np.float32)
    return blocks


def sum_pass(
    src: Source,
    framing: Framing,
    reference: int,
    gain: float,
    delays: np.ndarray,
    noise: np.ndarray,
    config: BeamformItConfig,
    write: Callable[[np.ndarray], None],
    frac: np.ndarray | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Stages 6-7: weights per hop and the triangular overlap-add, written block by block.

    Hop ``k`` takes each channel's ``2 S`` samples from ``k S + d_c(k)``,
    weighs them by ``gain * w_c(k)`` times the triangle, and adds them into
    the output at ``k S``; the last hop reads to the end of the file.

    Args:
        delays: ``(T, C)`` whole-sample delays (``frac``: optional fractional parts in [0, 1)).
        write: called with consecutive float32 output pieces (``n`` samples in all).

    Returns:
        local weights and applied weights, ``(T, C)`` each.
    """
    S, T = framing.scroll, framing.n_frames
    n, chans = src.n, src.channels
    weights = Weights(chans, reference, config)
    loc_all = np.zeros((T, chans))
    w_all = np.zeros((T, chans))
    tail = np.zeros(S, dtype=np.float64)
    batch = max(1, SUM_BATCH_SAMPLES // (2 * S))
    edge = (np.arange(T)[:, None] * S + delays < 0).any(axis=1)
    edge[T - 1] = True
    k = 0
    while k < T:
        if edge[k]:
            out, loc, w = sum_edge_hop(src, framing, k, delays[k], None if frac is None else frac[k], weights,
                                       noise[k], gain)
            out[:S] += tail
            if k == T - 1:
                write(out[: n - (T - 1) * S].astype(np.float32))
            else:
                write(out[:S].astype(np.float32))
                tail = out[S : 2 * S].copy()
            loc_all[k], w_all[k] = loc, w
            k1 = k + 1
        else:
            k1 = k + 1
            while k1 < min(T, k + batch) and not edge[k1]:
                k1 += 1
            starts = np.arange(k, k1)[:, None] * S + delays[k:k1]
            blocks = blocks_at(src, starts, 2 * S, None if frac is None else frac[k:k1])
            summed, loc, w = sum_hops(blocks, weights, noise[k:k1], gain, S)
            out, tail = overlap_hops(summed, tail, S)
            write(out.reshape(-1).astype(np.float32))
            loc_all[k:k1], w_all[k:k1] = loc, w
        if progress:
            progress(k1 - k)
        k = k1
    return loc_all, w_all


def sum_hops(blocks: np.ndarray, weights: Weights, noise: np.ndarray, gain: float,
             scroll: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stages 6-7 on consecutive whole hops: their weights and their weighted, ramped sums.

    Args:
        blocks: ``(B, C, 2 S)`` float32, each channel's samples of the hop (delays applied).
        weights: the weight state (updated: the hops come in order).
        noise: ``(B, C)`` channel-frames whose weights are not updated.

    Returns:
        ``(B, 2 S)`` float64 sums (before the overlap-add, ``overlap_hops``), local and applied
        weights ``(B, C)``.
    """
    S = scroll
    cross = np.matmul(blocks, blocks.transpose(0, 2, 1)).astype(np.float64)
    energy = np.diagonal(cross, axis1=1, axis2=2).copy()
    energy[energy == 0] = 1.0
    loc, ratio = local_weights(energy, cross, weights.reference)
    w = weights.step(loc, ratio, noise)
    steps = gain_steps(gain, w, S).astype(np.float32)
    tri = ramp_units(np.array(2 * S), S, 2 * S)
    summed = np.matmul(steps[:, None, :], blocks)[:, 0].astype(np.float64) * tri
    return summed, loc, w


def overlap_hops(summed: np.ndarray, tail: np.ndarray, scroll: int) -> tuple[np.ndarray, np.ndarray]:
    """The overlap-add of consecutive hop sums ``(B, 2 S)``: the ``(B, S)`` output they complete (the
    first adds the previous hop's second half ``tail (S,)``) and the new tail."""
    S = scroll
    out = summed[:, :S].copy()
    out[0] += tail
    out[1:] += summed[:-1, S:]
    return out, summed[-1, S:].copy()


def sum_edge_hop(src: Source, framing: Framing, k: int, d: np.ndarray, frac: np.ndarray | None, weights: Weights,
                 noise: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stages 6-7 on hop ``k`` at a file edge (``edge_hop``): its sum (at least ``2 S`` samples, from
    ``k S``), local and applied weights ``(C,)``."""
    S = framing.scroll
    loc, ratio, buf, length = edge_hop(src, framing, k, d, frac, weights.reference)
    w = weights.step(loc[None], ratio[None], np.asarray(noise)[None])[0]
    units = ramp_units(length, S, buf.shape[1])
    out = np.zeros(max(buf.shape[1], 2 * S))
    out[: buf.shape[1]] = (buf * units * gain_steps(gain, w, S)[:, None]).sum(axis=0)
    return out, loc, w


def gain_steps(gain: float, w: np.ndarray, scroll: int) -> np.ndarray:
    """The per-sample gain step of each channel: ``gain * w / S`` in float32 as the tool computes it."""
    return ((np.float32(gain) * np.asarray(w, np.float32)) / np.float32(scroll)).astype(np.float64)


def edge_hop(
    src: Source, framing: Framing, k: int, d: np.ndarray, frac: np.ndarray | None, reference: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A hop at a file edge, read exactly as the tool reads it.

    A block starting before sample 0 gets leading zeros, and its energy and
    cross-products still use only the first ``R`` buffer samples (``R`` the
    number of samples read); the last hop reads to the end of the file.

    Returns:
        local weights ``(C,)``, bad-frame ratios ``(C,)``, the buffers
        ``(C, L)`` and each channel's block length ``(C,)``.
    """
    S, T = framing.scroll, framing.n_frames
    n, chans = src.n, src.channels
    start = k * S + d
    lead = np.maximum(0, -start)
    begin = np.maximum(start, 0)
    read = (n - begin) if k == T - 1 else np.minimum(2 * S - lead, n - begin)
    read = np.maximum(read, 0)
    length = read + lead
    buf = np.zeros((chans, int(length.max())), dtype=np.float64)
    for c in range(chans):
        if read[c] == 0:
            continue
        if frac is None:
            piece = src.read(int(begin[c]), int(begin[c] + read[c]))[c]
        else:
            taps = FRACTIONAL_TAPS
            raw = src.read(int(begin[c]) - taps, int(begin[c] + read[c]) + taps)[c].astype(np.float64)
            piece = _shift_blocks(raw, np.asarray(frac[c]), taps)
        buf[c, lead[c] : lead[c] + read[c]] = piece
    energy = np.array([np.dot(buf[c, : read[c]], buf[c, : read[c]]) for c in range(chans)])
    energy[energy == 0] = 1.0
    cross = np.zeros((chans, chans))
    for a in range(chans):
        for b in range(chans):
            both = int(min(read[a], read[b]))
            cross[a, b] = np.dot(buf[a, :both], buf[b, :both])
    loc, ratio = local_weights(energy[None], cross[None], reference)
    return loc[0], ratio[0], buf, length


# --------------------------------------------------------------------------- the whole tool


def hop_delays(arrival: np.ndarray, reference: int, fractional: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """B+AOI: the hops' delays from arrival delays ``(T, C)`` (samples): relative to the ``reference``
    channel, rounded to whole samples, or (``fractional``) whole parts and fractional parts in [0, 1)."""
    rel = arrival - arrival[:, reference : reference + 1]
    if fractional:
        whole = np.floor(rel).astype(np.int64)
        return whole, rel - whole
    return np.rint(rel).astype(np.int64), None


def _run(
    src: Source,
    config: BeamformItConfig,
    write: Callable[[np.ndarray], None],
    delays_fn: DelaysFn | None,
    fractional: bool,
    progress: Progress | None,
    gain: float | None = None,
) -> BeamformItResult:
    n, fs, chans = src.n, src.fs, src.channels
    framing = Framing.of(n, fs, config)
    S, W, T = framing.scroll, framing.window, framing.n_frames
    total_work = 2 * T + 1
    done = [0]

    def tick(count: int) -> None:
        done[0] += count
        if progress:
            progress(done[0], total_work)

    if config.reference_channel is not None and config.reference_channel >= chans:
        raise UsageError(
            f"reference_channel = {config.reference_channel} but the audio has {chans} channels",
            hint=f"use 0..{chans - 1} (0-based)",
        )
    if config.do_compute_reference == 1 and chans > 1:
        reference = choose_reference(reference_scores(src, config.delays_margin))
    else:
        reference = config.reference_channel or 0
    LOG.info("BeamformIt reference channel %d (0-based)", reference)
    if gain is None:
        gain = output_gain(src)
    tick(1)
    nb = config.nbest_amount
    frac: np.ndarray | None = None
    if delays_fn is not None:
        centres = np.arange(T) * S + W // 2
        arrival = np.asarray(delays_fn(centres), dtype=np.float64)
        if arrival.shape != (T, chans):
            raise BeamformError(
                f"delays_fn returned shape {arrival.shape}, expected ({T}, {chans}) (frames, channels)"
            )
        if not np.all(np.isfinite(arrival)):
            raise BeamformError("delays_fn returned non-finite delays (NaN or inf)")
        d1, frac = hop_delays(arrival, reference, fractional)
        v1 = np.zeros((T, chans), np.float32)
        d2, v2 = d1.copy(), v1.copy()
        noise = np.zeros((T, chans), dtype=bool)
        tick(T)
    else:
        delays, values = gcc_nbest(src, reference, framing, nb, tick if chans > 1 else None)
        if chans == 1:
            tick(T)
        noise = np.zeros((T, chans), dtype=bool)
        if config.do_optimum_delays and config.do_noise_threshold and chans > 1:
            thr = (
                noise_threshold_value(values, config.noise_percent)
                if config.do_noise_threshold == 1
                else config.min_xcorr
            )
            LOG.info("BeamformIt noise threshold %.6f", thr)
            delays, values, noise = apply_noise_threshold(delays, values, thr, framing.margin)
        d1, v1, d2, v2 = select_delays(delays, values, config)
    loc, w = sum_pass(src, framing, reference, gain, d1, noise, config, write, frac, tick)
    return BeamformItResult(
        reference=reference,
        gain=gain,
        frame_starts=np.arange(T, dtype=np.int64) * S,
        delays=d1,
        values=v1,
        delays2=d2,
        values2=v2,
        local_weights=loc,
        weights=w,
        noise_frames=noise,
        n_samples=n,
        sample_rate=fs,
        scroll_size_ms=config.scroll_size,
        fractional_delays=(d1 + frac) if frac is not None else None,
        config=config,
    )


def beamformit_array(
    x: np.ndarray,
    fs: int,
    config: BeamformItConfig = BeamformItConfig(),  # noqa: B008
    *,
    delays_fn: DelaysFn | None = None,
    fractional: bool = False,
    gain: float | None = None,
) -> tuple[np.ndarray, BeamformItResult]:
    """BeamformIt on an in-memory ``(C, S)`` signal; returns the ``(S,)`` output and the decisions.

    ``gain``: the output scale (None: the tool's, ``output_gain``, from the whole signal)."""
    sig = np.asarray(x)
    if sig.ndim != 2:
        raise BeamformError(f"expected a (channels, samples) signal, got shape {sig.shape}")
    pieces: list[np.ndarray] = []
    result = _run(_ArraySource(sig, fs), config, pieces.append, delays_fn, fractional, None, gain)
    return np.concatenate(pieces).astype(np.float64), result


def output_subtype(config: BeamformItConfig, input_subtype: str, requested: str | None = None) -> str:
    """The sample format of the output: ``requested`` (``--format``) or the tool's ``output_format``
    (default 0: the input's ``input_subtype``); both given and different is a ``UsageError``."""
    tool = OUTPUT_FORMATS[config.output_format or 0] or input_subtype
    if requested is None:
        return tool
    if config.output_format is not None and requested != tool:
        raise UsageError(
            f"the output format {requested} contradicts the BeamformIt config's output_format = "
            f"{config.output_format} ({tool})",
            hint="drop --format, or the output_format line of the config file",
        )
    return requested


def tool_pcm16(x: np.ndarray) -> np.ndarray:
    """16-bit samples of float ``x`` as the tool's writer makes them: ``32767 x`` in float32, rounded
    to the nearest integer (ties to even).  The tool does not clip (a sample beyond full scale wraps
    around); vbeam clips it to -32768..32767."""
    scaled = np.float32(32767.0) * np.asarray(x, dtype=np.float32)
    return np.clip(np.rint(scaled), -32768, 32767).astype(np.int16)


def beamformit(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    config: BeamformItConfig = BeamformItConfig(),  # noqa: B008
    *,
    subtype: str = "PCM_16",
    overwrite: bool = False,
    delays_fn: DelaysFn | None = None,
    fractional: bool = False,
    progress: Progress | None = None,
    gain: float | None = None,
) -> BeamformItResult:
    """BeamformIt on a multichannel audio file, writing the mono output ``dst`` atomically (``gain``: as
    ``beamformit_array``)."""
    source = _FileSource(src)
    check_writable(Path(dst), overwrite)
    with audio_writer(dst, source.fs, 1, subtype, overwrite) as handle:
        def write(piece: np.ndarray) -> None:
            handle.write(tool_pcm16(piece) if subtype == "PCM_16" else piece)

        result = _run(source, config, write, delays_fn, fractional, progress, gain)
    return result


# --------------------------------------------------------------------------- the tool's text files


def _del_lines(result: BeamformItResult, delays: np.ndarray, values: np.ndarray) -> list[str]:
    T = result.n_frames
    per_ms = result.sample_rate // 1000
    scroll = result.scroll_size_ms * per_ms
    cfg = result.config
    # padded (do_delays_padding) by repeating the last frame up to the file's hops + extra_delays_padding
    total = max(T, result.n_samples // scroll + cfg.extra_delays_padding) if cfg.do_delays_padding else T
    lines = []
    for k in range(total):
        row = min(k, T - 1)
        body = "".join(f" {int(d)} {float(v):f} " for d, v in zip(delays[row], values[row].astype(np.float32), strict=True))
        lines.append(f"{result.scroll_size_ms * k} ->{body}\n")
    return lines


def format_del(result: BeamformItResult, second: bool = False) -> str:
    """The ``.del`` (or ``.del2``) text: ``<ms> ->`` then `` <delay> <value> `` per channel, padded."""
    if second:
        return "".join(_del_lines(result, result.delays2, result.values2))
    return "".join(_del_lines(result, result.delays, result.values))


def format_weat(result: BeamformItResult) -> str:
    """The ``.weat`` text: ``0 <hop> `` then ``<local weight %.4f> `` per channel."""
    return "".join(
        f"0 {k} " + "".join(f"{w:.4f} " for w in row) + "\n" for k, row in enumerate(result.local_weights)
    )


def write_tool_files(result: BeamformItResult, stem: str | os.PathLike[str], overwrite: bool = False) -> list[Path]:
    """Write ``<stem>.del``, ``.del2``, ``.weat`` and (empty) ``.info`` in the tool's formats, atomically."""
    base = Path(stem)
    texts = {
        ".del": format_del(result),
        ".del2": format_del(result, second=True),
        ".weat": format_weat(result),
        ".info": "",
    }
    paths = [base.with_name(base.name + ext) for ext in texts]
    for path in paths:
        check_writable(path, overwrite)
    for path, text in zip(paths, texts.values(), strict=True):
        with atomic_open(path, "w", overwrite) as handle:
            handle.write(text)  # type: ignore[arg-type]
    return paths
