"""The CLI boundary shared by every command (vbcli/commands/options.py)."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from vbcli.cli import cli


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
