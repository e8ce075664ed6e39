"""The ``vbeam`` command group.

Commands live in ``vbcli/commands/<name>.py``, each exposing ``command`` (a
``click.Command``); they are found by module name and imported only when
used, so ``vbeam info`` does not pay for OpenCV or pyroomacoustics.  ``vbeam
--help`` imports none of them: it reads each command's one-line help from
the docstring of its ``command`` function in the module's source.  A command
module imports at its top only what its options need (click, the options
helpers, the registries); it imports the libraries when it runs, so that
``vbeam CMD --help`` loads no numerical library either
(tests/commands/test_help.py checks both).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import pkgutil
from pathlib import Path

import click

from vbcli import __version__, commands
from vbcli.commands.options import VbeamCommandGroup, handle_sigterm, verbosity_options

_NOT_COMMANDS = {"options"}


class LazyGroup(VbeamCommandGroup):
    def list_commands(self, ctx: click.Context) -> list[str]:
        names = [
            m.name
            for m in pkgutil.iter_modules(commands.__path__)
            if not m.name.startswith("_") and m.name not in _NOT_COMMANDS
        ]
        return sorted(names)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.list_commands(ctx):
            return None
        module = importlib.import_module(f"vbcli.commands.{cmd_name}")
        command: click.Command = module.command
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The commands with their one-line help, as click lists them, without importing them."""
        names = self.list_commands(ctx)
        if not names:
            return
        limit = formatter.width - 6 - max(len(name) for name in names)
        rows = [(name, click.Command(name, help=docstring(name)).get_short_help_str(limit)) for name in names]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def docstring(name: str) -> str | None:
    """The docstring of the ``command`` function of ``vbcli/commands/<name>.py``, from its source."""
    spec = importlib.util.find_spec(f"vbcli.commands.{name}")
    if spec is None or spec.origin is None:
        return None
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == "command":
            return ast.get_docstring(node, clean=False)
    return None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="vbeam", message="%(prog)s %(version)s")
@verbosity_options
def cli() -> None:
    """vbeam: steer a robot's microphone array with what its camera sees.

    Pipeline: simulate -> extract -> track -> beamform -> score.  Every step
    reads and writes a take directory (docs/format.md).

    \b
    Exit status: 0 success, 1 runtime failure, 2 usage error, 143 SIGTERM
    (handled as Ctrl-C: partial outputs are removed, workers ended).
    Outputs never replace the command's own inputs, even with --overwrite;
    float options refuse NaN and infinities; --jobs is capped at the cores.
    """


def main() -> None:
    handle_sigterm()
    cli(prog_name="vbeam")
