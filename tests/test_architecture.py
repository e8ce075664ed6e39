"""The layering contract of pyproject.toml (import-linter): it holds, it covers every module, and it
breaks on a wrong import."""

from __future__ import annotations

import os
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

import vbcli

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: import-linter's own TOML reader
    import tomli as tomllib  # type: ignore[no-redef]

pytest.importorskip("importlinter", reason="import-linter is in the dev extra")

ROOT = Path(__file__).resolve().parents[1]
LINT = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"


def lint(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([sys.executable, "-c", LINT, "--no-cache", "--no-logo"], cwd=root, env=env,
                          capture_output=True, text=True, check=False)


def test_every_module_of_vbcli_is_in_a_layer():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    layers = next(c for c in config["tool"]["importlinter"]["contracts"] if c["type"] == "layers")["layers"]
    named = {m.strip() for layer in layers for m in layer.replace("|", ":").split(":")}
    modules = {f"vbcli.{m.name}" for m in pkgutil.iter_modules(vbcli.__path__)}
    assert modules - named == set()


def test_the_contracts_hold():
    proc = lint(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "5 kept, 0 broken" in proc.stdout


@pytest.mark.parametrize(("module", "line", "broken"), [
    ("vbcli/take.py", "import vbcli.commands.options", "vbcli is layered: no import points up"),
    ("vbcli/dsp/pipeline.py", "import click", "click only in vbcli.cli and vbcli.commands"),
    ("vbcli/dsp/aoi.py", "import vbcli.dsp.pipeline", "no import cycle between the modules of a package"),
    ("vbcli/commands/score.py", "import vbcli.commands.report", "no command imports another command"),
    ("vbcli/live/session.py", "import rospy", "rospy only in vbcli.live.ros"),
    ("vbcli/live/session.py", "import vbcli.commands.live", "vbcli is layered: no import points up"),
])
def test_a_wrong_import_breaks_a_contract(tmp_path, module, line, broken):
    shutil.copytree(ROOT / "vbcli", tmp_path / "vbcli", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    with (tmp_path / module).open("a", encoding="utf-8") as handle:
        handle.write(f"\n{line}  # noqa\n")
    proc = lint(tmp_path)
    assert proc.returncode != 0
    assert f"{broken} BROKEN" in proc.stdout
