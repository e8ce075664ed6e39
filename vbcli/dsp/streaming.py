"""The offline beamformers run block by block: a growing AOI timeline and a steered block stream.

``AoiFeed`` is the AOI timeline while it is being made (rows arrive in
time order, from the tracker); it answers ``AoiTrack.at`` for a sample
only once no later row can change the answer: the angle at sample ``s``
depends on the rows up to ``s`` and on the first row after it (interpolated
toward it when it is usable, held when it is lost), so ``s`` is final once
a row later than ``s`` has arrived (``resolved``).  Rows no query needs
any more are dropped, so memory stays flat.

``SteeredStream`` is a method of ``vbcli.dsp.methods`` (``ds``,
``ds-aoi``, ``mvdr-aoi`` on a ``FrameStream``, ``beamformit-aoi`` on a
``BeamformItStream``): it processes a frame once
its input is complete *and* its steering is final, so a recording fed
through it in blocks of any size gives the offline beam sample for
sample (``beamformit-aoi``: with its live choices of reference channel and
gain, and but for its last hops, see ``vbcli.dsp.beamformit_stream``).  A steering that stays unknown (no frames, a lost camera) would
hold the beam back for ever: after ``max_wait`` samples of audio beyond the
last final steering, frames are steered with what is known (the last
angle carried on at the last two rows' rate for up to two row intervals,
or ``LostPolicy.blend_to_deg`` before any row), and counted in
``forced_frames``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vbcli.dsp.aoi import AoiTrack, LostPolicy
from vbcli.dsp.ola import BlockStream
from vbcli.errors import BeamformError
from vbcli.geometry import ArrayGeometry, planar_delays

AHEAD_ROWS = 2  # past the last row, the angle goes on at its rate for this many row intervals (then held)


class AoiFeed:
    """AOI rows (``stamp_ns``, degrees, state) in time order -> angles at audio samples, once final."""

    def __init__(self, time_base_ns: int, sample_rate: int, policy: LostPolicy | None = None,
                 source: str = "live AOI") -> None:
        self.time_base_ns = int(time_base_ns)
        self.sample_rate = int(sample_rate)
        self.policy = policy or LostPolicy()
        self.source = source
        self._pos: list[float] = []
        self._aoi: list[float] = []
        self._usable: list[bool] = []
        self._slope = 0.0  # deg per sample between the last two rows (0 unless both are usable)
        self._step = 0.0  # samples between them
        self.closed = False

    def add(self, stamp_ns: int, aoi_deg: float, state: str) -> None:
        pos = (int(stamp_ns) - self.time_base_ns) * self.sample_rate / 1e9
        if self._pos and pos < self._pos[-1]:
            raise BeamformError(f"{self.source}: AOI row at {stamp_ns} ns is earlier than the one before it",
                                hint="AOI rows must come in time order (the camera frames' stamps)")
        usable = state != "lost" and math.isfinite(aoi_deg)
        self._slope = self._step = 0.0
        if usable and self._pos and self._usable[-1] and pos > self._pos[-1]:
            self._step = pos - self._pos[-1]
            self._slope = (float(aoi_deg) - self._aoi[-1]) / self._step
        self._pos.append(float(pos))
        self._aoi.append(float(aoi_deg) if usable else math.nan)
        self._usable.append(usable)

    def close(self) -> None:
        """No more rows: every angle is final (after the last row the last angle is held)."""
        self.closed = True

    def resolved(self) -> float:
        """Angles at sample positions below this are final (-inf before the first usable row)."""
        if not any(self._usable):
            return math.inf if self.closed else -math.inf
        return math.inf if self.closed else self._pos[-1]

    def track(self) -> AoiTrack | None:
        """The rows kept, as the offline ``AoiTrack`` (None: no usable row yet)."""
        if not any(self._usable):
            return None
        return AoiTrack(np.array(self._pos), np.array(self._aoi), np.array(self._usable), self.sample_rate,
                        self.policy, self.source)

    def at(self, samples: np.ndarray) -> np.ndarray:
        """Degrees at ``samples`` from the rows so far (``AoiTrack.at``); before any usable row the
        policy's ``blend_to_deg``.

        Past the last row (asked only for frames steered before their AOI is final, ``max_wait``)
        while the feed is open, the last two rows' slope is carried on for at most ``AHEAD_ROWS`` row
        intervals (the next row is due in one; a camera frame and its detection can be later than the
        audio), instead of holding the last angle; after a lost row, the policy.
        """
        track = self.track()
        if track is None:
            return np.full(np.shape(samples), float(self.policy.blend_to_deg))
        out = track.at(samples)
        if self.closed or self._slope == 0.0:
            return out
        ahead = np.clip(np.asarray(samples, dtype=float) - self._pos[-1], 0.0, AHEAD_ROWS * self._step)
        return out + self._slope * ahead

    def prune(self, before: float) -> None:
        """Drop the rows that no query at a sample position >= ``before`` needs."""
        keep = 0
        for i in range(len(self._pos)):
            if self._pos[i] > before:
                break
            if self._usable[i]:
                keep = i  # the last usable row at or before ``before``: the earliest still needed
        if keep:
            del self._pos[:keep], self._aoi[:keep], self._usable[:keep]


@dataclass
class StreamStats:
    frames: int = 0
    forced_frames: int = 0  # frames steered before their AOI was final (max_wait)


class SteeredStream:
    """A method's frame function on a ``BlockStream``, its frames held until their steering is final.

    ``delays_of``: sample positions (B,) -> (B, C) arrival delays in samples (``feed`` None: a fixed
    steering, always final).
    """

    def __init__(self, stream: BlockStream, hop: int, feed: AoiFeed | None, max_wait: int) -> None:
        self.stream = stream
        self.hop = hop
        self.first_steer = stream.first_steer  # frame t is steered at sample t * hop + first_steer
        self.feed = feed
        self.max_wait = int(max_wait)
        self.stats = StreamStats()

    def _limit(self) -> tuple[int | None, float]:
        """(frames whose steering may be computed, the sample below which the AOI is final)."""
        if self.feed is None:
            return None, math.inf
        final = self.feed.resolved()
        steer_until = max(final, float(self.stream.fed - self.max_wait))
        if math.isinf(steer_until):
            return (None if steer_until > 0 else 0), final
        # frame t is steered at sample t * hop + first_steer: final when that is below steer_until
        return max(0, math.ceil((steer_until - self.first_steer) / self.hop)), final

    def push(self, block: np.ndarray) -> np.ndarray:
        """Feed ``(C, n)`` samples; the beam samples now final, ``(n_out,)``."""
        self.stream.feed(block)
        return self.run()

    def run(self) -> np.ndarray:
        """Process what the AOI rows added since the last call have made final."""
        before = self.stream.next_frame
        limit, final = self._limit()
        out = self.stream.run(limit)
        self._count(before, final)
        if self.feed is not None:
            self.feed.prune(self.stream.next_frame * self.hop + self.first_steer)
        return out[0]

    def _count(self, before: int, final: float) -> None:
        done = self.stream.next_frame
        self.stats.frames += done - before
        if final < math.inf:
            first_forced = 0 if final == -math.inf else max(0, math.ceil((final - self.first_steer) / self.hop))
            self.stats.forced_frames += max(0, done - max(before, first_forced))

    def finish(self) -> np.ndarray:
        """The end of the audio: every remaining frame (the AOI feed is closed first)."""
        if self.feed is not None:
            self.feed.close()
        before = self.stream.next_frame
        out = self.stream.finish()
        self.stats.frames += self.stream.next_frame - before
        return out[0]

    @property
    def samples_out(self) -> int:
        return self.stream.emitted


def aoi_delays(feed: AoiFeed, geometry: ArrayGeometry, c: float) -> Callable[[np.ndarray], np.ndarray]:
    """``samples (B,) -> (B, C)`` delays in samples toward the feed's AOI (as ``AoiTrack.delays_fn``)."""

    def fn(samples: np.ndarray) -> np.ndarray:
        return planar_delays(geometry, feed.at(np.asarray(samples)), c) * feed.sample_rate

    return fn
