"""``vbeam validate TAKE``: check a take against its manifest."""

from __future__ import annotations

import click

from vbcli.commands.options import VbeamClickException, common_options, status


@click.command("validate")
@click.argument("takes", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--no-hash", is_flag=True,
              help="Skip the sha256 checks and the scan of float audio for NaN (faster on big takes).")
@common_options
def command(takes: tuple[str, ...], no_hash: bool) -> None:
    """Check that every file of each TAKE is present and agrees with take.json.

    Prints one problem per line, naming the file; exits 1 if any is found.
    Float audio is read through: a NaN or an infinity in it is a problem.
    Partial outputs an interrupted command left in or beside a take
    (.NAME.partial-*) are problems too.
    """
    from vbcli.takecheck import validate_take

    total = 0
    for take in takes:
        problems = validate_take(take, hashes=not no_hash)
        for problem in problems:
            click.echo(str(problem))
        if not problems:
            status(f"{take}: ok")
        total += len(problems)
    if total:
        raise VbeamClickException(f"{total} problem(s) found")
