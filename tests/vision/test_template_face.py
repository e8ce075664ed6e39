"""Template matching under scale and rotation; the face detector's model handling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vbcli.errors import DetectorError, UsageError
from vbcli.vision import testframes as tf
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
