"""The simulated sample bag (ROS 1) and the offline pipeline's products on it: extract -> track -> beamform."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def vbeam(*args: str, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "vbcli", "-q", *args], env=env, check=True, capture_output=True,
                          text=True, **kw)


@pytest.fixture(scope="session")
def sample(tmp_path_factory):
    """(bag, take) of the sample preset (seed 1, 15 dB): the take tracked, beams ds-aoi, ds, mvdr-aoi and
    beamformit-aoi-live (beamformit-aoi with the live choices; float)."""
    d = tmp_path_factory.mktemp("live")
    bag = d / "sample.bag"
    vbeam("simulate", "--preset", "sample", "--seed", "1", "--snr", "15", "-o", str(bag))
    take = d / "take"
    vbeam("extract", str(bag), "-o", str(take))
    vbeam("track", str(take))
    for method in ("ds-aoi", "mvdr-aoi", "ds"):
        vbeam("beamform", str(take), "--method", method, "--format", "float")
    # B+AOI with the live node's choices: the reference microphone (the Kinect's channel 1) and gain 1
    vbeam("beamform", str(take), "--method", "beamformit-aoi", "--reference", "1", "--output-gain", "1", "--format", "float",
          "--name", "beamformit-aoi-live")
    return bag, take
