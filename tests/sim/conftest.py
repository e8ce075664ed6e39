"""A tiny simulation shared by the sim tests (short scene, low RT60, few frames)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from vbcli.sim.run import AcousticParams, SimRequest, SimResult, simulate
from vbcli.sim.scene import Scene

TINY = replace(Scene(), rt60_s=0.3, pause_s=0.8, lead_in_s=0.3, tail_s=0.3, fps=3.0)
TINY_ACOUSTICS = AcousticParams(early_s=0.03, anchors=2)


def tiny_request(out: Path, fmt: str = "ros1", seed: int = 3, utterances: int = 2, **scene_changes: object) -> SimRequest:
    return SimRequest("NST-1", utterances, seed, out, fmt, scene=replace(TINY, **scene_changes),  # type: ignore[arg-type]
                      acoustics=TINY_ACOUSTICS)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> SimResult:
    out = tmp_path_factory.mktemp("sim") / "tiny.bag"
    return simulate(tiny_request(out))
