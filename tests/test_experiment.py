from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from vbcli import experiment as ex
from vbcli.asr.report import CSV_COLUMNS
from vbcli.cli import cli
from vbcli.take import Take

REPORT_HEADER = ",".join(CSV_COLUMNS)


def _report(path: Path, rows: list[tuple[str, str, float, float | None, float | None]]) -> Path:
    """A vbeam report.csv: (condition, method, wer, rel_change, p_mapsswe)."""
    lines = [REPORT_HEADER]
    for cond, method, wer, rel, p in rows:
        lines.append(",".join([cond, method, f"{wer}", f"{wer - 5}", f"{wer + 5}",
                               "" if rel is None else f"{rel}", "0.9" if rel is not None else "",
                               "" if p is None else f"{p}", "", "8", "80", "1"]))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_tracking_summary_against_truth(full_take: Path) -> None:
    s = ex.tracking_summary(Take.open(full_take))
    # aoi 10, 9.5, 9.0, lost, 8.0 against truth 10, 9.6, 9.1, 8.6, 8.1 at the same stamps
    assert s.condition == "take" and s.frames == 5
    assert s.tracked_fraction == pytest.approx(0.8)
    assert s.error_mean_abs_deg == pytest.approx(0.075)
    assert s.bias_deg == pytest.approx(-0.075)
    assert s.error_rms_deg == pytest.approx(math.sqrt(3 * 0.01 / 4))
    assert s.error_median_abs_deg == pytest.approx(0.1) and s.error_max_abs_deg == pytest.approx(0.1)
    assert s.estimated_in_view_fraction == pytest.approx(0.8)
    assert s.detection_rate == pytest.approx(0.8)
    assert s.true_mean_abs_aoi_deg == pytest.approx(9.08)
    # speech segments start at 0.10 s: frames at 0.133, 0.2, 0.267 s
    assert s.true_mean_abs_aoi_speech_deg == pytest.approx(8.6)
    assert s.tracked_mean_abs_aoi_deg == pytest.approx(9.125)
    assert math.isnan(s.snr_db)


def test_wer_curves_and_chart(tmp_path: Path) -> None:
    a = _report(tmp_path / "5.csv", [("NST-1", "beamformit", 80.0, None, None), ("NST-1", "ds-aoi", 70.0, -12.5, 0.01)])
    b = _report(tmp_path / "15.csv", [("NST-1", "beamformit", 40.0, None, None), ("NST-1", "ds-aoi", 38.0, -5.0, 0.3)])
    points = ex.wer_curves({15.0: b, 5.0: a})
    assert [(p.method, p.snr_db, p.wer_percent) for p in points] == [
        ("beamformit", 5.0, 80.0), ("beamformit", 15.0, 40.0), ("ds-aoi", 5.0, 70.0), ("ds-aoi", 15.0, 38.0)]
    assert points[2].rel_change_percent == -12.5 and math.isnan(points[0].rel_change_percent)
    rows = list(csv.DictReader(ex.curves_csv(points).splitlines()))
    assert rows[3]["snr_db"] == "15" and rows[3]["wer_percent"] == "38"
    png = tmp_path / "c.png"
    ex.plot_wer_curves(points, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_paper_comparison_negates_the_relative_change(tmp_path: Path) -> None:
    rows = ex.read_csv_rows(_report(tmp_path / "r.csv", [
        ("NST-1", "beamformit", 80.0, None, None), ("NST-1", "ds-aoi", 70.0, -12.5, 0.01),
        ("NST-1", "beamformit-aoi", 84.0, 5.0, 0.5)]))
    md = ex.paper_comparison(rows, "SNR 5 dB")
    line = next(x for x in md.splitlines() if x.startswith("| NST-1"))
    assert line == "| NST-1 | 6.0 | -5.0 | 12.2 | +12.5* | 80.0 |"
    assert "| VbST-2 | 5.2 | n/a | 9.7 | n/a | n/a |" in md


def test_concat_refuses_different_headers(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("x,y\n1,2\n")
    (tmp_path / "b.csv").write_text("x,y\n3,4\n")
    (tmp_path / "c.csv").write_text("x,z\n3,4\n")
    assert ex.concat_csv([tmp_path / "a.csv", tmp_path / "b.csv"]) == "x,y\n1,2\n3,4\n"
    result = CliRunner().invoke(cli, ["experiment", "concat", str(tmp_path / "a.csv"), str(tmp_path / "c.csv")])
    assert result.exit_code == 1 and "c.csv: columns" in result.output


def test_cli_aoi_curves_summary(full_take: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    track = tmp_path / "tracking.csv"
    result = runner.invoke(cli, ["experiment", "aoi", str(full_take), "-o", str(track)])
    assert result.exit_code == 0, result.output
    row = ex.read_csv_rows(track)[0]
    assert float(row["error_mean_abs_deg"]) == pytest.approx(0.075)
    rep = _report(tmp_path / "snr5" / "report" / "report.csv", [("NST-1", "beamformit", 80.0, None, None),
                                                               ("NST-1", "ds-aoi", 70.0, -12.5, 0.01)])
    (rep.parent / "report.md").write_text("| method | NST-1 |\n")
    result = runner.invoke(cli, ["experiment", "curves", f"5={rep}", "-o", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "wer_vs_snr.png").is_file()
    result = runner.invoke(cli, ["experiment", "curves", f"{rep}", "-o", str(tmp_path), "--overwrite"])
    assert result.exit_code == 2 and "SNR=REPORT.csv" in result.output
    result = runner.invoke(cli, ["experiment", "summary", str(rep), "--curves", str(tmp_path / "wer_vs_snr.csv"),
                                 "--tracking", str(track)])
    assert result.exit_code == 0, result.output
    assert "## WER, SNR 5 dB" in result.output and "| NST-1 | 6.0 | n/a | 12.2 | +12.5* | 80.0 |" in result.output
    assert "| take | n/a |  | 9.08 | 9.12 | 0.07 |" in result.output
    pooled = tmp_path / "all" / "pooled.csv"
    pooled.parent.mkdir()
    head = "test,kind,baseline,system,cells,strata,utterances,words,wer_a_percent,wer_b_percent,rel_change_percent,"
    pooled.write_text(head + "prob_b_better,p_bootstrap,p_mapsswe\n"
                      "ds-aoi vs beamformit,method,beamformit,ds-aoi,16,x,960,8123,80,70,-12.5,0.999,0.002,0.0004\n")
    result = runner.invoke(cli, ["experiment", "summary", str(rep), "--pooled", str(pooled)])
    assert result.exit_code == 0, result.output
    out = result.output
    assert out.index("## Verdicts: pooled over conditions and SNRs") < out.index("## WER, SNR 5 dB")
    # the report's pooled table (a pooled.csv without the CI columns: n/a) with the verdict beside it
    assert "| `ds-aoi` vs `beamformit` | 16 | 960 | 8123 | 80.0 | 70.0 | -12.5* | 0.999 | [n/a, n/a] | 0.002 | " \
        "0.0004 | D&S+AOI better than BeamformIt (8.0-15.7 % lower WER at 5 dB) | agrees (significant) |" in out


def test_plot_aoi_from_the_timeline(full_take: Path, tmp_path: Path) -> None:
    png = tmp_path / "aoi.png"
    result = CliRunner().invoke(cli, ["experiment", "plot-aoi", str(full_take), "-o", str(png)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:4] == b"\x89PNG"
    result = CliRunner().invoke(cli, ["experiment", "plot-aoi", str(full_take), "-o", str(png)])
    assert result.exit_code == 1 and "exists" in result.output


def test_experiment_eval_keeps_each_reference_apart(full_take: Path, tmp_path: Path) -> None:
    import dataclasses

    from vbcli.audio import read_audio, write_audio
    from vbcli.take import AudioStream, file_ref

    clean, fs = read_audio(full_take / "truth/clean.wav")
    write_audio(full_take / "truth/clean_direct.wav", clean[0], fs, "PCM_16")
    stream = AudioStream(file_ref(full_take, "truth/clean_direct.wav"), fs, 1, clean.shape[1], "PCM_16", 0)
    Take.open(full_take).update(lambda m: m.with_streams(
        truth=dataclasses.replace(m.streams.truth, clean_direct=stream)))
    out = tmp_path / "eval.csv"
    res = CliRunner().invoke(cli, ["experiment", "eval", str(full_take), "-o", str(out)])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(out.open()))
    assert {(r["beam"], r["reference"]) for r in rows} == {
        (b, ref) for b in ("(input ch1)", "ref") for ref in ("direct", "early")}
    direct = {r["beam"]: float(r["si_sdr_db"]) for r in rows if r["reference"] == "direct"}
    assert direct["ref"] > 40  # beams/ref.wav is clean.wav's samples: against itself
    table = ex.eval_means(rows)
    assert "| direct | `ref` | 1 |" in table and "| early | `ref` | 1 |" in table


def test_experiment_imports_none_of_the_statistics() -> None:
    import subprocess
    import sys

    code = ("import sys, vbcli.experiment; print(sorted(m for m in sys.modules if m.startswith('vbcli.asr')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['vbcli.asr', 'vbcli.asr.pooledtable']"


def _score_file(path: Path, system: str, speakers: list[tuple[str, int, int, int]]) -> Path:
    doc = {"schema": "vbeam.score", "system": system,
           "speakers": [{"spk": s, "utterances": u, "words": n, "errors": e} for s, u, n, e in speakers]}
    path.write_text(json.dumps(doc))
    return path


def test_voices_pools_each_speaker_over_the_cells(tmp_path: Path) -> None:
    a1 = _score_file(tmp_path / "a1.json", "map", [("slt", 2, 10, 5), ("awb", 1, 8, 0)])
    a2 = _score_file(tmp_path / "a2.json", "map", [("slt", 3, 30, 3)])
    b1 = _score_file(tmp_path / "b1.json", "bundled", [("slt", 2, 10, 9)])
    rows = {(r["system"], r["speaker"]): r for r in ex.speaker_rows([a1, a2, b1])}
    assert (rows[("map", "slt")]["words"], rows[("map", "slt")]["errors"], rows[("map", "slt")]["cells"]) == (40, 8, 2)
    assert rows[("map", "slt")]["wer_percent"] == pytest.approx(20.0)
    assert rows[("map", "all")]["words"] == 48 and rows[("map", "all")]["cells"] == 2
    assert rows[("map", "all")]["wer_percent"] == pytest.approx(100 * 8 / 48)
    assert rows[("bundled", "all")]["wer_percent"] == pytest.approx(90.0) and ("bundled", "awb") not in rows
    res = CliRunner().invoke(cli, ["experiment", "voices", str(a1), str(a2), str(b1), "-o", str(tmp_path / "v.csv")])
    assert res.exit_code == 0, res.output
    assert "| slt | 20.0 (40) | 90.0 (10) |" in res.output and "| awb | 0.0 (8) |  |" in res.output
    assert (tmp_path / "v.csv").read_text().splitlines()[0] == ",".join(ex.SPEAKER_COLUMNS)
    (tmp_path / "bad.json").write_text(json.dumps({"system": "x", "speakers": [{"spk": "slt", "words": 3}]}))
    res = CliRunner().invoke(cli, ["experiment", "voices", str(tmp_path / "bad.json")])
    assert res.exit_code == 1 and "bad.json: speakers[0] lacks 'spk' or a count" in res.output
