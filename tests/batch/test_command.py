"""``vbeam batch``'s command line: what it refuses before it starts a cluster, and --dry-run."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from vbcli.cli import cli


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, ["batch", *args])
    return result.exit_code, result.output


@pytest.mark.parametrize(("args", "message"), [
    (["--reproduce", "a.bag", "-o", "r"], "--reproduce simulates its bags"),
    (["-o", "r"], "no bags given"),
    (["a.bag", "--refs", "x", "-o", "r", "--utterances", "3"], "are for --reproduce"),
    (["--reproduce", "-o", "r", "--condition", "NST-9"], "unknown condition 'NST-9'"),
    (["--reproduce", "-o", "r", "--method", "ds"], "baseline 'beamformit' is not one of the methods"),
    (["a.bag", "b.bag", "--refs", "x", "-o", "r"], "one reference (--refs) per bag: 2 bags, 1 references"),
    (["--reproduce", "-o", "r", "--scheduler", "tcp://h:1", "--workers", "2"], "give --scheduler or --workers"),
    (["--reproduce", "-o", "r", "--method", "beamformit", "--method", "ds+wiener"], "unknown method 'ds+wiener'"),
    (["--reproduce", "-o", "r", "--recogniser", "kaldi"], "Invalid value for '--recogniser'"),
    (["a.bag", "--refs", "x", "-o", "r", "--method", "pf"], "unknown method 'pf'"),
])
def test_usage_errors_exit_2_naming_the_problem(args, message):
    code, out = run(*args)
    assert code == 2 and message in out, out


def test_a_folder_of_other_files_is_not_written_into_without_overwrite(tmp_path: Path):
    (tmp_path / "mine.txt").write_text("keep")
    code, out = run("a.bag", "--refs", "x", "--method", "ds", "--baseline", "ds", "-o", str(tmp_path))
    assert code == 1 and f"output exists: {tmp_path}" in out and "--overwrite" in out


def test_dry_run_prints_every_step_and_runs_nothing(tmp_path: Path):
    code, out = run("--reproduce", "-o", "res", "--utterances", "1", "--snr", "5", "--snr", "7.5",
                    "--condition", "NST-1", "--method", "beamformit", "--method", "ds-aoi+pf", "--seed", "4",
                    "--train-utterances", "9", "--dry-run")
    assert code == 0, out
    lines = [line.split(" -m vbcli ", 1)[1] for line in out.splitlines()]
    # train, adapt, lm, images; per SNR mix, extract, track, 2 beams and scores, eval, tracking, its report;
    # the pooled report, curves, 2 concats, summary
    assert len(lines) == 4 + 2 * (3 + 2 * 2 + 2 + 1) + 1 + 1 + 2 + 1
    assert lines[0] == "simulate -q --train --utterances 9 --seed 4 -o res/model/train --overwrite > res/model/train.txt"
    assert "simulate -q --mix-from res/images/NST-1 --snr 7.5 -o res/snr7.5/bags/NST-1.bag --overwrite " \
           "> res/snr7.5/bags/NST-1.txt" in lines
    assert "beamform -q res/snr5/NST-1 --method ds-aoi --postfilter --overwrite " \
           "> res/snr5/logs/NST-1-beamform-ds-aoi+pf.txt" in lines
    assert lines.index("track -q res/snr5/NST-1 --overwrite") < lines.index(
        "beamform -q res/snr5/NST-1 --method ds-aoi --postfilter --overwrite > res/snr5/logs/NST-1-beamform-ds-aoi+pf.txt")
    assert lines[-1].startswith("experiment summary res/snr5/report/report.csv res/snr7.5/report/report.csv --curves")
    assert "--pooled res/pooled/pooled.csv" in lines[-1]
    assert not (tmp_path / "res").exists()
