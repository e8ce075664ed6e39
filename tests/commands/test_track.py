"""``vbeam track`` through the CLI: outputs, --eval, --plot, -o -, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from tests.vision import testframes as tf
from vbcli.cli import cli
from vbcli.take import TABLES, Take, read_table

FPS = 30.0


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """3 s: the sign sweeps from 20 deg left to 20 deg right, hidden for 0.2 s in the middle."""
    n = 60
    t = np.arange(n) / FPS
    aoi = 20.0 * np.cos(np.pi * t / t[-1])
    hidden = (t > 0.9) & (t < 1.1)
    pan = np.radians(5.0) * np.ones(n)
    root = tmp_path_factory.mktemp("takes") / "sweep"
    return tf.render_take(root, aoi, fps=FPS, size_px=np.linspace(40, 120, n), rows_px=220,
                          hidden=hidden, head_pan_rad=pan, seed=5)


def _run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_writes_aoi_into_the_take_and_evaluates(take, tmp_path):
    plot = tmp_path / "aoi.png"
    res = _run("track", take, "--eval", "--json", "--plot", plot, "--jobs", "2", "--overwrite")
    assert res.exit_code == 0, res.output
    figures = json.loads(res.output)
    assert figures["median_abs_deg"] < 0.3 and figures["p95_abs_deg"] < 1.0
    assert figures["detection_rate_pct"] == pytest.approx(100.0)
    opened = Take.open(take)
    stream = opened.manifest.streams.aoi
    assert stream is not None and stream.rows == 60 and stream.made_by == "track"
    assert opened.manifest.provenance[-1].command == "track"
    table = read_table(opened.file(stream.file.path), TABLES["aoi"])
    assert set(table["state"]) == {"tracked", "coasting"}
    # azimuth in the robot frame = AOI + head pan (5 deg)
    np.testing.assert_allclose(table["azimuth_deg"], table["aoi_deg"] + 5.0)
    assert plot.stat().st_size > 10_000


def test_text_eval_has_units_and_stdout_output_leaves_take_untouched(take):
    before = (take / "take.json").read_text()
    res = _run("track", take, "-o", "-", "--eval")
    assert res.exit_code == 0, res.output
    assert (take / "take.json").read_text() == before
    lines = res.stdout.splitlines()
    assert lines[0].startswith("stamp_ns,aoi_deg,confidence,state")
    assert len(lines) == 61
    assert "median: " in res.stderr and " deg" in res.stderr and " %" in res.stderr


def test_jobs_give_the_same_timeline(take, tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert _run("track", take, "-o", a, "--jobs", "1").exit_code == 0
    assert _run("track", take, "-o", b, "--jobs", "2").exit_code == 0
    assert a.read_text() == b.read_text()


def test_existing_output_needs_overwrite(take, tmp_path):
    out = tmp_path / "x.csv"
    out.write_text("keep")
    res = _run("track", take, "-o", out)
    assert res.exit_code == 1 and "output exists" in res.output and "--overwrite" in res.output
    assert out.read_text() == "keep"


def test_option_for_another_detector_is_a_usage_error(take):
    res = _run("track", take, "--marker-id", "3")
    assert res.exit_code == 2 and "--marker-id" in res.output and "sign detector" in res.output


def test_take_without_frames(tmp_path):
    from vbcli.geometry import KINECT
    from vbcli.take import Source, create_take, new_manifest, write_manifest

    with create_take(tmp_path / "empty") as root:
        write_manifest(root, new_manifest(KINECT, Source(kind="wav"), 0))
    res = _run("track", tmp_path / "empty")
    assert res.exit_code == 1 and "no frames stream" in res.output and "Hint:" in res.output


def test_unreadable_frame_writes_nothing(take, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(take, broken)
    (broken / "frames/000010.jpg").write_bytes(b"not a jpeg")
    if (broken / "aoi.csv").exists():
        (broken / "aoi.csv").unlink()
    res = _run("track", broken, "--overwrite")
    assert res.exit_code == 1 and "000010.jpg" in res.output and "not a readable image" in res.output
    assert not (broken / "aoi.csv").exists()


def test_frames_without_stamps(take, tmp_path):
    import shutil

    from vbcli.take import write_table

    nostamp = tmp_path / "nostamp"
    shutil.copytree(take, nostamp)
    idx = read_table(nostamp / "frames.csv", TABLES["frames"])
    idx["stamp_ns"] = np.zeros_like(idx["stamp_ns"])
    write_table(nostamp / "frames.csv", TABLES["frames"], idx, overwrite=True)
    res = _run("track", nostamp, "-o", "-")
    assert res.exit_code == 1 and "no time stamps" in res.output


def test_eval_without_truth(tmp_path):
    root = tf.render_take(tmp_path / "t", np.zeros(3))
    opened = Take.open(root)
    opened.update(lambda m: m.with_streams(truth=None))
    res = _run("track", root, "--eval")
    assert res.exit_code == 1 and "ground-truth" in res.output
    assert not (root / "aoi.csv").exists()


def test_yolo_bad_model_and_unknown_class_through_the_cli(take, tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"junk")
    res = _run("track", take, "--detector", "yolo", "--model", bad, "-o", "-")
    assert res.exit_code == 1 and "cannot load" in res.output
    cells = 3 * sum((64 // s) ** 2 for s in (8, 16, 32))
    value = numpy_helper.from_array(np.zeros((1, cells, 85), np.float32), "value")
    zero = numpy_helper.from_array(np.array(0.0, np.float32), "zero")
    graph = helper.make_graph(
        [helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
         helper.make_node("Mul", ["m", "zero"], ["z"]), helper.make_node("Add", ["value", "z"], ["output"])],
        "g", [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 64, 64])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, cells, 85])], initializer=[value, zero])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    path = tmp_path / "m.onnx"
    onnx.save(model, str(path))
    res = _run("track", take, "--detector", "yolo", "--model", path, "--class", "speaker", "-o", "-")
    assert res.exit_code == 2 and "'stop sign'" in res.output and "'person'" in res.output
    res = _run("track", take, "--detector", "yolo", "--model", path, "--class", "stop sign", "-o", "-")
    assert res.exit_code == 0 and res.output.count("lost") == 60  # nothing detected: lost throughout
