"""YOLO object detectors (ONNX) through OpenCV DNN.

Output layouts decoded (``layout``; ``auto`` tells them apart by shape):

* ``yolov5``: ``(1, N, 5 + C)`` rows ``cx, cy, w, h, objectness, class scores``
  (input pixels, 3 anchors per grid cell: ``N = 3 * sum((S / s)^2)``);
* ``yolov8``: ``(1, 4 + C, N)`` columns ``cx, cy, w, h, class scores`` (no objectness);
* ``yolox``: ``(1, N, 5 + C)`` like v5 but as exported by YOLOX without
  ``--decode_in_inference``: grid offsets and log sizes per stride 8, 16, 32,
  ``N = sum((S / s)^2)``; decoded here.  (``yolox-decoded``: already in pixels.)

Pre-processing: letterbox to ``S x S`` (v5/v8: centred, RGB, /255, pad 114;
YOLOX: top-left, BGR, 0..255, pad 114).  Scores ``objectness * class``,
threshold, per-class NMS (``cv2.dnn.NMSBoxes``), boxes mapped back to the image.

Darknet ``.cfg``/``.weights``: OpenCV 5 no longer reads them; the error says
how to convert to ONNX.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vbcli.errors import DetectorError, UsageError
from vbcli.vision.detection import Detection, check_image, sort_by_score

COCO_NAMES = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant",
    "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)
LAYOUTS = ("auto", "yolov5", "yolov8", "yolox", "yolox-decoded")
STRIDES = (8, 16, 32)

DARKNET_HINT = (
    "convert the model to ONNX first, e.g. for YOLOv3/v4 with the darknet2onnx script of "
    "pytorch-YOLOv4 (python demo_darknet2onnx.py yolov4.cfg coco.names yolov4.weights img.jpg 1) "
    "or retrain/export a current YOLO (Ultralytics: yolo export model=... format=onnx; "
    "YOLOX: python tools/export_onnx.py), then pass --model model.onnx"
)


@dataclass(frozen=True)
class Letterbox:
    scale: float
    pad_x: float
    pad_y: float


def letterbox(image: np.ndarray, size: int, centre: bool = True, fill: int = 114) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping the aspect ratio and pad to ``size x size``."""
    h, w = image.shape[:2]
    r = min(size / h, size / w)
    nw, nh = int(round(w * r)), int(round(h * r))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR) if (nw, nh) != (w, h) else image
    px = (size - nw) / 2 if centre else 0.0
    py = (size - nh) / 2 if centre else 0.0
    top, left = int(round(py - 0.1)), int(round(px - 0.1))
    out = cv2.copyMakeBorder(resized, top, size - nh - top, left, size - nw - left, cv2.BORDER_CONSTANT,
                             value=(fill, fill, fill))
    return np.asarray(out), Letterbox(r, float(left), float(top))


def read_names(path: str | None, count: int) -> tuple[str, ...]:
    """Class names from a file (one per line) or the COCO list for an 80-class model."""
    if path is not None:
        try:
            names = tuple(line.strip() for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip())
        except (OSError, UnicodeDecodeError) as exc:
            raise DetectorError(f"{path}: cannot read class names: {exc}") from exc
        if len(names) != count:
            raise DetectorError(f"{path}: {len(names)} class names, but the model has {count} classes")
        return names
    if count == len(COCO_NAMES):
        return COCO_NAMES
    return tuple(f"class{i}" for i in range(count))


def yolox_grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid cell offsets ``(N, 2)`` and strides ``(N,)`` of a YOLOX head at input ``size``."""
    grids, strides = [], []
    for s in STRIDES:
        n = size // s
        yy, xx = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        grids.append(np.stack([xx.ravel(), yy.ravel()], axis=1))
        strides.append(np.full(n * n, s))
    return np.concatenate(grids).astype(np.float32), np.concatenate(strides).astype(np.float32)


def guess_layout(shape: tuple[int, ...], size: int) -> str:
    """``yolov5``, ``yolov8`` or ``yolox`` from the output shape at input ``size``."""
    if len(shape) != 3:
        raise DetectorError(f"YOLO output of shape {shape}: expected 3 dimensions (1, N, 5 + C) or (1, 4 + C, N)")
    cells = sum((size // s) ** 2 for s in STRIDES)
    a, b = shape[1], shape[2]
    if b == cells:
        return "yolov8"
    if a == cells:
        return "yolox"
    if a == 3 * cells:
        return "yolov5"
    return "yolov8" if a < b else "yolov5"


def decode(
    output: np.ndarray, layout: str, size: int
) -> tuple[np.ndarray, np.ndarray]:
    """Raw network output -> boxes ``(N, 4)`` as ``cx, cy, w, h`` (letterboxed px) and scores ``(N, C)``."""
    out = np.asarray(output, dtype=np.float32)
    if out.ndim == 3:
        out = out[0]
    if layout == "yolov8":
        out = out.T
        return out[:, :4], out[:, 4:]
    boxes = out[:, :4].copy()
    if layout == "yolox":
        grid, stride = yolox_grid(size)
        if len(grid) != len(out):
            raise DetectorError(
                f"YOLOX output has {len(out)} rows, expected {len(grid)} for a {size} x {size} input",
                hint="give the model's input size with --input-size",
            )
        boxes[:, :2] = (boxes[:, :2] + grid) * stride[:, None]
        boxes[:, 2:] = np.exp(np.clip(boxes[:, 2:], -20, 20)) * stride[:, None]
    return boxes, out[:, 5:] * out[:, 4:5]


class YoloDetector:
    """An ONNX YOLO model; ``class_name`` keeps one class (all classes otherwise)."""

    def __init__(self, model: str | None = None, class_name: str | None = None, names: str | None = None,
                 min_score: float = 0.25, nms_iou: float = 0.45, input_size: int | None = None,
                 layout: str = "auto") -> None:
        if model is None:
            raise UsageError("the yolo detector needs --model FILE.onnx")
        path = Path(model)
        if path.suffix.lower() in (".cfg", ".weights") and not hasattr(cv2.dnn, "readNetFromDarknet"):
            raise DetectorError(
                f"{path}: a Darknet model, but OpenCV {cv2.__version__} no longer reads Darknet files",
                hint=DARKNET_HINT,
            )
        if not path.is_file():
            raise DetectorError(f"{path}: model file not found")
        if layout not in LAYOUTS:
            raise UsageError(f"unknown YOLO layout {layout!r}", hint=f"use one of {', '.join(LAYOUTS)}")
        try:
            if path.suffix.lower() in (".cfg", ".weights"):  # pragma: no cover - OpenCV 4 only
                cfg = path.with_suffix(".cfg")
                net = cv2.dnn.readNetFromDarknet(str(cfg), str(cfg.with_suffix(".weights")))  # type: ignore[attr-defined]
            else:
                net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as exc:
            raise DetectorError(
                f"{path}: OpenCV cannot load this model: {str(exc).strip().splitlines()[-1]}",
                hint="give an ONNX export of a YOLOv5/v8/YOLOX model",
            ) from exc
        self.net = net
        self.size = int(input_size or _onnx_input_size(path) or 640)
        self.layout = layout
        self.min_score = float(min_score)
        self.nms_iou = float(nms_iou)
        probe = self._forward(np.zeros((self.size, self.size, 3), np.uint8))
        if self.layout == "auto":
            self.layout = guess_layout(probe.shape, self.size)
        count = probe.shape[1] - 4 if self.layout == "yolov8" else probe.shape[-1] - 5
        if count < 1:
            raise DetectorError(f"{path}: output of shape {probe.shape} has no class scores")
        self.names = read_names(names, count)
        self.class_index: int | None = None
        if class_name is not None:
            if class_name not in self.names:
                raise UsageError(
                    f"class {class_name!r} is not one of the model's {count} classes",
                    hint="valid classes: " + ", ".join(repr(n) for n in self.names),
                )
            self.class_index = self.names.index(class_name)

    def _blob(self, image: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        yolox = self.layout.startswith("yolox")
        boxed, lb = letterbox(image, self.size, centre=not yolox)
        blob = cv2.dnn.blobFromImage(boxed, 1.0 if yolox else 1.0 / 255.0, swapRB=not yolox)
        return blob, lb

    def _forward(self, image: np.ndarray) -> np.ndarray:
        blob, _ = self._blob(image)
        self.net.setInput(blob)
        return np.asarray(self.net.forward())

    def __call__(self, image: np.ndarray) -> list[Detection]:
        image = check_image(image)
        blob, lb = self._blob(image)
        self.net.setInput(blob)
        raw = np.asarray(self.net.forward())
        boxes, scores = decode(raw, "yolox" if self.layout == "yolox" else self.layout, self.size)
        if self.class_index is not None:
            cls = np.full(len(scores), self.class_index)
            best = scores[:, self.class_index]
        else:
            cls = np.argmax(scores, axis=1)
            best = scores[np.arange(len(scores)), cls]
        keep = np.flatnonzero(best >= self.min_score)
        if keep.size == 0:
            return []
        b = boxes[keep]
        xywh = np.stack([(b[:, 0] - b[:, 2] / 2 - lb.pad_x) / lb.scale, (b[:, 1] - b[:, 3] / 2 - lb.pad_y) / lb.scale,
                         b[:, 2] / lb.scale, b[:, 3] / lb.scale], axis=1)
        out = []
        for c in np.unique(cls[keep]):
            sel = np.flatnonzero(cls[keep] == c)
            idx = cv2.dnn.NMSBoxes(xywh[sel].tolist(), best[keep][sel].tolist(), self.min_score, self.nms_iou)
            for i in np.asarray(idx, dtype=int).ravel():
                x, y, w, h = (float(v) for v in xywh[sel[i]])
                out.append(Detection(x, y, w, h, float(min(1.0, best[keep][sel[i]])), self.names[int(c)]))
        return sort_by_score(out)


def _onnx_input_size(path: Path) -> int | None:
    """The square input size declared in an ONNX file (needs the ``onnx`` package), else None."""
    try:
        import onnx
    except ImportError:  # pragma: no cover
        return None
    try:
        model = onnx.load(str(path), load_external_data=False)
        dims = model.graph.input[0].type.tensor_type.shape.dim
        h, w = dims[2].dim_value, dims[3].dim_value
    except Exception:  # noqa: BLE001 - any unreadable header just means "unknown"
        return None
    return int(h) if h and h == w and not math.isnan(h) else None
