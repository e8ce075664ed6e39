"""docs/extending.md's three examples, run as the page writes them: each module is loaded from the
page, its entry added to the registry, and the command runs with the new entry and its option."""

from __future__ import annotations

import contextlib
import importlib
import json
import re
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from tests.commands.test_beamform import make_take
from tests.vision import testframes as tf
from vbcli.asr.decoders import DECODERS, DecoderEntry
from vbcli.audio import read_audio
from vbcli.cli import cli
from vbcli.dsp.beamformers import BEAMFORMERS, BeamformerEntry
from vbcli.registry import Entry, Option, Registry
from vbcli.take import Take
from vbcli.vision.detectors import DETECTORS

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def python_blocks(heading: str) -> list[str]:
    """The ```python blocks of the section ``## heading`` of docs/extending.md."""
    sections = re.split(r"^## ", DOC.read_text(encoding="utf-8"), flags=re.M)
    section = next(s for s in sections if s.startswith(heading + "\n"))
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


@contextlib.contextmanager
def example(heading: str, registry: Registry[Any], command: str) -> Iterator[Entry]:
    """The section's module loaded under the name its first line gives, its entry registered, and the
    command's module reloaded (it builds its options from the registry); all undone afterwards."""
    module_code, entry_code = python_blocks(heading)
    path = module_code.splitlines()[0].removeprefix("# ").strip()
    name = path.removesuffix(".py").replace("/", ".")
    module = types.ModuleType(name)
    module.__file__ = str(DOC)
    sys.modules[name] = module  # the dataclass decorator looks its module up
    cmd = importlib.import_module(f"vbcli.commands.{command}")
    try:
        exec(compile(module_code, f"{DOC} ({path})", "exec"), module.__dict__)  # noqa: S102
        entry = eval(entry_code.strip().rstrip(","), {  # noqa: S307
            "Entry": Entry, "BeamformerEntry": BeamformerEntry, "DecoderEntry": DecoderEntry, "Option": Option})
        registry.register(entry)
        try:
            importlib.reload(cmd)
            yield entry
        finally:
            registry.unregister(entry.name)
    finally:
        importlib.reload(cmd)
        del sys.modules[name]


def run(*args: object) -> Any:
    return CliRunner().invoke(cli, [str(a) for a in args])


def test_the_beamformer_example(tmp_path):
    take = make_take(tmp_path / "take")
    with example("A beamformer", BEAMFORMERS, "beamform"):
        help_text = run("beamform", "--help").output
        assert "chmean" in help_text and "--gain" in help_text
        res = run("beamform", take, "--method", "chmean", "--gain", "0.5")
        assert res.exit_code == 0, res.output
        x, _ = read_audio(take / "audio.wav")
        y, _ = read_audio(take / "beams/chmean.wav")
        assert np.max(np.abs(y[0] - 0.5 * x.mean(axis=0))) <= 0.5 / 32768 + 1e-9
        side = json.loads((take / "beams/chmean.json").read_text())
        assert side["method"] == "chmean" and side["parameters"]["gain"] == 0.5
        assert "chmean" in Take.open(take).manifest.streams.beams
        res = run("beamform", take, "--method", "chmean", "--postfilter")
        assert res.exit_code == 0, res.output
        assert np.isfinite(read_audio(take / "beams/chmean+pf.wav")[0]).all()
        res = run("beamform", take, "--method", "ds", "--gain", "0.5")
        assert res.exit_code == 2 and "--gain applies to chmean" in res.output
    assert "chmean" not in BEAMFORMERS and "--gain" not in run("beamform", "--help").output


def test_the_detector_example(tmp_path):
    aoi = np.linspace(-20.0, 20.0, 20)
    take = tf.render_take(tmp_path / "take", aoi, fps=15.0, size_px=80.0, seed=3)
    with example("A detector", DETECTORS, "track"):
        found = DETECTORS["red"](min_red=150)(np.full((40, 60, 3), 30, np.uint8))
        assert found == []
        image = np.full((40, 60, 3), 30, np.uint8)
        image[10:20, 5:25] = (20, 20, 220)
        box = DETECTORS["red"]()(image)[0]
        assert (box.x, box.y, box.w, box.h) == (5.0, 10.0, 20.0, 10.0)
        res = run("track", take, "--detector", "red", "--min-red", "150", "--eval", "--json", "-j", "1")
        assert res.exit_code == 0, res.output
        figures = json.loads(res.output)
        assert figures["detection_rate_pct"] > 90 and figures["median_abs_deg"] < 1.0
        steps = Take.open(take).manifest.provenance
        assert steps[-1].parameters["detector"] == "red" and steps[-1].parameters["min_red"] == 150
        res = run("track", take, "--detector", "sign", "--min-red", "150", "-o", "-")
        assert res.exit_code == 2 and "--min-red applies to red" in res.output


def test_the_decoder_example(tmp_path):
    take = make_take(tmp_path / "take")  # refs: "u1 hello"
    with example("A decoder", DECODERS, "score"):
        res = run("score", take, "--channel", "1", "--decoder", "fixed", "--words", "hello there", "-j", "1",
                  "-o", "-")
        assert res.exit_code == 0, res.output
        doc = json.loads(res.output)
        assert doc["decoder"] == {"name": "fixed", "words": "hello there"}
        assert doc["totals"]["cor"] == 1 and doc["totals"]["ins"] == 1 and doc["totals"]["errors"] == 1
        assert json.loads((take / "scores/ch1.json").read_text())["decoder"]["words"] == "hello there"


@pytest.mark.parametrize("heading", ["A beamformer", "A detector", "A decoder"])
def test_each_example_is_a_module_and_one_entry(heading):
    blocks = python_blocks(heading)
    assert len(blocks) == 2 and blocks[0].startswith("# vbcli/")


def test_the_bag_message_type_example(tmp_path):
    """The chatter sink from the page: its role registered, a bag with String messages (one cut
    short) extracted; the role's file, stream and topic are in the take, the cut one is listed."""
    from tests.bag.bagmaker import T0
    from vbcli.bag import roles
    from vbcli.bag.writer import BagWriter
    from vbcli.take import manifest_to_json

    module_code, entry_code = python_blocks("A bag message type")
    module = types.ModuleType("vbcli.bag.sinks.chatter")
    sys.modules[module.__name__] = module
    saved = list(roles.ROLES)
    try:
        exec(compile(module_code, f"{DOC} (chatter)", "exec"), module.__dict__)  # noqa: S102
        role = eval(entry_code.strip().rstrip(","), {"Role": roles.Role, "ChatterSink": module.ChatterSink})  # noqa: S307
        roles.register(role)
        bag = tmp_path / "talk.bag"
        with BagWriter(bag) as w:
            string = w.store.types["std_msgs/msg/String"]
            for k, text in enumerate(["hello", "there", "cut", "again"]):
                data = w.serialize(string(data=text), "std_msgs/msg/String")
                w.write_raw("/chatter", "std_msgs/msg/String", T0 + k * 1000, data[:3] if text == "cut" else data)
            w.write("/joint_states", "sensor_msgs/msg/JointState", T0,
                    w.msgs.joint_state(T0, ["head_pan_joint"], [0.5]))
        res = run("extract", bag, "-o", tmp_path / "take")
        assert res.exit_code == 1 and "/chatter message 2" in res.output, res.output
        assert (tmp_path / "take" / "chatter.txt").read_text() == (
            f"{T0} hello\n{T0 + 1000} there\n{T0 + 3000} again\n")
        m = Take.open(tmp_path / "take").manifest
        assert m.source.topics["chatter"] == "/chatter"
        assert [(s.topic, s.index) for s in m.source.skipped] == [("/chatter", 2)]
        stored = json.loads(manifest_to_json(m))["streams"]["chatter"]
        assert stored["path"] == "chatter.txt" and stored["bytes"] == len((tmp_path / "take" / "chatter.txt").read_bytes())
        assert m.time_base_ns == T0
        from vbcli.takecheck import validate_take

        assert validate_take(tmp_path / "take") == []
    finally:
        roles.ROLES[:] = saved
        del sys.modules[module.__name__]
    assert [r.name for r in roles.ROLES] == ["image", "camera_info", "joints", "tf"]
