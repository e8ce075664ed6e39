"""The detector registry of ``vbeam track --detector``: ``DETECTORS``.

A detector is a callable ``detector(image_bgr) -> list[Detection]`` taking an
``(H, W, 3)`` uint8 BGR image and returning detections sorted by score, best
first (``vbcli.vision.detection``).  ``DETECTORS[name](**options)`` builds one
with the options its entry declares; the detector's module (OpenCV) is
imported only then.  docs/extending.md: adding a detector.
"""

from __future__ import annotations

from pathlib import Path

from vbcli.registry import Entry, Option, Registry


def _min_score(default: float) -> Option:
    return Option("min_score", float, default, "drop detections scoring less (0..1).", min=0, max=1)


MODEL_HELP = "ONNX model file"

DETECTORS: Registry[Entry] = Registry("detector", "--detector", [
    Entry("sign", "the red STOP-like octagon on the speech loudspeaker (colour and shape)",
          "vbcli.vision.sign:SignDetector", (_min_score(0.3),)),
    Entry("aruco", "an ArUco or AprilTag marker", "vbcli.vision.aruco:ArucoDetector", (
        Option("marker_id", int, help="the marker to follow (default: any)."),
        Option("dictionary", str, help="dictionary name, e.g. DICT_4X4_50, DICT_APRILTAG_36h11 (default "
               "DICT_4X4_50)."),
        _min_score(0.0),
    )),
    Entry("template", "an image of the target, matched by local features and a homography",
          "vbcli.vision.template:TemplateDetector", (
              Option("template", Path, help="the image of the target to match.", exists=True, dir_okay=False),
              Option("features", str, "orb", "local features to match.", choices=("orb", "sift")),
              _min_score(0.2),
          )),
    Entry("face", "a human speaker's face (YuNet ONNX model, or a Haar cascade)", "vbcli.vision.face:FaceDetector", (
        Option("model", Path, help=f"{MODEL_HELP} (YuNet), or a Haar cascade .xml (default: OpenCV's frontal-face "
               "cascade, where the installed OpenCV has one).", dir_okay=False),
        _min_score(0.6),
    )),
    Entry("yolo", "a YOLO object detector (ONNX; v5, v8, YOLOX) following one class",
          "vbcli.vision.yolo:YoloDetector", (
              Option("model", Path, help=f"{MODEL_HELP} (also: a Darknet .cfg with its .weights).", dir_okay=False),
              Option("class_name", str, help='the class to follow, e.g. "stop sign" (default: every class).',
                     flag="--class"),
              Option("names", Path, help="class names, one per line (default: the 80 COCO names).", exists=True,
                     dir_okay=False),
              Option("input_size", int, help="network input size in px (default: from the ONNX file, else 640).",
                     min=32),
              Option("layout", str, "auto", "output layout (auto: told apart by shape).",
                     choices=("auto", "yolov5", "yolov8", "yolox", "yolox-decoded")),
              _min_score(0.25),
          )),
])
