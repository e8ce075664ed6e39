"""Noise material: restaurant noise for the noise loudspeakers and the robot's own noise.

Restaurant noise (one independent realisation per loudspeaker) = babble of
overlapping talkers (speech material, each talker a loop with its own offset
and speaking rate) with a slowly varying crowd level, plus dishes and cutlery
transients (clusters of damped high-frequency modes at Poisson times), plus
ventilation (smooth low-pass broadband noise).  Everything is a *stateless*
function of the absolute sample range, so blocks can be rendered in any order.

Robot noise: fans (constant broadband + blade-pass tones), motor whine whose
pitch and level follow the base speed, wheel rumble (low-frequency noise
scaled by speed) and a quieter head-motor whine following the pan rate.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

FS = 16000


def _shaped_loop(rng: np.random.Generator, n: int, shape) -> np.ndarray:  # type: ignore[no-untyped-def]
    """A seamless loop of Gaussian noise with amplitude spectrum ``shape(f_hz)``, unit RMS."""
    spec = rng.standard_normal(n // 2 + 1) + 1j * rng.standard_normal(n // 2 + 1)
    f = np.fft.rfftfreq(n, 1 / FS)
    x = np.fft.irfft(spec * shape(f), n)
    return x / np.sqrt(np.mean(x**2))


def _take_loop(loop: np.ndarray, start: int, n: int) -> np.ndarray:
    idx = (start + np.arange(n)) % len(loop)
    return loop[idx]


@dataclass(frozen=True)
class Event:
    """A dish or cutlery hit: its parameters only; the waveform is synthesised when rendered."""

    start: int  # sample index
    length: int
    freqs_hz: tuple[float, ...]
    taus_s: tuple[float, ...]
    amps: tuple[float, ...]
    phases: tuple[float, ...]
    gain: float
    click_seed: int

    def wave(self) -> np.ndarray:
        tt = np.arange(self.length) / FS
        w = np.zeros(self.length)
        for f0, tau, a, ph in zip(self.freqs_hz, self.taus_s, self.amps, self.phases, strict=True):
            w += a * np.sin(2 * math.pi * f0 * tt + ph) * np.exp(-tt / tau)
        n = min(48, self.length)
        w[:n] += 1.5 * np.random.default_rng(self.click_seed).standard_normal(n) * np.hanning(n)
        return w * self.gain


class RestaurantNoise:
    """One loudspeaker's restaurant noise, unit-ish RMS; ``render(start, n)`` is stateless."""

    def __init__(self, rng: np.random.Generator, voices: list[np.ndarray], duration_s: float,
                 talkers: int = 8, loop_s: float = 24.0) -> None:
        n_loop = int(loop_s * FS)
        babble = np.zeros(n_loop)
        for k in range(talkers):
            stream: list[np.ndarray] = []
            total = 0
            while total < n_loop:
                v = voices[int(rng.integers(len(voices)))]
                rate = float(rng.uniform(0.88, 1.12))  # speaking rate / pitch variation between talkers
                up, down = int(round(100 * rate)), 100
                v = sps.resample_poly(v, down, up)
                gap = np.zeros(int(rng.uniform(0.1, 0.8) * FS))
                stream += [v * 10 ** (rng.uniform(-4, 4) / 20), gap]
                total += len(v) + len(gap)
            talker = np.concatenate(stream)[:n_loop]
            babble += np.roll(talker, int(rng.integers(n_loop))) * (0.6 if k % 3 == 2 else 1.0)
            del talker
        babble /= np.sqrt(np.mean(babble**2))
        self.babble = babble
        self.babble_offset = int(rng.integers(n_loop))
        self.vent = _shaped_loop(rng, int(10 * FS), lambda f: 1 / np.sqrt(1 + (f / 300.0) ** 2) / (1 + (f / 3000.0) ** 4))
        # crowd level: a few slow sinusoids, +-4 dB
        self.mod_f = rng.uniform(0.02, 0.15, 3)
        self.mod_p = rng.uniform(0, 2 * math.pi, 3)
        self.events = self._dishes(rng, duration_s)
        self.starts = [ev.start for ev in self.events]

    @staticmethod
    def _dishes(rng: np.random.Generator, duration_s: float, rate_hz: float = 1.2) -> list[Event]:
        events: list[Event] = []
        t = float(rng.exponential(1 / rate_hz))
        while t < duration_s:
            n = int(rng.uniform(0.08, 0.25) * FS)
            k = int(rng.integers(3, 7))
            events.append(Event(
                int(t * FS), n, tuple(rng.uniform(1800, 7500, k)), tuple(rng.uniform(0.012, 0.08, k)),
                tuple(rng.uniform(0.3, 1.0, k)), tuple(rng.uniform(0, 6.3, k)),
                float(10 ** (rng.uniform(-14, 6) / 20) * 1.2), int(rng.integers(2**31)),
            ))
            if rng.random() < 0.3:  # cutlery: a quick second hit
                t += float(rng.uniform(0.05, 0.2))
            else:
                t += float(rng.exponential(1 / rate_hz))
        return events

    def render(self, start: int, n: int) -> np.ndarray:
        t = (start + np.arange(n)) / FS
        level_db = 4.0 * np.sum(np.sin(2 * math.pi * self.mod_f[:, None] * t[None, :] + self.mod_p[:, None]), axis=0) / 3
        out = _take_loop(self.babble, start + self.babble_offset, n) * 10 ** (level_db / 20)
        out += 0.25 * _take_loop(self.vent, start, n)
        end = start + n
        first = bisect.bisect_left(self.starts, start - FS)  # events last < 1 s
        for ev in self.events[first:]:
            if ev.start >= end:
                break
            stop = ev.start + ev.length
            if stop <= start:
                continue
            a, b = max(start, ev.start), min(end, stop)
            out[a - start:b - start] += ev.wave()[a - ev.start:b - ev.start]
        return out


class RobotNoise:
    """The robot's own noise at its body, streamed in order (the whine phase is a state).

    ``render(speed, pan_rate)`` takes per-sample |base speed| (m/s) and |pan rate|
    (rad/s); output is scaled so that fans alone have unit RMS times ``fan_gain``
    and the motion parts at ``vmax`` have unit RMS times ``motion_gain``.
    """

    def __init__(self, rng: np.random.Generator, vmax: float, pan_rate_max: float,
                 fan_gain: float = 1.0, motion_gain: float = 1.0) -> None:
        self.vmax = vmax
        self.pan_rate_max = pan_rate_max
        self.fan_gain = fan_gain
        self.motion_gain = motion_gain
        n = int(8 * FS)
        t = np.arange(n) / FS
        fan = _shaped_loop(rng, n, lambda f: 1 / (1 + (f / 1200.0) ** 2))
        fan += 0.5 * np.sin(2 * math.pi * 125.0 * t) + 0.25 * np.sin(2 * math.pi * 250.0 * t + 1.0)  # blade pass (loop-periodic: 8 s)
        self.fan = fan / np.sqrt(np.mean(fan**2))
        self.rumble = _shaped_loop(rng, n, lambda f: 1 / (1 + (f / 120.0) ** 4))
        self.pos = 0
        self.phase_base = 0.0
        self.phase_head = 0.0

    def render(self, speed: np.ndarray, pan_rate: np.ndarray) -> np.ndarray:
        n = len(speed)
        s = np.clip(np.abs(speed) / self.vmax, 0.0, 1.5)
        h = np.clip(np.abs(pan_rate) / self.pan_rate_max, 0.0, 1.5)
        f_base = 220.0 + 1100.0 * s  # motor whine pitch follows wheel speed
        ph = self.phase_base + 2 * math.pi * np.cumsum(f_base) / FS
        self.phase_base = float(ph[-1] % (2 * math.pi))
        whine = (np.sin(ph) + 0.5 * np.sin(2 * ph)) / math.sqrt(0.625)
        f_head = 700.0 + 1800.0 * h
        pj = self.phase_head + 2 * math.pi * np.cumsum(f_head) / FS
        self.phase_head = float(pj[-1] % (2 * math.pi))
        head = np.sin(pj) * math.sqrt(2)
        rumble = _take_loop(self.rumble, self.pos, n)
        fan = _take_loop(self.fan, self.pos, n)
        self.pos += n
        motion = (0.6 * s * whine + 0.8 * s * rumble + 0.35 * h * head) / math.sqrt(0.36 + 0.64)
        return self.fan_gain * fan + self.motion_gain * motion
