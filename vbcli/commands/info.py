"""``vbeam info TAKE``: what is in a take."""

from __future__ import annotations

import json

import click

from vbcli.commands.options import common_options


@click.command("info")
@click.argument("take", type=click.Path(file_okay=False, path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@common_options
def command(take: str, as_json: bool) -> None:
    """Show a take's streams, durations, rates, gaps and the steps that made it."""
    from vbcli.take import Take
    from vbcli.takecheck import describe_take, format_description

    desc = describe_take(Take.open(take))
    click.echo(json.dumps(desc, indent=2) if as_json else format_description(desc))
