"""Feeding a ``SteeredStream`` as a live node does: audio in random blocks, AOI rows arriving late."""

from __future__ import annotations

import numpy as np

from vbcli.dsp.streaming import AoiFeed, SteeredStream


def push_with_rows(steered: SteeredStream, feed: AoiFeed, x: np.ndarray, table: dict, base_ns: int, rate: int,
                   rng: np.random.Generator, max_block: int = 3000,
                   row_delay: tuple[int, int] = (0, 3000)) -> tuple[np.ndarray, int, int]:
    """Feed ``x`` in blocks of ``1 .. max_block - 1`` samples, each AOI row of ``table`` added a random time
    (``row_delay`` samples) after the audio reached it; returns the beam and the most input samples and
    AOI rows the stream kept."""
    pos = (table["stamp_ns"] - base_ns) * rate / 1e9
    due = pos + rng.integers(*row_delay, size=pos.size)
    row, at, out, kept_in, kept_rows = 0, 0, [], 0, 0
    while at < x.shape[1]:
        n = int(rng.integers(1, max_block))
        out.append(steered.push(x[:, at : at + n]))
        at += n
        while row < pos.size and due[row] <= at:
            feed.add(int(table["stamp_ns"][row]), float(table["aoi_deg"][row]), str(table["state"][row]))
            row += 1
            out.append(steered.run())
        kept_in, kept_rows = max(kept_in, steered.stream._in.shape[1]), max(kept_rows, len(feed._pos))
    for r in range(row, pos.size):
        feed.add(int(table["stamp_ns"][r]), float(table["aoi_deg"][r]), str(table["state"][r]))
    out.append(steered.finish())
    return np.concatenate(out), kept_in, kept_rows
