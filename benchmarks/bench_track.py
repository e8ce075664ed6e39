"""Frames per second of each ``vbeam track`` detector on 640x480 frames, on one core,
and the AOI accuracy of sign and aruco on rendered takes.

    python benchmarks/bench_track.py

YOLO runs a YOLOX-nano-sized network (416x416 input, ~1.0 GMAC, ~1.1 M
random weights, YOLOX output layout (1, 3549, 85)) built here with
onnx.helper; its head bias is negative so that, as on a real frame, few
boxes reach NMS.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import report, single_thread  # noqa: E402

single_thread()

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tests.vision import testframes as tf  # noqa: E402
from vbcli.take import Take  # noqa: E402
from vbcli.vision.detectors import DETECTORS  # noqa: E402
from vbcli.vision.pipeline import evaluate, track_take  # noqa: E402

FPS_VIDEO = 30.0


def yolox_nano_like(path: Path, size: int = 416, classes: int = 80, seed: int = 0) -> tuple[int, float]:
    """Write a random-weight conv net with YOLOX-nano's input, output layout and cost; (params, GMAC)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    nodes, inits = [], []
    params = 0
    macs = 0.0
    state = {"n": 0}

    def conv(x, cin, cout, stride, hw, k=3, act="Relu", bias=0.0):
        nonlocal params, macs
        state["n"] += 1
        name = f"c{state['n']}"
        w = rng.normal(0, np.sqrt(2.0 / (cin * k * k)), (cout, cin, k, k)).astype(np.float32)
        b = np.full(cout, bias, np.float32)
        inits.extend([numpy_helper.from_array(w, name + "w"), numpy_helper.from_array(b, name + "b")])
        nodes.append(helper.make_node("Conv", [x, name + "w", name + "b"], [name], kernel_shape=[k, k],
                                      strides=[stride, stride], pads=[k // 2] * 4))
        params += w.size + b.size
        out_hw = hw // stride
        macs += out_hw * out_hw * cin * cout * k * k
        if act:
            nodes.append(helper.make_node(act, [name], [name + "a"]))
            return name + "a", out_hw
        return name, out_hw

    x, hw = conv("images", 3, 16, 2, size)
    x, hw = conv(x, 16, 16, 1, hw)
    x, hw = conv(x, 16, 32, 2, hw)
    x, hw = conv(x, 32, 32, 1, hw)
    x, hw = conv(x, 32, 32, 1, hw)
    x, hw = conv(x, 32, 64, 2, hw)
    x, hw = conv(x, 64, 64, 1, hw)
    p8, hw8 = conv(x, 64, 64, 1, hw)
    x, hw = conv(p8, 64, 128, 2, hw8)
    x, hw = conv(x, 128, 128, 1, hw)
    p16, hw16 = conv(x, 128, 128, 1, hw)
    x, hw = conv(p16, 128, 256, 2, hw16)
    p32, hw32 = conv(x, 256, 256, 1, hw)
    heads = []
    for feat, c, fhw in ((p8, 64, hw8), (p16, 128, hw16), (p32, 256, hw32)):
        h, _ = conv(feat, c, 5 + classes, 1, fhw, k=1, act="Sigmoid", bias=-4.0)
        shape = numpy_helper.from_array(np.array([1, 5 + classes, fhw * fhw], np.int64), h + "s")
        inits.append(shape)
        nodes.append(helper.make_node("Reshape", [h, h + "s"], [h + "r"]))
        heads.append(h + "r")
    nodes.append(helper.make_node("Concat", heads, ["cat"], axis=2))
    nodes.append(helper.make_node("Transpose", ["cat"], ["output"], perm=[0, 2, 1]))
    cells = hw8 * hw8 + hw16 * hw16 + hw32 * hw32
    graph = helper.make_graph(
        nodes, "yolox_nano_like",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, cells, 5 + classes])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return params, macs / 1e9


def frames_for(name: str, rng: np.random.Generator, n: int, tmp: Path) -> tuple[list[np.ndarray], dict]:
    frames = []
    options: dict = {}
    if name == "template":
        tpl = np.full((150, 200, 3), 230, np.uint8)
        for _ in range(25):
            c = tuple(int(v) for v in rng.integers(0, 256, 3))
            x, y = int(rng.integers(0, 180)), int(rng.integers(0, 130))
            cv2.rectangle(tpl, (x, y), (x + int(rng.integers(8, 40)), y + int(rng.integers(8, 40))), c, -1)
        cv2.putText(tpl, "VBEAM", (20, 90), cv2.FONT_HERSHEY_DUPLEX, 1.6, (20, 20, 120), 3)
        cv2.imwrite(str(tmp / "tpl.png"), tpl)
        options = {"template": str(tmp / "tpl.png")}
    for _ in range(n):
        img = tf.background(rng)
        cx, cy = rng.uniform(120, 520), rng.uniform(100, 380)
        if name == "sign":
            tf.draw_sign(img, cx, cy, rng.uniform(20, 200))
        elif name == "aruco":
            tf.draw_marker(img, cx, cy, rng.uniform(20, 150))
            options = {"marker_id": 7}
        elif name == "template":
            h, w = tpl.shape[:2]
            m = cv2.getRotationMatrix2D((w / 2, h / 2), rng.uniform(-60, 60), rng.uniform(0.6, 1.3))
            m[:, 2] += np.array([cx - w / 2, cy - h / 2])
            warped = cv2.warpAffine(tpl, m, (640, 480))
            mask = cv2.warpAffine(np.full((h, w), 255, np.uint8), m, (640, 480)) > 128
            img[mask] = warped[mask]
        frames.append(tf.jpeg(img, 85))
    return frames, options


def bench_detector(name: str, options: dict, frames: list[np.ndarray], label: str = "") -> float:
    det = DETECTORS[name](**options)
    for f in frames[:3]:
        det(f)
    start, cpu0 = time.perf_counter(), time.process_time()
    for f in frames:
        det(f)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    fps, cpu_fps = len(frames) / wall, len(frames) / cpu
    report("track", f"{label or name} 640x480", len(frames) / FPS_VIDEO, wall,
           f"{fps:7.1f} frames/s wall  {cpu_fps:7.1f} frames/s per CPU-second ({1000 / cpu_fps:6.2f} ms CPU/frame)")
    return cpu_fps


def bench_decode(frames: list[np.ndarray]) -> None:
    blobs = [cv2.imencode(".jpg", f)[1] for f in frames]
    start = time.perf_counter()
    for b in blobs:
        cv2.imdecode(b, cv2.IMREAD_COLOR)
    wall = time.perf_counter() - start
    report("track", "JPEG decode 640x480", len(blobs) / FPS_VIDEO, wall,
           f"{len(blobs) / wall:7.1f} frames/s")


def bench_accuracy(tmp: Path) -> None:
    for target in ("sign", "aruco"):
        n = 300
        t = np.arange(n) / FPS_VIDEO
        aoi = 22.0 * np.sin(2 * np.pi * t / 4.0)
        sizes = 20 + 140 * (0.5 + 0.5 * np.sin(2 * np.pi * t / 7.0))

        def degrade(img, rng):
            img = tf.motion_blur(img, int(rng.integers(1, 4)))
            img = tf.lighting(img, gain=float(rng.uniform(0.6, 1.3)))
            return tf.noise(img, rng, 5.0)

        take = tf.render_take(tmp / f"acc_{target}", aoi, fps=FPS_VIDEO, target=target, size_px=sizes,
                              rows_px=200 + 40 * np.sin(t), degrade=degrade, seed=3)
        opened = Take.open(take)
        start = time.perf_counter()
        timeline = track_take(opened, target, jobs=1)
        wall = time.perf_counter() - start
        ev = evaluate(timeline, opened)
        report("track", f"{target} take end-to-end", n / FPS_VIDEO, wall,
               f"|AOI err| median {ev.median_abs_deg:.3f} deg  p95 {ev.p95_abs_deg:.3f} deg  "
               f"max {ev.max_abs_deg:.3f} deg  detection rate {ev.detection_rate_pct:.1f} %")


def main() -> int:
    cv2.setNumThreads(1)
    print(f"load average {Path('/proc/loadavg').read_text().split()[0]} on {__import__('os').cpu_count()} cores "
          "(wall figures suffer when the machine is shared; CPU-second figures much less)", flush=True)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        sign_frames, _ = frames_for("sign", rng, 200, tmp)
        bench_decode(sign_frames)
        bench_detector("sign", {}, sign_frames)
        for name in ("aruco", "template"):
            frames, options = frames_for(name, rng, 100, tmp)
            bench_detector(name, options, frames)
        params, gmac = yolox_nano_like(tmp / "nano.onnx")
        print(f"yolo model: YOLOX-nano-sized random network, 416x416 input, {params / 1e6:.2f} M parameters, "
              f"{gmac:.2f} GMAC per frame", flush=True)
        bench_detector("yolo", {"model": str(tmp / "nano.onnx")}, sign_frames[:60], "yolo (YOLOX-nano size)")
        print("face: not benchmarked (needs a YuNet ONNX model; none can be downloaded here)", flush=True)
        bench_accuracy(tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
