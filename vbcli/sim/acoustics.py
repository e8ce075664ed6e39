"""Time-varying room acoustics for static loudspeakers and a moving microphone array.

Model (``docs/simulation.md``, "Acoustics"):

* pyroomacoustics' image-source model of a shoebox (absorption and maximum
  order from the RT60 by inverse Sabine) gives, once per static source, every
  image source with its reflection damping.
* **Early part** (``t < early_s``, default 50 ms: the direct sound and the
  first reflections): exact for every pose.  The images arriving before
  ``early_s`` are kept per source; for a pose the arrival times and
  amplitudes to the 4 microphones are recomputed and rendered with
  pyroomacoustics' fractional-delay RIR builder.  Responses are cached on a
  pose grid (base x in ``grid_x_m`` steps, head pan in ``grid_pan_deg`` steps).
* **Late part** (``t >= early_s``): the full-order image-source response at
  a few anchor poses along the path (default P1, P2, P3, head pan 0), shared
  by the poses between them with power-complementary weights (the late tails
  of two poses are nearly uncorrelated, so their powers add).
* Early and late are split with a complementary 2.5 ms raised-cosine ramp.
* The early response is switched every ``block`` samples (32 ms: at 0.45 m/s
  the array moves 1.4 cm per block) and the outputs of neighbouring blocks
  are cross-faded with complementary sin^2 windows (overlap-add, hop =
  ``block``).

All signals are ``(channels, samples)`` float64 at ``fs``; times in samples.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyroomacoustics as pra
from pyroomacoustics import libroom
from scipy import fft as sfft

from vbcli.errors import SimulationError

FDL = 81  # pyroomacoustics' fractional delay filter length (samples)
_FDL2 = FDL // 2


def sabine(rt60_s: float, room: tuple[float, float, float]) -> tuple[float, int]:
    """Energy absorption coefficient and full image-source order for an RT60 (pyroomacoustics.inverse_sabine)."""
    try:
        absorption, max_order = pra.inverse_sabine(rt60_s, list(room))
    except ValueError as exc:
        raise SimulationError(f"RT60 {rt60_s} s is not possible in a {room} m room: {exc}",
                              hint="ask for a longer --rt60") from exc
    return float(absorption), int(max_order)


@dataclass
class ImageSet:
    """Image sources of one static source: positions ``(3, n)`` and damping ``(n,)``."""

    positions: np.ndarray
    damping: np.ndarray


@functools.lru_cache(maxsize=8)
def _images(room: tuple[float, float, float], max_order: int, source: tuple[float, float, float],
            fs: int) -> tuple[np.ndarray, np.ndarray]:
    """Image positions ``(3, n)`` and reflection orders ``(n,)`` (pyroomacoustics ISM; read-only, cached)."""
    shoebox = pra.ShoeBox(list(room), fs=fs, materials=pra.Material(0.5), max_order=max_order)
    shoebox.add_source(list(source))
    # a microphone is needed for the model's visibility pass; all images of a shoebox are visible
    shoebox.add_microphone(np.array([room[0] / 2, room[1] / 2, room[2] / 2]))
    shoebox.image_source_model()
    src = shoebox.sources[0]
    positions = np.array(src.images, float)
    orders = np.array(src.orders, float)
    positions.setflags(write=False)
    orders.setflags(write=False)
    return positions, orders


def image_sources(room: tuple[float, float, float], rt60_s: float, source: tuple[float, float, float],
                  max_order: int | None = None, fs: int = 16000, absorption: float | None = None) -> ImageSet:
    """All image sources of ``source`` up to ``max_order`` (default: inverse Sabine's order for ``rt60_s``).

    All six surfaces have the energy absorption ``absorption`` (default: inverse Sabine's), so an
    image of reflection order ``n`` has the damping ``sqrt(1 - absorption) ** n``.
    """
    sab_absorption, order = sabine(rt60_s, room)
    alpha = sab_absorption if absorption is None else absorption
    positions, orders = _images(room, order if max_order is None else max_order, source, fs)
    return ImageSet(positions, np.sqrt(1.0 - alpha) ** orders)


def lattice_images(room: tuple[float, float, float], source: np.ndarray, max_order: int,
                   absorption: float) -> ImageSet:
    """The shoebox image sources up to ``max_order`` from the mirror lattice directly (numpy).

    Image ``(i, j, k)`` sits at ``i L + s`` (``i`` even) or ``(i + 1) L - s`` (``i`` odd) along each
    axis, with ``|i| + |j| + |k|`` reflections: the same set as pyroomacoustics' ISM (tested), cheap
    enough to redo for a source that moves with the robot.
    """
    size = np.asarray(room, float)[:, None]
    src = np.asarray(source, float)[:, None]
    r = np.arange(-max_order, max_order + 1)
    i, j, k = np.meshgrid(r, r, r, indexing="ij")
    keep = np.abs(i) + np.abs(j) + np.abs(k) <= max_order
    idx = np.stack([i[keep], j[keep], k[keep]])
    positions = np.where(idx % 2 == 0, idx * size + src, (idx + 1) * size - src)
    return ImageSet(positions, np.sqrt(1.0 - absorption) ** np.abs(idx).sum(axis=0))


def decay_time_s(h: np.ndarray, fs: int, lo_db: float = -5.0, hi_db: float = -35.0) -> float:
    """T30 (s): reverberation time from a line fit of the Schroeder decay between -5 and -35 dB."""
    e = np.cumsum(h[::-1] ** 2)[::-1]
    edc = 10 * np.log10(np.maximum(e / e[0], 1e-30))
    sel = (edc <= lo_db) & (edc >= hi_db)
    t = np.arange(len(h)) / fs
    slope = np.polyfit(t[sel], edc[sel], 1)[0]
    return float(-60.0 / slope)


@functools.lru_cache(maxsize=8)
def calibrated_absorption(room: tuple[float, float, float], rt60_s: float, source: tuple[float, float, float],
                          mic: tuple[float, float, float], fs: int = 16000) -> float:
    """Energy absorption for which the image-source response ``source -> mic`` has T30 = ``rt60_s``.

    Inverse Sabine's absorption gives a longer T30 in a specular shoebox (0.76 s for 0.5 s in the
    8 x 6 x 3 m room; shorter below about 0.25 s): the absorption is bisected instead (14 steps).
    """
    sab, _ = sabine(rt60_s, room)
    lo, hi = max(0.01, 0.3 * sab), min(0.99, 3.0 * sab)  # T30 falls monotonically with the absorption
    m = np.array([mic], float)
    length = int(2.0 * rt60_s * fs)
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        h = build_rirs(image_sources(room, rt60_s, source, fs=fs, absorption=mid), m, fs, length)[0]
        if decay_time_s(h, fs) > rt60_s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def build_rirs(images: ImageSet, mics: np.ndarray, fs: int, length: int, c: float = 343.0) -> np.ndarray:
    """Impulse responses ``(n_mics, length)`` from ``images`` to ``mics`` ``(n_mics, 3)``.

    Sample 0 is emission time (the builder's fractional-delay offset is removed).
    Amplitude = damping / distance (pyroomacoustics' convention, 1 at 1 m).
    """
    out = np.zeros((mics.shape[0], length))
    for m, mic in enumerate(mics):
        dist = np.sqrt(np.sum((images.positions - mic[:, None]) ** 2, axis=0))
        t = dist / c
        keep = t * fs < length + _FDL2
        buf = np.zeros(length + 2 * FDL + 2, dtype=np.float32)
        if np.any(keep):
            libroom.rir_builder(buf, (t[keep] + _FDL2 / fs).astype(np.float32),
                                (images.damping[keep] / dist[keep]).astype(np.float32),
                                fs, FDL, pra.constants.get("sinc_lut_granularity"), 1)
        out[m] = buf[_FDL2:_FDL2 + length]
    return out


def split_ramp(length: int, split: int, ramp: int) -> np.ndarray:
    """Weight of the late part (0 before ``split``, 1 after, raised cosine over ``ramp`` samples)."""
    w = np.zeros(length)
    start = max(split - ramp // 2, 0)
    n = np.arange(length)
    inside = (n >= start) & (n < start + ramp)
    w[inside] = 0.5 - 0.5 * np.cos(np.pi * (n[inside] - start + 0.5) / ramp)
    w[n >= start + ramp] = 1.0
    return w


class SourceAcoustics:
    """One static source: exact early responses per pose (cached) and late anchor responses."""

    def __init__(self, room: tuple[float, float, float], rt60_s: float, source: tuple[float, float, float],
                 anchors: list[np.ndarray], fs: int, block: int, early_s: float = 0.05,
                 late_s: float | None = None, c: float = 343.0, cache_size: int = 1024,
                 absorption: float | None = None, direct_mic: int | None = None) -> None:
        self.fs = fs
        self.direct_mic = direct_mic
        self.c = c
        self.block = block
        self.source = np.asarray(source, float)
        full = image_sources(room, rt60_s, source, fs=fs, absorption=absorption)
        dist_src = np.linalg.norm(full.positions - self.source[:, None], axis=0)
        room_diag = float(np.linalg.norm(room))
        self.split = int(round(early_s * fs))
        self.ramp = int(round(0.0025 * fs))
        self.early_len = self.split + self.ramp
        # images that can arrive before the end of the early part at any pose inside the room
        near = dist_src <= self.early_len / fs * c + room_diag
        self.early_images = ImageSet(full.positions[:, near], full.damping[near])
        late_len = int(round((late_s if late_s is not None else rt60_s + 0.05) * fs))
        self.late_len = max(late_len, self.early_len + 64)
        w_late = split_ramp(self.late_len, self.split, self.ramp)
        self.w_early = 1.0 - w_late[: self.early_len]
        self.late = [build_rirs(full, a, fs, self.late_len, c) * w_late for a in anchors]
        self.nfft = sfft.next_fast_len(self.early_len + 2 * block - 1, real=True)
        self._cache: OrderedDict[tuple[int, ...], np.ndarray] = OrderedDict()
        self.cache_size = cache_size
        self.hits = 0
        self.misses = 0

    def early_rirs(self, mics: np.ndarray) -> np.ndarray:
        """Early responses ``(n_mics, early_len)``; with ``direct_mic`` one row more, last: the direct
        path alone (no reflection) to microphone ``direct_mic``."""
        early = build_rirs(self.early_images, mics, self.fs, self.early_len, self.c) * self.w_early
        if self.direct_mic is None:
            return early
        direct = ImageSet(self.source[:, None], np.ones(1))
        path = build_rirs(direct, mics[self.direct_mic][None], self.fs, self.early_len, self.c) * self.w_early
        return np.vstack([early, path])

    def early_spectrum(self, key: tuple[int, ...], mics_fn: Callable[[], np.ndarray]) -> np.ndarray:
        """``rfft`` of the early responses for a grid pose, ``(n_mics, nfft//2+1)``, cached (LRU)."""
        return self._cached(key, lambda: self.early_rirs(mics_fn()))

    def _cached(self, key: tuple[int, ...], build: Callable[[], np.ndarray]) -> np.ndarray:
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            self.hits += 1
            return hit
        self.misses += 1
        spec = sfft.rfft(build(), self.nfft, axis=-1).astype(np.complex64)
        self._cache[key] = spec
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return spec


class MovingSourceAcoustics(SourceAcoustics):
    """A source carried by the robot (its body noise): the early part is rebuilt per pose from the
    lattice images of the source's current position; the late part is one response at a reference pose."""

    def __init__(self, room: tuple[float, float, float], absorption: float, late_full: np.ndarray, fs: int,
                 block: int, early_s: float = 0.05, c: float = 343.0, cache_size: int = 1024) -> None:
        self.fs = fs
        self.c = c
        self.block = block
        self.room = room
        self.absorption = absorption
        self.split = int(round(early_s * fs))
        self.ramp = int(round(0.0025 * fs))
        self.early_len = self.split + self.ramp
        self.late_len = late_full.shape[1]
        w_late = split_ramp(self.late_len, self.split, self.ramp)
        self.w_early = 1.0 - w_late[: self.early_len]
        self.late = [late_full * w_late]
        # L1 order 10 reaches beyond 50 ms + 2.5 ms (18 m) in any direction of this room size
        self.max_order = max(4, int(math.ceil(self.early_len / fs * c / min(room))) + 4)
        self.nfft = sfft.next_fast_len(self.early_len + 2 * block - 1, real=True)
        self._cache = OrderedDict()
        self.cache_size = cache_size
        self.hits = 0
        self.misses = 0

    def early_rirs_from(self, mics: np.ndarray, source: np.ndarray) -> np.ndarray:
        images = lattice_images(self.room, source, self.max_order, self.absorption)
        return build_rirs(images, mics, self.fs, self.early_len, self.c) * self.w_early

    def early_spectrum(self, key: tuple[int, ...], mics_fn: Callable[[], np.ndarray]) -> np.ndarray:
        """As ``SourceAcoustics.early_spectrum``; ``mics_fn`` returns ``(n_mics + 1, 3)``: mics, then the source."""
        def build() -> np.ndarray:
            both = mics_fn()
            return self.early_rirs_from(both[:-1], both[-1])
        return self._cached(key, build)


class TimeVaryingEarly:
    """Streaming block convolution with per-block responses cross-faded by sin^2 windows.

    Output ``y(t) = sum_b w(t - c_b) (h_b * x)(t)`` with block centres
    ``c_b = b * block`` and ``w`` a sin^2 window of length ``2 * block`` whose
    shifts by ``block`` sum to one.
    """

    def __init__(self, n_mics: int, early_len: int, block: int, nfft: int) -> None:
        self.block = block
        self.early_len = early_len
        self.nfft = nfft
        n = np.arange(2 * block)
        self.window = np.sin(np.pi * (n + 0.5) / (2 * block)) ** 2
        self.n_mics = n_mics

    def block_output(self, x_seg: np.ndarray, spec: np.ndarray) -> np.ndarray:
        """Windowed output on ``[c - block, c + block)`` from ``x`` on ``[c - block - early_len + 1, c + block)``."""
        X = sfft.rfft(x_seg, self.nfft)
        y = sfft.irfft(spec * X[None, :], self.nfft, axis=-1)
        lo = self.early_len - 1
        return y[:, lo:lo + 2 * self.block] * self.window


class StreamingFIR:
    """Overlap-add FFT convolution of a mono input with ``(n_out, L)`` filters, block by block."""

    def __init__(self, filters: np.ndarray, block: int) -> None:
        self.block = block
        self.taps = filters.shape[1]
        self.nfft = sfft.next_fast_len(block + self.taps - 1, real=True)
        self.spec = sfft.rfft(filters, self.nfft, axis=-1)
        self.carry = np.zeros((filters.shape[0], self.nfft - block))

    def process(self, x: np.ndarray) -> np.ndarray:
        """``x`` of exactly ``block`` samples -> ``(n_out, block)``."""
        y = sfft.irfft(self.spec * sfft.rfft(x, self.nfft)[None, :], self.nfft, axis=-1)
        y[:, : self.carry.shape[1]] += self.carry
        out = y[:, : self.block].copy()
        self.carry = y[:, self.block:].copy()
        return out


def anchor_weights(dx: np.ndarray, anchors_dx: np.ndarray) -> np.ndarray:
    """Power-complementary weights ``(n_anchors, n)`` of the late anchors along the path."""
    dx = np.asarray(dx, float)
    n = len(anchors_dx)
    if n == 1:
        return np.ones((1, dx.size))
    pos = np.interp(dx, anchors_dx, np.arange(n))
    w = np.zeros((n, dx.size))
    i = np.clip(np.floor(pos).astype(int), 0, n - 2)
    f = pos - i
    cols = np.arange(dx.size)
    w[i, cols] = np.cos(0.5 * math.pi * f)
    w[i + 1, cols] += np.sin(0.5 * math.pi * f)
    return w
