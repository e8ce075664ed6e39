"""``vbeam --help`` and ``vbeam CMD --help``: fast (no numerical library loaded), and complete."""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from vbcli import commands
from vbcli.asr.decoders import DECODERS
from vbcli.cli import cli, docstring
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.vision.detectors import DETECTORS

ROOT = Path(__file__).resolve().parents[2]
#: What a command's --help must not load (each costs from tens of ms to a second and more).
HEAVY = {"scipy", "pyroomacoustics", "cv2", "matplotlib", "pocketsphinx", "rosbags", "soundfile", "jiwer",
         "pesq", "pystoi", "dask", "distributed"}
COMMANDS = sorted(m.name for m in pkgutil.iter_modules(commands.__path__)
                  if not m.name.startswith("_") and m.name != "options")

SCRIPT = """
import json, sys
from vbcli.cli import cli
try:
    cli(sys.argv[1:], prog_name="vbeam")
except SystemExit as exc:
    assert exc.code == 0, exc.code
print(json.dumps(sorted(sys.modules)))
"""


def loaded(*args: str) -> set[str]:
    """The modules a fresh ``vbeam ARGS`` process has imported when it is done."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, env=env,
                          check=True)
    return set(json.loads(proc.stdout.splitlines()[-1]))


def test_listing_the_commands_imports_none_of_them():
    mods = loaded("--help")
    assert sorted(m for m in mods if m.startswith("vbcli.commands.")) == ["vbcli.commands.options"]
    assert not {m.split(".")[0] for m in mods} & (HEAVY | {"numpy"})


@pytest.mark.parametrize("name", COMMANDS)
def test_a_commands_help_loads_no_heavy_library(name):
    assert not {m.split(".")[0] for m in loaded(name, "--help")} & HEAVY


@pytest.mark.parametrize("name", COMMANDS)
def test_the_listing_says_what_the_command_says(name):
    command = cli.get_command(click.Context(cli), name)
    assert command is not None and docstring(name)
    assert click.Command(name, help=docstring(name)).get_short_help_str(60) == command.get_short_help_str(60)


@pytest.mark.parametrize(("name", "registry"), [("beamform", BEAMFORMERS), ("track", DETECTORS),
                                                ("score", DECODERS)])
def test_help_lists_every_entry_with_its_options(name, registry):
    out = CliRunner().invoke(cli, [name, "--help"], terminal_width=200).output
    for entry in registry.values():
        assert f"  {entry.name}" in out and entry.summary in out
        if entry.cli_options:
            assert "options: " + ", ".join(option.cli for option in entry.cli_options) in out
        for option in entry.cli_options:
            assert f"{option.cli} " in out or f"{option.cli}\n" in out
