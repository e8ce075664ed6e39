from __future__ import annotations

import json
import shutil
from pathlib import Path

from click.testing import CliRunner

from vbcli.cli import cli
from vbcli.takecheck import validate_take


def run(*args: str):
    return CliRunner().invoke(cli, list(args))


def test_version_and_help_list_commands() -> None:
    res = run("--version")
    assert res.exit_code == 0 and res.output.startswith("vbeam 0.")
    res = run("--help")
    assert res.exit_code == 0
    assert "info" in res.output and "validate" in res.output


def test_unknown_command_is_a_usage_error() -> None:
    res = run("frobnicate")
    assert res.exit_code == 2


def test_valid_take_validates(full_take: Path) -> None:
    assert validate_take(full_take) == []
    res = run("validate", str(full_take))
    assert res.exit_code == 0


def test_info_text_and_json(full_take: Path) -> None:
    res = run("info", str(full_take))
    assert res.exit_code == 0
    assert "4 ch, 16000 Hz" in res.output and "2.000 s" in res.output
    assert "WER 25.00 %" in res.output
    res = run("info", "--json", str(full_take))
    data = json.loads(res.output)
    assert data["streams"]["audio"]["samples"] == 32000
    assert data["streams"]["frames"]["count"] == 5


def test_info_on_missing_take_exits_1_with_hint(tmp_path: Path) -> None:
    res = run("info", str(tmp_path / "nothing"))
    assert res.exit_code == 1
    assert "not a take directory" in res.output and "vbeam extract" in res.output


def _problems(take: Path) -> list[str]:
    return [str(p) for p in validate_take(take)]


def test_validate_finds_missing_file(full_take: Path) -> None:
    (full_take / "joints.csv").unlink()
    assert _problems(full_take) == [f"{full_take / 'joints.csv'}: missing (listed in take.json)"]


def test_validate_finds_truncated_audio(full_take: Path) -> None:
    path = full_take / "audio.wav"
    path.write_bytes(path.read_bytes()[:-1000])
    probs = _problems(full_take)
    assert len(probs) == 1 and "audio.wav" in probs[0] and "truncated" in probs[0]


def test_validate_checks_the_early_image_and_info_shows_it(full_take: Path) -> None:
    res = run("info", str(full_take))
    assert res.exit_code == 0 and "clean, clean_early" in res.output
    assert json.loads(run("info", "--json", str(full_take)).output)["streams"]["truth"]["clean_early"] is True
    path = full_take / "truth/clean_early.wav"
    path.write_bytes(path.read_bytes()[:-1000])
    probs = _problems(full_take)
    assert len(probs) == 1 and "clean_early.wav" in probs[0] and "truncated" in probs[0]
    path.unlink()
    assert _problems(full_take) == [f"{path}: missing (listed in take.json)"]


def test_validate_finds_modified_file(full_take: Path) -> None:
    path = full_take / "refs/text"
    text = path.read_text()
    path.write_text(text.replace("hello", "hallo"))
    assert _problems(full_take) == [f"{path}: sha256 differs from take.json (the file was modified)"]


def test_validate_finds_wrong_csv_header(full_take: Path) -> None:
    _rewrite_keeping_ref(full_take, "aoi.csv", lambda t: t.replace("aoi_deg", "angle", 1))
    probs = _problems(full_take)
    assert len(probs) == 1 and "aoi.csv" in probs[0] and "wrong header" in probs[0]


def test_validate_finds_backwards_stamps(full_take: Path) -> None:
    def swap(text: str) -> str:
        lines = text.splitlines()
        lines[2], lines[3] = lines[3], lines[2]
        return "\n".join(lines) + "\n"

    _rewrite_keeping_ref(full_take, "joints.csv", swap)
    probs = _problems(full_take)
    assert len(probs) == 1 and "joints.csv" in probs[0] and "backwards" in probs[0]


def test_validate_finds_missing_frame_and_segment_mismatch(full_take: Path) -> None:
    (full_take / "frames/000003.png").unlink()
    _rewrite_keeping_ref(full_take, "refs/segments", lambda t: t + "slt-x-0003 rec 1.9 5.0\n")
    probs = _problems(full_take)
    assert any("000003.png: frame listed in the index is missing" in p for p in probs)
    assert any("ids without a transcript in text: slt-x-0003" in p for p in probs)
    assert any("segments end after the audio (2.000 s)" in p for p in probs)


def test_validate_cli_exits_1_and_names_each_problem(full_take: Path) -> None:
    (full_take / "joints.csv").unlink()
    (full_take / "camera.json").unlink()
    res = run("validate", str(full_take))
    assert res.exit_code == 1
    assert "joints.csv: missing" in res.output and "camera.json: missing" in res.output
    assert "2 problem(s) found" in res.output


def test_validate_corrupt_and_future_manifest(full_take: Path) -> None:
    manifest = full_take / "take.json"
    data = json.loads(manifest.read_text())
    data["version"] = "3.1"
    manifest.write_text(json.dumps(data))
    probs = _problems(full_take)
    assert len(probs) == 1 and "newer than this vbeam" in probs[0]
    manifest.write_text("not json")
    res = run("validate", str(full_take))
    assert res.exit_code == 1 and "take.json" in res.output and "not valid JSON" in res.output


def test_validate_does_not_modify_the_take(full_take: Path) -> None:
    before = {p: p.read_bytes() for p in full_take.rglob("*") if p.is_file()}
    (full_take / "joints.csv").unlink()
    del before[full_take / "joints.csv"]
    run("validate", str(full_take))
    after = {p: p.read_bytes() for p in full_take.rglob("*") if p.is_file()}
    assert after == before


def _rewrite_keeping_ref(take: Path, rel: str, change) -> None:
    """Edit a file and update its FileRef, so only the content check can catch it."""
    import hashlib

    path = take / rel
    path.write_text(change(path.read_text()))
    manifest = take / "take.json"
    text = manifest.read_text()
    data = json.loads(text)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()

    def fix(node):
        if isinstance(node, dict):
            if node.get("path") == rel and "sha256" in node:
                node["sha256"] = digest
                node["bytes"] = path.stat().st_size
            for v in node.values():
                fix(v)
        elif isinstance(node, list):
            for v in node:
                fix(v)

    fix(data)
    manifest.write_text(json.dumps(data))


def test_warnings_carry_the_vbeam_prefix_without_v_or_q(full_take: Path, capsys) -> None:
    import logging

    from vbcli.commands.options import LOG

    run("info", str(full_take))
    handlers = [h for h in LOG.handlers if getattr(h, "_vbeam", False)]
    assert len(handlers) == 1
    fmt = handlers[0].formatter
    assert fmt is not None
    record = logging.LogRecord("vbcli.x", logging.WARNING, __file__, 1, "careful", None, None)
    assert fmt.format(record) == "vbeam: WARNING: careful"


def _set_gaps(take: Path, gaps: list[dict], version: str | None = None) -> None:
    manifest = take / "take.json"
    data = json.loads(manifest.read_text())
    data["streams"]["audio"]["gaps"] = gaps
    if version:
        data["version"] = version
    manifest.write_text(json.dumps(data))


def test_info_and_validate_show_the_channel_of_a_gap(full_take: Path) -> None:
    _set_gaps(full_take, [{"kind": "gap", "start_sample": 1600, "length_samples": 320, "stamp_ns": 5, "channel": "ch2"},
                          {"kind": "overlap", "start_sample": 8000, "length_samples": 16, "stamp_ns": 6,
                           "channel": None}])
    assert validate_take(full_take) == []
    res = run("info", str(full_take))
    assert res.exit_code == 0
    assert "gap       ch2: at sample 1600 (0.100 s), 320 samples" in res.output
    assert "overlap   all channels: at sample 8000 (0.500 s), 16 samples" in res.output
    listed = json.loads(run("info", "--json", str(full_take)).output)["streams"]["audio"]["gap_list"]
    assert [(g["channel"], g["start_sample"], g["length_samples"]) for g in listed] == [("ch2", 1600, 320),
                                                                                        (None, 8000, 16)]
    _set_gaps(full_take, [{"kind": "gap", "start_sample": 1600, "length_samples": 320, "stamp_ns": 5, "channel": "ch9"}])
    assert _problems(full_take) == [f"{full_take / 'audio.wav'}: gap at sample 1600 (+320) in ch9: no channel "
                                    "'ch9' in channel_names (ch1, ch2, ch3, ch4)"]


def test_a_1_1_take_without_gap_channels_still_reads(full_take: Path) -> None:
    _set_gaps(full_take, [{"kind": "gap", "start_sample": 1600, "length_samples": 320, "stamp_ns": 5}], version="1.1")
    assert validate_take(full_take) == []
    res = run("info", str(full_take))
    assert res.exit_code == 0 and "(vbeam.take 1.1)" in res.output
    assert "gap       all channels: at sample 1600 (0.100 s), 320 samples" in res.output


def test_validate_reports_stray_partial_outputs(full_take: Path) -> None:
    """What an interrupted command left, in the take and beside it (a killed extract's take-to-be)."""
    (full_take / "beams" / ".ds.wav.partial-ab12cd.wav").write_bytes(b"RIFF")
    (full_take / ".audio.mp3.partial").write_bytes(b"\xff\xfb")
    aside = full_take.parent / ".take.partial-x1y2z3"
    (aside / "frames").mkdir(parents=True)
    (aside / "frames" / "000000.jpg").write_bytes(b"\xff\xd8")
    (full_take.parent / ".takeover.partial-q").mkdir()  # another output's: not this take's
    res = run("validate", str(full_take))
    assert res.exit_code == 1
    lines = [line for line in res.output.splitlines() if "partial output left by an interrupted" in line]
    assert [line.split(": ")[0] for line in lines] == [
        f"{aside}/", f"{full_take}/.audio.mp3.partial", f"{full_take}/beams/.ds.wav.partial-ab12cd.wav"]
    assert "1 problem" not in res.output and "3 problem(s) found" in res.output
    for stray in lines:
        path = Path(stray.split(": ")[0])
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    assert run("validate", str(full_take)).output == f"{full_take}: ok\n"
    assert run("validate", "-q", str(full_take)).output == ""


def test_file_refs_are_the_manifests_files_wherever_they_sit(full_take: Path) -> None:
    from vbcli.take import Take, to_dict
    from vbcli.takecheck import file_refs, own_files

    streams = json.loads((full_take / "take.json").read_text())["streams"]
    found = sorted(ref["path"] for ref in file_refs(streams))
    assert found == sorted(p.relative_to(full_take).as_posix() for p in full_take.rglob("*")
                           if p.is_file() and p.name != "take.json" and p.parent.name != "frames")
    assert found == sorted(r["path"] for r in file_refs(to_dict(Take.open(full_take).manifest.streams)))
    assert own_files(Take.open(full_take))[0] == ["take.json", *(r["path"] for r in file_refs(streams))]
    nested = {"a": [{"path": "x", "sha256": None, "bytes": 1}, ({"b": {"path": "y", "sha256": "s", "bytes": 2}},)],
              "more": {"path": "z", "sha256": "s", "bytes": 3, "fingerprint": "f"},  # a SourceFile: not the take's
              "odd": {"path": 1, "sha256": "s", "bytes": 0}}
    assert [r["path"] for r in file_refs(nested)] == ["x", "y"]
