"""Template matching under scale and rotation; the face detector's model handling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.vision import testframes as tf
from vbcli.errors import DetectorError, UsageError
from vbcli.vision.detectors import DETECTORS
from vbcli.vision.face import FaceDetector, bundled_cascade


def _template(rng):
    img = np.full((150, 200, 3), 230, np.uint8)
    for _ in range(25):
        c = tuple(int(v) for v in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, 180)), int(rng.integers(0, 130))
        cv2.rectangle(img, (x, y), (x + int(rng.integers(8, 40)), y + int(rng.integers(8, 40))), c, -1)
    cv2.putText(img, "VBEAM", (20, 90), cv2.FONT_HERSHEY_DUPLEX, 1.6, (20, 20, 120), 3)
    cv2.circle(img, (160, 40), 18, (200, 60, 10), 4)
    return img


def _paste(frame, tpl, cx, cy, scale, angle):
    h, w = tpl.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), angle, scale)
    m[:, 2] += np.array([cx, cy]) - np.array([w / 2, h / 2])
    warped = cv2.warpAffine(tpl, m, (frame.shape[1], frame.shape[0]))
    mask = cv2.warpAffine(np.full((h, w), 255, np.uint8), m, (frame.shape[1], frame.shape[0]))
    frame[mask > 128] = warped[mask > 128]


@pytest.mark.parametrize(("scale", "angle", "features"),
                         [(1.0, 0.0, "orb"), (0.6, 30.0, "orb"), (1.4, -75.0, "orb"), (0.8, 180.0, "orb"),
                          (0.7, 45.0, "sift")])
def test_template_found_under_scale_and_rotation(tmp_path, scale, angle, features):
    rng = np.random.default_rng(21)
    tpl = _template(rng)
    path = tmp_path / "target.png"
    cv2.imwrite(str(path), tpl)
    det = DETECTORS["template"](template=str(path), features=features)
    frame = tf.background(rng)
    cx, cy = 330.4, 250.7
    _paste(frame, tpl, cx, cy, scale, angle)
    found = det(tf.jpeg(frame, 85))
    assert found and found[0].label == "target"
    assert np.hypot(found[0].center[0] - cx, found[0].center[1] - cy) < 2.0
    assert det(tf.background(rng)) == []  # no false match on clutter


def test_template_errors(tmp_path):
    with pytest.raises(UsageError, match="--template"):
        DETECTORS["template"]()
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((50, 50, 3), 128, np.uint8))
    with pytest.raises(DetectorError, match="features"):
        DETECTORS["template"](template=str(flat))
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"nope")
    with pytest.raises(DetectorError, match="not a readable image"):
        DETECTORS["template"](template=str(bad))


def test_face_without_any_model_says_what_to_give():
    if bundled_cascade() is not None:
        pytest.skip("this OpenCV ships its cascades")
    with pytest.raises(DetectorError) as err:
        FaceDetector()
    assert "yunet" in str(err.value).lower() and "model" in str(err.value).lower()


def test_face_bad_models(tmp_path):
    bad = tmp_path / "faces.onnx"
    bad.write_bytes(b"\x00")
    with pytest.raises(DetectorError, match="YuNet"):
        FaceDetector(model=str(bad))
    xml = tmp_path / "c.xml"
    xml.write_text("<opencv_storage></opencv_storage>")
    with pytest.raises(DetectorError, match="cascade|Haar"):
        FaceDetector(model=str(xml))
    with pytest.raises(DetectorError, match="not found"):
        FaceDetector(model=str(tmp_path / "missing.onnx"))


def test_yunet_outputs_are_decoded_through_face_detector_yn(tmp_path):
    """A constant graph with YuNet's 12 outputs (cls/obj/bbox/kps per stride 8, 16, 32)."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    size = 64
    outs, inits, nodes = [], [numpy_helper.from_array(np.array(0.0, np.float32), "zero")], []
    nodes += [helper.make_node("ReduceMean", ["input"], ["m"], keepdims=0), helper.make_node("Mul", ["m", "zero"], ["z"])]
    for kind, width in (("cls", 1), ("obj", 1), ("bbox", 4), ("kps", 10)):
        for s in (8, 16, 32):
            cells = (size // s) ** 2
            value = np.zeros((1, cells, width), np.float32)
            if s == 8:
                idx = 2 * (size // 8) + 3  # row 2, column 3
                value[0, idx] = {"cls": [0.9], "obj": [0.9], "bbox": [0.5, 0.5, np.log(2.0), np.log(3.0)],
                                 "kps": np.full(10, 0.5)}[kind]
            name = f"{kind}_{s}"
            inits.append(numpy_helper.from_array(value, name + "_v"))
            nodes.append(helper.make_node("Add", [name + "_v", "z"], [name]))
            outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(value.shape)))
    graph = helper.make_graph(nodes, "yunet_like",
                              [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, size, size])],
                              outs, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    path = tmp_path / "yunet.onnx"
    onnx.save(model, str(path))
    found = DETECTORS["face"](model=str(path))(np.zeros((size, size, 3), np.uint8))
    assert len(found) == 1 and found[0].label == "face"
    assert found[0].score == pytest.approx(0.9, abs=1e-5)
    # centre ((3 + 0.5) * 8, (2 + 0.5) * 8), size (2 * 8, 3 * 8)
    assert (found[0].x, found[0].y, found[0].w, found[0].h) == pytest.approx((20.0, 8.0, 16.0, 24.0), abs=1e-3)
