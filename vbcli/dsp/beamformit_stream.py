"""B+AOI block by block: BeamformIt's weighted delay-and-sum fed as the audio comes, delays from the AOI.

Offline, B+AOI (``vbcli.dsp.beamformit`` with ``delays_fn``) makes two
choices over the whole recording before it sums anything: the reference
channel (pairwise GCC-PHAT over 200 pieces spread over the file) and the
output scale (segment maxima over the file).  A stream has neither the
whole recording nor its end, so ``BeamformItStream`` takes both as given:

* the reference channel ``reference`` (``vbcli.dsp.methods``: the method's
  ``--reference``, else the config's fixed ``reference_channel``, else the
  geometry's reference microphone);
* the output gain ``gain``, fixed for the whole stream (default
  ``LIVE_GAIN``: the weights sum to 1, so the beam is at the microphones'
  level, as delay-and-sum's).

Everything else is the offline code: hop ``k`` is steered by the AOI's
delays at ``k S + W // 2`` relative to the reference (``hop_delays``: whole
samples, or whole + fractional parts), its weights come from the channels'
cross-correlations over its own ``2 S`` samples (``sum_hops``:
``local_weights`` and the smoothed ``Weights``), and the hops' triangles
overlap-add (``overlap_hops``); a hop that starts before sample 0 is read as
the tool reads it (``sum_edge_hop``).  The output of ``[k S, (k + 1) S)`` is
final once hop ``k`` is summed, which needs the input up to
``k S + 2 S + max_delay`` (``+ FRACTIONAL_TAPS`` with fractional delays): a
look-ahead of one to two hops, 250-500 ms at the default ``scroll_size``.

One thing differs from offline by construction: the end.  Offline, the
file's length fixes the number of hops and the last hop reads to the end of
the file; a stream's end is not known in advance, so the hops go on, ``S``
apart, until one starts at or after the last sample (reading zeros after
it).  Output before the offline last hop (``(T - 1) S``,
``T = (n - W) // S``) is the same sample for sample (float32).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from vbcli.dsp.beamformit import (
    FRACTIONAL_TAPS,
    SUM_BATCH_SAMPLES,
    BeamformItConfig,
    Framing,
    Weights,
    blocks_at,
    hop_delays,
    overlap_hops,
    sum_edge_hop,
    sum_hops,
)
from vbcli.dsp.ola import checked_block
from vbcli.errors import BeamformError

#: The output gain of the stream when none is given: the beam at the microphones' level.
LIVE_GAIN = 1.0
#: Samples the stream's reading source claims: larger than any stream (``edge_hop`` never sees a last hop).
_ENDLESS = sys.maxsize // 4


class _Buffered:
    """The ``Source`` the offline pieces read: the input kept by the stream, zeros outside ``[0, fed)``."""

    def __init__(self, stream: BeamformItStream) -> None:
        self.stream = stream
        self.n = _ENDLESS
        self.fs = stream.rate
        self.channels = stream.channels

    def read(self, start: int, stop: int) -> np.ndarray:
        st = self.stream
        lo, hi = max(start, 0), min(stop, st.fed)
        if lo < hi and lo < st._in_start:
            raise AssertionError(f"samples from {lo} were dropped (kept from {st._in_start})")
        if stop > st.fed and not st.ending:
            raise AssertionError(f"samples up to {stop} read, {st.fed} fed (zeros only after the end)")
        if lo == start and hi == stop:
            return st._in[:, start - st._in_start : stop - st._in_start]
        out = np.zeros((self.channels, stop - start), dtype=np.float32)
        if hi > lo:
            out[:, lo - start : hi - start] = st._in[:, lo - st._in_start : hi - st._in_start]
        return out


class BeamformItStream:
    """B+AOI on ``(C, n)`` blocks (``feed``, ``run``, ``finish``; ``vbcli.dsp.ola.BlockStream``).

    ``delays_of``: sample positions ``(B,)`` -> ``(B, C)`` arrival delays in samples (the AOI's);
    ``max_delay``: the largest ``|delay|`` between two channels, in whole samples (the look-ahead).
    Hop ``t`` is steered at sample ``t * hop + first_steer``.
    """

    def __init__(self, channels: int, rate: int, config: BeamformItConfig, reference: int, gain: float,
                 delays_of: Callable[[np.ndarray], np.ndarray], max_delay: int, fractional: bool = False) -> None:
        per_ms = int(rate) // 1000
        self.channels, self.rate = int(channels), int(rate)
        self.hop = config.scroll_size * per_ms
        self.window = config.window_size * per_ms
        if self.hop <= 0 or self.window <= 0:
            raise BeamformError(f"sample rate {rate} Hz is too low for BeamformIt (under 1 sample per ms)")
        if not 0 <= reference < self.channels:
            raise BeamformError(f"reference channel {reference + 1} does not exist: the audio has channels "
                                f"1..{self.channels}", hint=f"pass --reference 1..{self.channels}")
        self.first_steer = self.window // 2
        self.reference, self.gain, self.config = int(reference), float(gain), config
        self.delays_of = delays_of
        self.max_delay = int(max_delay)
        self.fractional = bool(fractional)
        taps = FRACTIONAL_TAPS if fractional else 0
        self.reach = 2 * self.hop + self.max_delay + taps  # input past k S that hop k may read
        self.lead = self.max_delay + taps  # input before k S that hop k may read
        self.batch = max(1, SUM_BATCH_SAMPLES // (2 * self.hop))
        self.weights = Weights(self.channels, self.reference, config)
        self._framing = Framing(self.hop, self.window, 0, _ENDLESS)
        self._source = _Buffered(self)
        self._in = np.zeros((self.channels, 0), dtype=np.float32)  # input from sample _in_start
        self._in_start = 0
        self._tail = np.zeros(self.hop)  # the second half of the last hop summed
        self._out: list[np.ndarray] = []
        self.fed = 0
        self.next_frame = 0  # the first hop not summed yet
        self.emitted = 0
        self.finished = False
        self.ending = False  # finish: the input has ended, zeros follow it
        self.last_weights = np.full(self.channels, 1.0 / self.channels)  # the weights of the last hop summed

    def choices(self) -> dict[str, Any]:
        """What the stream chose where offline BeamformIt looks at the whole file (for the beam's sidecar)."""
        return {"reference_channel": self.reference + 1, "gain": self.gain,
                "latency_ms": [(self.reach - self.hop) * 1e3 / self.rate, self.reach * 1e3 / self.rate]}

    def feed(self, block: np.ndarray) -> None:
        """Append ``(C, n)`` input samples."""
        block = checked_block(block, self.channels, self.finished)
        self._in = np.concatenate([self._in, block.astype(np.float32, copy=False)], axis=1)
        self.fed += block.shape[1]

    def complete_frames(self) -> int:
        """How many hops (from hop 0) have all the input they may read."""
        return max(0, (self.fed - self.reach) // self.hop + 1)

    def run(self, limit: int | None = None) -> np.ndarray:
        """Sum the hops that have their input (below hop ``limit``); the output now final, ``(1, n)``."""
        stop = self.complete_frames() if limit is None else min(limit, self.complete_frames())
        self._process(stop)
        return self._emit(self.next_frame * self.hop)

    def finish(self) -> np.ndarray:
        """Sum every hop that starts before the end of the input (zeros after it); the rest of the output."""
        self.ending = True
        self._process(-(-self.fed // self.hop))
        self.finished = True
        return self._emit(self.fed)

    def _delays(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray | None]:
        centres = np.arange(k0, k1) * self.hop + self.first_steer
        arrival = np.asarray(self.delays_of(centres), dtype=np.float64)
        if arrival.shape != (k1 - k0, self.channels) or not np.all(np.isfinite(arrival)):
            raise BeamformError(f"the AOI delays of hops {k0}..{k1 - 1} are not {k1 - k0} x {self.channels} "
                                f"finite numbers (shape {arrival.shape})")
        d, frac = hop_delays(arrival, self.reference, self.fractional)
        if np.abs(d).max(initial=0) > self.max_delay:
            raise BeamformError(f"an AOI delay of {int(np.abs(d).max())} samples exceeds the array's largest "
                                f"({self.max_delay} samples)")
        return d, frac

    def _process(self, stop: int) -> None:
        S = self.hop
        while self.next_frame < stop:
            k0 = self.next_frame
            k1 = min(stop, k0 + self.batch)
            d, frac = self._delays(k0, k1)
            edge = (np.arange(k0, k1)[:, None] * S + d < 0).any(axis=1)
            if edge[0]:
                out, _, w = sum_edge_hop(self._source, self._framing, k0, d[0], None if frac is None else frac[0],
                                         self.weights, np.zeros(self.channels, bool), self.gain)
                out[:S] += self._tail
                out, self._tail = out[None, :S], out[S : 2 * S].copy()
                k1 = k0 + 1
            else:
                k1 = k0 + int(np.argmax(edge)) if edge.any() else k1
                starts = np.arange(k0, k1)[:, None] * S + d[: k1 - k0]
                blocks = blocks_at(self._source, starts, 2 * S, None if frac is None else frac[: k1 - k0])
                summed, _, weights = sum_hops(blocks, self.weights, np.zeros((k1 - k0, self.channels), bool),
                                              self.gain, S)
                out, self._tail = overlap_hops(summed, self._tail, S)
                w = weights[-1]
            self._out.append(out.reshape(-1).astype(np.float32))
            self.last_weights = np.asarray(w, float)
            self.next_frame = k1
            keep = k1 * S - self.lead - self._in_start  # input no later hop reads: dropped
            if keep > 0:
                self._in = self._in[:, keep:]
                self._in_start += keep

    def _emit(self, upto: int) -> np.ndarray:
        out = np.concatenate(self._out) if self._out else np.zeros(0, np.float32)
        self._out = []
        n = max(0, upto - self.emitted)
        self.emitted += min(n, out.size)
        return out[None, :n]
