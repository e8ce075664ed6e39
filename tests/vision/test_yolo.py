"""YOLO decoding with tiny ONNX graphs that ignore the image and output a known tensor."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from vbcli.errors import DetectorError, UsageError  # noqa: E402
from vbcli.vision.detectors import DETECTORS  # noqa: E402
from vbcli.vision.yolo import letterbox, yolox_grid  # noqa: E402

SIZE = 64  # network input (px)


def constant_model(path, value: np.ndarray, size: int = SIZE):
    """An ONNX graph ``images (1, 3, size, size) -> value + 0 * mean(images)``."""
    const = numpy_helper.from_array(value.astype(np.float32), "value")
    zero = numpy_helper.from_array(np.array(0.0, np.float32), "zero")
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["value", "z"], ["output"]),
    ]
    graph = helper.make_graph(
        nodes, "const",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, list(value.shape))],
        initializer=[const, zero],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


IMAGE = np.zeros((32, 64, 3), np.uint8)  # letterboxed to 64 x 64: scale 1, 16 px bars top and bottom


def _v5_rows(n_classes=3):
    cells = 3 * sum((SIZE // s) ** 2 for s in (8, 16, 32))
    rows = np.zeros((cells, 5 + n_classes), np.float32)
    # (cx, cy, w, h) in letterboxed px, objectness, class scores
    rows[0, :5] = [20, 30, 10, 8, 0.9]
    rows[0, 5 + 2] = 0.8  # class 2, score 0.72
    rows[1, :5] = [21, 30, 10, 8, 0.8]  # overlaps row 0: NMS drops it
    rows[1, 5 + 2] = 0.8
    rows[2, :5] = [50, 40, 6, 6, 0.9]
    rows[2, 5 + 1] = 0.5  # class 1, score 0.45
    return rows[None]


def test_yolov5_layout_scores_nms_and_unletterboxing(tmp_path):
    model = constant_model(tmp_path / "v5.onnx", _v5_rows())
    det = DETECTORS["yolo"](model=str(model), min_score=0.3)
    assert det.layout == "yolov5" and det.size == SIZE
    found = det(IMAGE)
    assert [d.label for d in found] == ["class2", "class1"]
    best = found[0]
    assert best.score == pytest.approx(0.72, abs=1e-6)
    # letterbox: the 32 px high image sits 16 px down
    assert (best.x, best.y, best.w, best.h) == pytest.approx((15.0, 30 - 4 - 16, 10.0, 8.0), abs=1e-4)
    only = DETECTORS["yolo"](model=str(model), min_score=0.3, class_name="class1")(IMAGE)
    assert len(only) == 1 and only[0].center == pytest.approx((50.0, 40.0 - 16.0), abs=1e-4)


def test_yolov8_layout_is_transposed_without_objectness(tmp_path):
    n = sum((SIZE // s) ** 2 for s in (8, 16, 32))  # 84 anchor points, as many as rows
    out = np.zeros((1, 4 + 80, n), np.float32)
    out[0, :4, 5] = [32, 32, 20, 10]
    out[0, 4 + 11, 5] = 0.9  # COCO 11 = stop sign
    out[0, :4, 6] = [10, 40, 4, 4]
    out[0, 4 + 0, 6] = 0.95  # a person
    model = constant_model(tmp_path / "v8.onnx", out)
    det = DETECTORS["yolo"](model=str(model), class_name="stop sign")
    assert det.layout == "yolov8"
    found = det(IMAGE)
    assert len(found) == 1 and found[0].label == "stop sign" and found[0].score == pytest.approx(0.9)
    assert found[0].center == pytest.approx((32.0, 16.0), abs=1e-4)


def test_yolox_raw_grid_outputs_are_decoded(tmp_path):
    grid, stride = yolox_grid(SIZE)
    rows = np.zeros((len(grid), 5 + 2), np.float32)
    k = 10  # a cell of the stride-8 grid
    gx, gy = grid[k]
    rows[k, :5] = [0.5, 0.25, np.log(3.0), np.log(2.0), 0.9]  # centre (gx + 0.5, gy + 0.25) * 8, size (24, 16)
    rows[k, 5 + 1] = 1.0
    model = constant_model(tmp_path / "x.onnx", rows[None])
    det = DETECTORS["yolo"](model=str(model))
    assert det.layout == "yolox"
    found = det(IMAGE)
    assert len(found) == 1 and found[0].score == pytest.approx(0.9)
    # YOLOX letterboxes to the top-left: no offset at all
    assert found[0].center == pytest.approx(((gx + 0.5) * 8, (gy + 0.25) * 8), abs=1e-4)
    assert (found[0].w, found[0].h) == pytest.approx((24.0, 16.0), abs=1e-3)


def test_class_names_file_and_unknown_class(tmp_path):
    model = constant_model(tmp_path / "v5.onnx", _v5_rows())
    names = tmp_path / "names.txt"
    names.write_text("speaker\nsign\nrobot\n")
    det = DETECTORS["yolo"](model=str(model), names=str(names), class_name="robot", min_score=0.3)
    assert det(IMAGE)[0].label == "robot"
    with pytest.raises(UsageError, match="'speaker', 'sign', 'robot'"):
        DETECTORS["yolo"](model=str(model), names=str(names), class_name="stop sign")
    names.write_text("a\nb\n")
    with pytest.raises(DetectorError, match="2 class names, but the model has 3"):
        DETECTORS["yolo"](model=str(model), names=str(names))


def test_bad_models(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(DetectorError, match="cannot load"):
        DETECTORS["yolo"](model=str(bad))
    with pytest.raises(DetectorError, match="not found"):
        DETECTORS["yolo"](model=str(tmp_path / "none.onnx"))
    cfg = tmp_path / "yolov4.cfg"
    cfg.write_text("[net]\n")
    with pytest.raises(DetectorError, match="Darknet") as err:
        DETECTORS["yolo"](model=str(cfg))
    assert "ONNX" in str(err.value)
    with pytest.raises(UsageError, match="--model"):
        DETECTORS["yolo"]()


def test_letterbox_geometry():
    img = np.full((100, 200, 3), 7, np.uint8)
    out, lb = letterbox(img, 64)
    assert out.shape == (64, 64, 3) and lb.scale == pytest.approx(0.32)
    assert lb.pad_x == 0 and lb.pad_y == 16
    assert out[0, 0, 0] == 114 and out[32, 32, 0] == 7
