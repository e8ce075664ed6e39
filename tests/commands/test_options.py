"""What every command shares (vbcli/commands/options.py): float options, --jobs, -q, logging, unknown commands."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from vbcli.cli import cli
from vbcli.commands.options import jobs_option, resolve_jobs

CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run(*args: object):
    return CliRunner().invoke(cli, [str(a) for a in args])


def every_command(group: click.Group, ctx: click.Context, prefix: str = ""):
    for name in group.list_commands(ctx):
        command = group.get_command(ctx, name)
        assert command is not None
        yield f"{prefix}{name}", command
        if isinstance(command, click.Group):
            yield from every_command(command, click.Context(command, parent=ctx), f"{prefix}{name} ")


def test_every_float_option_of_every_command_refuses_nan_and_infinity() -> None:
    ctx = click.Context(cli)
    floats = []
    for name, command in every_command(cli, ctx):
        for param in command.params:
            if isinstance(param.type, click.types.FloatParamType):
                floats.append(f"{name} {param.opts[-1]}")
                for bad in ("nan", "inf", "-inf"):
                    with pytest.raises(click.BadParameter, match="not a finite number"):
                        param.type.convert(bad, param, None)
                        pytest.fail(f"vbeam {name} {param.opts[-1]} takes {bad}")
    assert "simulate --snr" in floats and "beamform --angle" in floats and "track --min-score" in floats


@pytest.mark.parametrize("args", [
    ["simulate", "--preset", "sample", "--snr", "nan"],
    ["simulate", "--preset", "sample", "--rt60", "nan"],
    ["extract", "x.bag", "--start", "-inf"],
    ["track", "take", "--min-score", "nan"],
])
def test_a_non_finite_option_is_a_usage_error_naming_it(tmp_path: Path, args: list[str]) -> None:
    out = tmp_path / "s.bag"
    res = run(*args, "-o", out)
    option = next(a for a in args if a.startswith("--") and a != "--preset")
    assert res.exit_code == 2, res.output
    assert f"Invalid value for '{option}'" in res.output and "not a finite number" in res.output
    assert not out.exists()


def test_experiment_curves_refuse_a_non_finite_snr(tmp_path: Path) -> None:
    report = tmp_path / "report.csv"
    report.write_text("condition,method\n")
    res = run("experiment", "curves", f"nan={report}", "-o", tmp_path / "c")
    assert res.exit_code == 2 and "finite SNR" in res.output


class Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def test_jobs_are_capped_at_the_cores() -> None:
    cores = CORES

    @click.command()
    @jobs_option(0)
    def show(jobs: int) -> None:
        click.echo(f"jobs={jobs} workers={resolve_jobs(jobs)}")

    records = Records()
    log = logging.getLogger("vbcli")
    level = log.level
    log.addHandler(records)
    log.setLevel(logging.WARNING)
    try:
        res = CliRunner().invoke(show, ["-j", "10000"])
    finally:
        log.removeHandler(records)
        log.setLevel(level)
    assert res.exit_code == 0 and f"jobs={cores} workers={cores}" in res.output
    assert records.messages == [f"--jobs 10000 capped at {cores}, the number of cores"]
    assert f"jobs=0 workers={cores}" in CliRunner().invoke(show, []).output
    assert resolve_jobs(10_000) == cores


def test_quiet_silences_what_report_wrote(tmp_path: Path) -> None:
    from tests.commands.test_outputs import hyp_score

    a, b = hyp_score(tmp_path, "a"), hyp_score(tmp_path, "b")
    loud = CliRunner().invoke(cli, ["report", str(a), str(b), "--baseline", "a", "-o", str(tmp_path / "r1")])
    assert loud.exit_code == 0 and "wrote " in loud.stderr
    quiet = CliRunner().invoke(cli, ["report", str(a), str(b), "--baseline", "a", "-o", str(tmp_path / "r2"), "-q"])
    assert quiet.exit_code == 0 and "wrote" not in quiet.stderr and "| method |" in quiet.stdout
    assert (tmp_path / "r2" / "report.md").is_file()
    again = CliRunner().invoke(cli, ["report", str(a), str(b), "--baseline", "a", "-o", str(tmp_path / "r3")])
    assert "wrote " in again.stderr  # -q does not outlive its command


def test_experiment_takes_q_like_every_command() -> None:
    for args in (["experiment", "-q", "methods"], ["experiment", "methods", "-q"], ["-q", "experiment", "methods"]):
        res = run(*args)
        assert res.exit_code == 0, res.output
        assert "ds-aoi" in res.output.split()


def test_a_misspelt_command_gets_a_suggestion() -> None:
    res = run("simualte")
    assert res.exit_code == 2
    assert "No such command 'simualte'" in res.output and "Did you mean 'simulate'?" in res.output
    res = run("experiment", "sumary")
    assert res.exit_code == 2 and "Did you mean 'summary'?" in res.output
def test_log_messages_reach_each_invocations_stderr(tmp_path: Path) -> None:
    # the vbcli log handler writes to the stderr of the moment (CliRunner replaces it per invocation),
    # not to the stream of the first command run in the process
    refs = tmp_path / "refs"
    refs.mkdir()
    (refs / "text").write_text("a-1 hello world\na-2 good morning\n")
    hyp = tmp_path / "hyp.txt"
    hyp.write_text("a-1 hello world\n")
    for k in range(2):
        res = CliRunner().invoke(cli, ["score", "--decoder", "hyp", "--hyp", str(hyp), "--refs", str(refs),
                                       "-o", str(tmp_path / f"s{k}.json")])
        assert res.exit_code == 0, res.output
        assert "1 reference utterance(s) have no hypothesis" in res.stderr, k
