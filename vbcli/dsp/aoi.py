"""The AOI timeline as a function of the audio sample index, with a lost-target fallback.

Angles are degrees in the vbeam convention (vbcli/geometry.py: + = left of
the MRA).  Between two usable timeline rows the AOI is interpolated
linearly in time.  Rows whose state is ``lost`` (their ``aoi_deg`` is NaN)
are gaps; across a gap the last usable angle is **held** (``fallback
= "hold"``, the default), or, with ``fallback = "blend"``, held for
``timeout_s`` and then blended linearly over ``blend_s`` toward
``blend_to_deg`` (0 = the MRA, where the array's gain is least sensitive
to the error).  Before the first usable row the first angle is used, after
the last one the last angle.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from vbcli.errors import BeamformError, quoted
from vbcli.geometry import ArrayGeometry, planar_delays
from vbcli.take import AOI_STATES, TABLES

Fallback = Literal["hold", "blend"]

#: An AOI timeline as beamform reads it: the ``aoi`` table of which only ``stamp_ns`` and ``aoi_deg``
#: are required (a hand-written ``stamp_ns,aoi_deg`` file will do; blank fields of the others are NaN).
AOI_INPUT = dataclasses.replace(
    TABLES["aoi"], optional=("confidence", "state", "box_x_px", "box_y_px", "box_w_px", "box_h_px"))


@dataclass(frozen=True)
class LostPolicy:
    """What to steer at while the tracker has lost the target."""

    fallback: Fallback = "hold"
    timeout_s: float = 2.0
    blend_s: float = 0.5
    blend_to_deg: float = 0.0


@dataclass(frozen=True)
class AoiTrack:
    """AOI rows at fractional audio sample positions."""

    positions: np.ndarray  # (R,) sample positions (float)
    aoi_deg: np.ndarray  # (R,) degrees, NaN where lost
    usable: np.ndarray  # (R,) bool
    sample_rate: int
    policy: LostPolicy = LostPolicy()
    source: str = "aoi.csv"
    timeline: bool = True  # False: a constant angle (``constant``), not rows of a recorded timeline

    @classmethod
    def from_table(
        cls,
        table: dict[str, np.ndarray],
        time_base_ns: int,
        sample_rate: int,
        policy: LostPolicy | None = None,
        source: str = "aoi.csv",
    ) -> AoiTrack:
        """Build from an ``aoi`` table (``vbcli.take.TABLES['aoi']``); checks its values.

        Only ``stamp_ns`` and ``aoi_deg`` are needed: without a ``state`` (column, or a blank field)
        a row is ``lost`` where its AOI is NaN and ``tracked`` elsewhere; ``confidence``, when given,
        must be 0..1 (blank: not given).  Line numbers in messages count the header as line 1.
        """
        stamps = np.asarray(table["stamp_ns"], dtype=np.int64)
        aoi = np.asarray(table["aoi_deg"], dtype=float)
        if stamps.size == 0:
            raise BeamformError(f"{source}: the AOI timeline has no rows", hint="run `vbeam track TAKE` first")
        given = np.asarray(table["state"]).astype(str) if "state" in table else np.full(aoi.size, "")
        states = np.where(given == "", np.where(np.isnan(aoi), "lost", "tracked"), given)
        bad_state = np.flatnonzero(~np.isin(states, AOI_STATES))
        if bad_state.size:
            i = int(bad_state[0])
            raise BeamformError(
                f"{source}: line {i + 2}: state {quoted(states[i])} is not tracked, coasting or lost"
            )
        infinite = np.flatnonzero(np.isinf(aoi))
        if infinite.size:
            i = int(infinite[0])
            raise BeamformError(
                f"{source}: line {i + 2}: aoi_deg is {aoi[i]}, not an angle",
                hint="an AOI is a finite angle in degrees, or nan in a lost row",
            )
        if "confidence" in table:
            conf = np.asarray(table["confidence"], dtype=float)
            wrong = np.flatnonzero(~np.isnan(conf) & ~((conf >= 0.0) & (conf <= 1.0)))
            if wrong.size:
                i = int(wrong[0])
                raise BeamformError(
                    f"{source}: line {i + 2}: confidence {conf[i]:g} is outside 0..1",
                    hint="the tracker's confidence is a number from 0 to 1 (leave the field blank if unknown)",
                )
        lost = states == "lost"
        nan_bad = np.flatnonzero(~np.isfinite(aoi) & ~lost)
        if nan_bad.size:
            i = int(nan_bad[0])
            raise BeamformError(
                f"{source}: line {i + 2}: aoi_deg is {aoi[i]} in a {states[i]} row",
                hint="only rows with state 'lost' may have a NaN AOI",
            )
        out = np.flatnonzero(np.isfinite(aoi) & (np.abs(aoi) > 90.0))
        if out.size:
            i = int(out[0])
            raise BeamformError(
                f"{source}: line {i + 2}: aoi_deg {aoi[i]:g} deg is outside -90..+90 deg",
                hint="the AOI is measured from the MRA, + = left (vbcli/geometry.py)",
            )
        usable = ~lost & np.isfinite(aoi)
        if not usable.any():
            raise BeamformError(
                f"{source}: the tracker lost the target in every row; nothing to steer at",
                hint="check the tracker's output (vbeam track), or use a blind method (beamformit)",
            )
        positions = (stamps - int(time_base_ns)).astype(float) * sample_rate / 1e9
        return cls(positions, aoi, usable, int(sample_rate), policy or LostPolicy(), source)

    @classmethod
    def constant(cls, aoi_deg: float, sample_rate: int, source: str = "--angle") -> AoiTrack:
        """One angle for the whole signal."""
        return cls(np.array([0.0]), np.array([float(aoi_deg)]), np.array([True]), int(sample_rate),
                   source=source, timeline=False)

    def coverage(self, n_samples: int) -> float:
        """The fraction of the audio ``[0, n_samples)`` that lies between the timeline's first and
        last rows (1 for a constant angle).  A timeline wholly outside the audio is refused: steering
        would hold its first or last angle throughout."""
        if not self.timeline:
            return 1.0
        first, last = float(self.positions.min()), float(self.positions.max())
        if last < 0 or first >= n_samples:
            fs = self.sample_rate
            raise BeamformError(
                f"{self.source}: the AOI timeline ({first / fs:.3f} .. {last / fs:.3f} s from the take's "
                f"start) does not overlap the audio (0 .. {n_samples / fs:.3f} s)",
                hint="the timeline belongs to another recording, or its stamp_ns are not ROS times of "
                     "this take (take.json time_base_ns is audio sample 0); make it with `vbeam track TAKE`",
            )
        return (min(last, float(n_samples)) - max(first, 0.0)) / n_samples

    def at(self, samples: np.ndarray) -> np.ndarray:
        """AOI in degrees at sample positions ``samples`` (any shape)."""
        s = np.asarray(samples, dtype=float)
        flat = s.ravel()
        pos = self.positions[self.usable]
        ang = self.aoi_deg[self.usable]
        out = np.interp(flat, pos, ang)
        # Between two usable rows with a lost row in between: hold (or blend from) the earlier angle.
        rows = np.flatnonzero(self.usable)  # usable row indices into the full table
        nxt = np.searchsorted(pos, flat, side="right")  # first usable row after the query
        prev_usable = nxt - 1
        has_prev = prev_usable >= 0
        prev_row = rows[np.clip(prev_usable, 0, None)]
        next_row = np.where(nxt < len(rows), rows[np.clip(nxt, None, len(rows) - 1)], len(self.positions))
        lost_cum = np.concatenate([[0], np.cumsum(~self.usable)])
        lost_between = has_prev & (lost_cum[next_row] - lost_cum[prev_row + 1] > 0)
        held = ang[np.clip(prev_usable, 0, None)]
        if self.policy.fallback == "blend":
            first_lost = np.clip(prev_row + 1, 0, len(self.positions) - 1)
            since = (flat - self.positions[first_lost]) / self.sample_rate - self.policy.timeout_s
            frac = np.clip(since / max(self.policy.blend_s, 1e-9), 0.0, 1.0)
            held = held + frac * (self.policy.blend_to_deg - held)
        out = np.where(lost_between, held, out)
        return out.reshape(s.shape)

    def delays_fn(self, geometry: ArrayGeometry, c: float | None = None) -> Callable[[np.ndarray], np.ndarray]:
        """``sample indices (T,) -> (T, C)`` arrival delays in samples (positive = lags the reference)."""

        def fn(samples: np.ndarray) -> np.ndarray:
            return planar_delays(geometry, self.at(np.asarray(samples)), c) * self.sample_rate

        return fn
