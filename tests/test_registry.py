"""The registries' one shape (vbcli/registry.py): entries agree with their factories, options are
checked, and an option of another entry is refused with the entries that take it."""

from __future__ import annotations

import inspect
import json
from typing import Any

import pytest
from click.testing import CliRunner

from tests.commands.test_beamform import make_take
from vbcli.asr.decoders import DECODERS, DecoderEntry, DecoderSpec, check_decoder
from vbcli.cli import cli
from vbcli.dsp.beamformers import BEAMFORMERS
from vbcli.errors import UsageError
from vbcli.registry import Entry, Option, Registry, resolve_factory
from vbcli.vision.detectors import DETECTORS

ENTRIES = [(registry.kind, entry) for registry in (BEAMFORMERS, DETECTORS, DECODERS) for entry in registry.values()]
IDS = [f"{kind}-{entry.name}" for kind, entry in ENTRIES]


def _callables(entry: Entry) -> list[Any]:
    hooks = [entry.check, entry.describe] if isinstance(entry, DecoderEntry) else []
    return [entry.load(), *(resolve_factory(h) for h in hooks if h)]


@pytest.mark.parametrize(("kind", "entry"), ENTRIES, ids=IDS)
def test_every_factory_takes_its_entrys_options_with_the_same_defaults(kind, entry):
    for function in _callables(entry):
        params = inspect.signature(function).parameters
        for option in entry.options:
            assert option.name in params, f"{entry.name}: {function} has no parameter {option.name}"
            declared = params[option.name].default
            assert declared is inspect.Parameter.empty or declared == option.default, (entry.name, option.name)
        required = [p.name for p in params.values() if p.default is inspect.Parameter.empty
                    and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL) and entry.option(p.name) is None]
        assert not required, f"{entry.name}: {function} needs {required}, which the entry does not give"


def test_an_option_of_another_entry_is_refused_naming_the_entries_that_take_it():
    with pytest.raises(UsageError) as err:
        BEAMFORMERS.entry("beamformit").resolve({"angle_deg": 5.0})
    assert "option --angle does not apply to the beamformit beamformer" in str(err.value)
    assert "ref, ds, ds-aoi, mvdr-aoi and beamformit-aoi: e.g. --method beamformit-aoi --angle DEG" in str(err.value)
    with pytest.raises(UsageError, match="--class applies to yolo: e.g. --detector yolo --class"):
        DETECTORS["sign"](class_name="person")


def test_defaults_are_filled_and_values_checked():
    assert DETECTORS["yolo"].resolve({}) == {"model": None, "class_name": None, "names": None, "input_size": None,
                                             "layout": "auto", "min_score": 0.25}
    with pytest.raises(UsageError, match=r"--layout 'v9' \(the yolo detector\): expected one of auto"):
        DETECTORS["yolo"].resolve({"layout": "v9"})
    with pytest.raises(UsageError, match=r"--angle 100 \(the ds beamformer\): expected a number in \[-90, 90\]"):
        BEAMFORMERS["ds"].resolve({"angle_deg": 100})
    with pytest.raises(UsageError, match=r"--window-ms 0 .* \(0, inf\]"):
        BEAMFORMERS["ds"].resolve({"window_ms": 0})


def test_a_registry_refuses_a_second_entry_of_a_name_and_an_option_of_two_kinds():
    registry: Registry[Entry] = Registry("thing", "--thing", [Entry("a", "A", "json:dumps", (Option("level", int),))])
    with pytest.raises(ValueError, match="registered already"):
        registry.register(Entry("a", "again", "json:dumps"))
    with pytest.raises(ValueError, match="option 'level' is --level str"):
        registry.register(Entry("b", "B", "json:dumps", (Option("level", str),)))
    assert list(registry) == ["a"] and registry["a"].registry is registry


def test_a_decoder_spec_records_its_options_by_their_flags():
    spec = DecoderSpec("command", command="prog {wav}")
    assert spec.describe() == {"name": "command", "command": "prog {wav}"}
    described = DecoderSpec(dictionary="x.dict").describe()
    assert list(described) == ["name", "hmm", "lm", "dict", "jsgf"] and described["dict"] == "x.dict"
    with pytest.raises(UsageError, match="option --model does not apply to the pocketsphinx decoder"):
        check_decoder(DecoderSpec("pocketsphinx", model="m"))


def test_the_cli_refuses_an_option_of_another_entry(tmp_path):
    """An option another method or decoder takes was ignored in silence (--lost with ds, --model with
    the hyp decoder): now exit 2, naming who takes it."""
    take = make_take(tmp_path / "take")
    res = CliRunner().invoke(cli, ["beamform", str(take), "-m", "ds", "--lost", "blend"])
    assert res.exit_code == 2 and "--lost applies to ds-aoi, mvdr-aoi and beamformit-aoi" in res.output
    assert not (take / "beams").exists()
    hyp = tmp_path / "hyp.txt"
    hyp.write_text("u1 hello\n")
    res = CliRunner().invoke(cli, ["score", str(take), "--decoder", "hyp", "--hyp", str(hyp), "--model", str(tmp_path),
                                   "-o", "-"])
    assert res.exit_code == 2 and "--model applies to vosk and faster-whisper" in res.output
    res = CliRunner().invoke(cli, ["score", str(take), "--decoder", "hyp", "--hyp", str(hyp), "-o", "-"])
    assert res.exit_code == 0 and json.loads(res.output)["totals"]["errors"] == 0
