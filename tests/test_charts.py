"""Every chart gives a method the same colour and place; the AOI plot's legend lists what it draws."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from vbcli import experiment as ex
from vbcli.asr.report import Cell, Report, plot_report
from vbcli.vision.plot import plot_timeline

# the order in which a run happens to list them: neither the registry's nor the alphabet's
METHODS = ("beamformit", "ds-aoi", "ref", "ds", "my-system")
CONDITIONS = ("VbST-1", "NST-1")


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """The figures the plotting functions save, kept for inspection."""
    saved: list[Figure] = []
    original = Figure.savefig

    def keep(self: Figure, *args: object, **kwargs: object) -> None:
        saved.append(self)
        original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def legend_colours(legend) -> dict[str, str]:
    out = {}
    for handle, text in zip(legend.legend_handles, legend.get_texts(), strict=True):
        colour = handle.get_facecolor() if isinstance(handle, Rectangle) else np.atleast_2d(handle.get_color())[0]
        out[text.get_text()] = to_hex(colour)
    return out


def test_bars_and_curves_share_colours_and_order(tmp_path: Path, figures: list[Figure]) -> None:
    cells = {(c, m): Cell(c, m, 50.0 + i, 45.0 + i, 55.0 + i, 8, 80, True)
             for c in CONDITIONS for i, m in enumerate(METHODS)}
    plot_report(Report("beamformit", CONDITIONS, METHODS, cells), tmp_path / "wer.png")
    points = [ex.CurvePoint(snr, c, m, 50.0 - snr, 45.0 - snr, 55.0 - snr, 0.0, 8)
              for snr in (5.0, 15.0) for c in CONDITIONS for m in METHODS]
    ex.plot_wer_curves(points, tmp_path / "curves.png")
    bars_fig, curves_fig = figures
    bars = legend_colours(bars_fig.axes[0].get_legend())
    curves = legend_colours(curves_fig.legends[0])
    assert list(bars) == list(curves) == ["ref", "ds", "ds-aoi", "beamformit", "my-system"]
    assert bars == curves
    assert len(set(bars.values())) == len(METHODS)
    assert [t.get_text() for t in bars_fig.axes[0].get_xticklabels()] == ["NST-1", "VbST-1"]
    assert [ax.get_title() for ax in curves_fig.axes if ax.get_visible()] == ["NST-1", "VbST-1"]


def test_a_method_keeps_its_colour_whatever_else_is_drawn(tmp_path: Path, figures: list[Figure]) -> None:
    for methods in (("ds-aoi", "beamformit"), METHODS):
        cells = {("NST-1", m): Cell("NST-1", m, 40.0, 35.0, 45.0, 8, 80, True) for m in methods}
        plot_report(Report(methods[-1], ("NST-1",), methods, cells), tmp_path / f"{len(methods)}.png")
    few, many = (legend_colours(f.axes[0].get_legend()) for f in figures)
    assert few == {m: many[m] for m in few}


def test_the_aoi_legend_lists_only_what_is_drawn_and_says_what_the_mra_is(tmp_path: Path,
                                                                         figures: list[Figure]) -> None:
    n = 20
    cols = {"stamp_ns": np.arange(n, dtype=np.int64) * 66_666_667, "aoi_deg": np.linspace(10, 5, n),
            "state": np.array(["tracked"] * n, dtype=object), "confidence": np.full(n, 0.9)}
    plot_timeline(tmp_path / "aoi.png", cols, (np.linspace(10.5, 5.5, n), np.ones(n, bool)))
    legend = figures[0].axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["truth (in view)", "tracked"]
    assert "main response axis" in legend.get_title().get_text()
