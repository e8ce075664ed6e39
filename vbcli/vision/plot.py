"""``--plot``: the AOI timeline over time, with the ground truth when there is one."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from vbcli.fsio import atomic_path, check_writable


def plot_timeline(
    path: str | os.PathLike[str], columns: dict[str, np.ndarray],
    truth: tuple[np.ndarray, np.ndarray] | None = None, title: str = "", overwrite: bool = False,
) -> None:
    """Write a PNG: AOI (deg, + = left of the MRA) against time (s from the first frame).

    ``truth``: ``(aoi_deg, in_view)`` at the timeline's stamps.  The legend
    lists only what is drawn, and says what the MRA (the array's main response
    axis) is.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    check_writable(path, overwrite)  # before drawing: a figure is kept by pyplot until it is closed
    t = (columns["stamp_ns"] - columns["stamp_ns"][0]) * 1e-9 if len(columns["stamp_ns"]) else np.zeros(0)
    fig, (ax, ax2) = plt.subplots(2, 1, sharex=True, figsize=(9, 5), gridspec_kw={"height_ratios": [3, 1]})
    try:
        _draw(fig, ax, ax2, t, columns, truth, title)
        with atomic_path(path, overwrite) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
    finally:
        plt.close(fig)


def _draw(fig: Any, ax: Any, ax2: Any, t: np.ndarray, columns: dict[str, np.ndarray],
          truth: tuple[np.ndarray, np.ndarray] | None, title: str) -> None:
    state = columns["state"]
    aoi = columns["aoi_deg"]
    if truth is not None:
        true_aoi, in_view = truth
        seen = np.asarray(in_view, bool) & np.isfinite(true_aoi)
        unseen = ~np.asarray(in_view, bool) & np.isfinite(true_aoi)
        if seen.any():
            ax.plot(t, np.where(seen, true_aoi, np.nan), color="0.3", lw=1.5, label="truth (in view)")
        if unseen.any():
            ax.plot(t, np.where(unseen, true_aoi, np.nan), color="0.7", lw=1, ls=":", label="truth (out of view)")
    for name, colour in (("tracked", "tab:blue"), ("coasting", "tab:orange")):
        sel = (state == name) & np.isfinite(aoi)
        if sel.any():
            ax.plot(t[sel], aoi[sel], ".", ms=3, color=colour, label=name)
    ax.set_ylabel("AOI (deg, + = left of the MRA)")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8, title="MRA: the array's main response axis (AOI 0)", title_fontsize=7)
    ax.set_title(title)
    ax2.plot(t, columns["confidence"], color="tab:green", lw=1)
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("confidence")
    ax2.set_xlabel("time (s from the first frame)")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
