"""One look for every chart: a method keeps its colour and its place in every chart and legend.

``vbeam report``'s WER bars (``vbcli.asr.report``) and ``vbeam experiment
curves``' WER against SNR (``vbcli.experiment``) draw the same methods and
conditions; both order and colour them here.  Methods come in the order of
the beamformer registry (``vbcli.dsp.beamformers.BEAMFORMERS``), then any other
system by name; conditions in the paper's order (Fig. 5), then the others
by name.
"""

from __future__ import annotations

from collections.abc import Iterable

from vbcli.dsp.beamformers import BEAMFORMERS

CONDITION_ORDER = ("NST-1", "VbST-1", "NST-2", "VbST-2")  # the paper's Fig. 5, left to right

# matplotlib's tab10 then the light half of tab20: distinct colours for 20 methods, then they repeat
PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
)


def order_methods(methods: Iterable[str]) -> list[str]:
    """The methods in chart order: the registry's first, in its order, then the others by name."""
    known = tuple(BEAMFORMERS)
    given = set(methods)
    return [m for m in known if m in given] + sorted(given - set(known))


def method_colours(methods: Iterable[str]) -> dict[str, str]:
    """A colour per method: a registry method always has the same one; other systems take the
    colours after them, by name (the same set of methods gets the same colours in every chart)."""
    known = tuple(BEAMFORMERS)
    others = sorted(set(methods) - set(known))
    slots = {m: i for i, m in enumerate(known)} | {m: len(known) + i for i, m in enumerate(others)}
    return {m: PALETTE[slots[m] % len(PALETTE)] for m in set(methods)}


def order_conditions(conditions: Iterable[str]) -> list[str]:
    """The conditions in chart order: the paper's, then the others by name."""
    given = set(conditions)
    return [c for c in CONDITION_ORDER if c in given] + sorted(given - set(CONDITION_ORDER))
