"""tests/batch/compare.py leaves out the clock and nothing else: the byte-for-byte test means what it says."""

from __future__ import annotations

import json
from pathlib import Path

from tests.batch.compare import differences

BW = ("utt>     0           slt-train-00001  343    0   128 31  11 10 3.308870e-102 -1.479114e+02 -5.073362e+04 "
      "utt {a}x 2.097e upd 0.024x {b}e fwd 0.010x 2.072e\noverall> stats 1214 (-0) -1.473081e+02 -1.788321e+05 "
      "{a}x 2.122e\n")


def results(root: Path, *, created: str, cpu: float, speed: str, means: bytes = b"\x01\x02",
            loglik: str = "-1.479114e+02", wer: float = 12.5) -> Path:
    model = root / "model" / "map"
    (model / "work" / "stamps").mkdir(parents=True)
    (model / "work" / "logs").mkdir()
    (model / "mdef").write_bytes(b"mdef")
    (model / "means").write_bytes(means)
    (model / "manifest.json").write_text(json.dumps({"created": created, "cpu_s": {"bw": cpu},
                                                     "files": {"means": means.hex()}}))
    (model / "work" / "stamps" / "bw.json").write_text(json.dumps({"cpu_s": cpu, "wall_s": 2 * cpu, "time": created,
                                                                   "outputs": {"means": means.hex()}}))
    (model / "work" / "logs" / "bw.0.log").write_text(BW.format(a=speed, b=speed).replace("-1.479114e+02", loglik))
    (root / "model" / "adapt.txt").write_text(
        f"wrote map\nCPU {cpu} s for features, statistics and re-estimation, {cpu * 5} s per minute of audio\n")
    (root / "model" / "train.txt").write_text(f"wrote the training take\nrendered in {cpu * 7} s; adapt with: ...\n")
    (root / "images" / "NST-1").mkdir(parents=True)
    (root / "images" / "NST-1" / "images.json").write_text(json.dumps({"n_total": int(wer * 1000),
                                                                      "timings_s": {"audio_render": cpu * 9}}))
    (root / "snr15" / "NST-1" / "scores").mkdir(parents=True)
    (root / "snr15" / "NST-1" / "scores" / "ds.json").write_text(json.dumps({"wer": wer}))
    return root


def test_the_clock_is_left_out(tmp_path: Path) -> None:
    a = results(tmp_path / "a", created="2026-12-22T02:08:16+00:00", cpu=1.4, speed="0.024")
    b = results(tmp_path / "b", created="2026-12-22T02:09:28+00:00", cpu=1.5, speed="0.031")
    assert differences(a, b) == []


def test_a_changed_model_log_or_score_is_found(tmp_path: Path) -> None:
    a = results(tmp_path / "a", created="t0", cpu=1.4, speed="0.024")
    b = results(tmp_path / "b", created="t1", cpu=1.5, speed="0.031", means=b"\x01\x03", loglik="-1.479115e+02",
                wer=12.6)
    assert differences(a, b) == ["differs: images/NST-1/images.json", "differs: model/map/manifest.json", "differs: model/map/means",
                                 "differs: model/map/work/logs/bw.0.log", "differs: model/map/work/stamps/bw.json",
                                 "differs: snr15/NST-1/scores/ds.json"]
    (b / "model" / "lm.txt").write_text("x")
    assert differences(a, b)[0] == f"only in {b}: model/lm.txt"
