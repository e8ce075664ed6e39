from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vbcli.audio import read_audio
from vbcli.errors import SchemaVersionError, TakeError
from vbcli.take import (
    MANIFEST,
    SCHEMA_VERSION,
    TABLES,
    BeamStream,
    Gap,
    Manifest,
    Take,
    from_dict,
    manifest_from_json,
    manifest_to_json,
    provenance,
    read_table,
    to_dict,
    write_table,
)


def test_manifest_round_trip_is_exact(full_take: Path) -> None:
    take = Take.open(full_take)
    text = manifest_to_json(take.manifest)
    again = manifest_from_json(text)
    assert again == take.manifest
    assert again.streams.audio is not None and again.streams.audio.samples == 32000
    assert again.streams.beams["ref"].method == "ref"
    assert again.array.n_mics == 4


def test_gaps_round_trip() -> None:
    gap = Gap("gap", 1024, 512, 17)
    assert from_dict(Gap, to_dict(gap)) == gap
    with pytest.raises(TakeError, match="not one of"):
        from_dict(Gap, {**to_dict(gap), "kind": "hole"})
    one = Gap("gap", 1024, 512, 17, channel="ch2")
    assert to_dict(one)["channel"] == "ch2" and from_dict(Gap, to_dict(one)) == one
    assert to_dict(gap)["channel"] is None
    # schema 1.1 gaps have no channel: all channels
    assert from_dict(Gap, {"kind": "gap", "start_sample": 1, "length_samples": 2, "stamp_ns": 3}).channel is None
    with pytest.raises(TakeError, match="expected a string"):
        from_dict(Gap, {**to_dict(gap), "channel": 2})


def test_every_file_type_round_trips(full_take: Path) -> None:
    take = Take.open(full_take)
    s = take.manifest.streams
    audio, rate = read_audio(take.file(s.audio.file.path))
    assert audio.shape == (4, 32000) and rate == 16000
    aoi = take.read_table(s.aoi)
    assert aoi["aoi_deg"][0] == 10.0 and np.isnan(aoi["aoi_deg"][3])
    assert list(aoi["state"]) == ["tracked", "tracked", "tracked", "lost", "tracked"]
    joints = take.read_table(s.joints)
    assert joints["head_pan_joint_rad"][4] == pytest.approx(0.04)
    frames = read_table(take.file(s.frames.index.path), TABLES["frames"])
    assert list(frames["index"]) == [0, 1, 2, 3, 4]
    intr = take.intrinsics()
    assert intr is not None and intr.fx == 525.0
    clean, _ = read_audio(take.file(s.truth.clean.file.path))
    assert np.allclose(clean[0], audio[0])
    assert s.truth.clean_early is not None
    early, _ = read_audio(take.file(s.truth.clean_early.file.path))
    assert np.allclose(early[0], 0.5 * audio[0], atol=1 / 32768)


def test_table_values_round_trip_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    values = rng.standard_normal(50) * 1e3
    data = {
        "stamp_ns": np.arange(50) * 10**9 + 1_700_000_000_000_000_000, "aoi_deg": values,
        "confidence": rng.random(50), "state": ["tracked"] * 50,
        "box_x_px": values, "box_y_px": values, "box_w_px": values, "box_h_px": values,
        "azimuth_deg": values,
    }
    write_table(tmp_path / "a.csv", TABLES["aoi"], data)
    back = read_table(tmp_path / "a.csv", TABLES["aoi"])
    assert np.array_equal(back["aoi_deg"], values)
    assert np.array_equal(back["stamp_ns"], data["stamp_ns"])
    assert list(back) == list(data)


def test_table_rejects_wrong_header_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "aoi.csv"
    path.write_text("time,angle\n1,2\n")
    with pytest.raises(TakeError, match=r"aoi\.csv: wrong header") as info:
        read_table(path, TABLES["aoi"])
    assert "stamp_ns,aoi_deg" in str(info.value)


def test_table_rejects_backwards_stamps(tmp_path: Path) -> None:
    path = tmp_path / "j.csv"
    path.write_text("stamp_ns,head_pan_joint_rad\n10,0\n5,0\n")
    with pytest.raises(TakeError, match="goes backwards at line 3"):
        read_table(path, TABLES["joints"])


def test_aoi_confidence_outside_0_to_1_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "aoi.csv"
    head = "stamp_ns,aoi_deg,confidence,state,box_x_px,box_y_px,box_w_px,box_h_px\n"
    path.write_text(head + "1,5.0,0.9,tracked,1,2,3,4\n2,nan,nan,lost,nan,nan,nan,nan\n"
                    "3,5.0,87,tracked,1,2,3,4\n4,5.0,1.5,tracked,1,2,3,4\n")
    with pytest.raises(TakeError, match=r"aoi\.csv: line 4, column confidence: 87 is outside 0\.\.1 "
                                        r"\(and 1 more rows\)"):
        read_table(path, TABLES["aoi"])
    path.write_text(head + "1,5.0,1.0,tracked,1,2,3,4\n2,nan,nan,lost,nan,nan,nan,nan\n3,5.0,0,coasting,1,2,3,4\n")
    assert list(read_table(path, TABLES["aoi"])["confidence"][[0, 2]]) == [1.0, 0.0]


def test_table_rejects_unitless_extra_column(tmp_path: Path) -> None:
    with pytest.raises(TakeError, match="not allowed"):
        write_table(tmp_path / "j.csv", TABLES["joints"], {"stamp_ns": [1], "pan": [0.0]})


def test_newer_major_schema_is_refused(full_take: Path) -> None:
    path = full_take / MANIFEST
    data = json.loads(path.read_text())
    data["version"] = "2.0"
    path.write_text(json.dumps(data))
    with pytest.raises(SchemaVersionError, match=r"schema 2\.0 is newer.*reads \(vbeam\.take 1\.x\)"):
        Take.open(full_take)


def test_newer_minor_schema_with_unknown_fields_is_read(full_take: Path) -> None:
    path = full_take / MANIFEST
    data = json.loads(path.read_text())
    data["version"] = "1.9"
    data["future_field"] = {"x": 1}
    path.write_text(json.dumps(data))
    assert Take.open(full_take).manifest.version == "1.9"


def test_corrupt_manifest_names_the_file(full_take: Path) -> None:
    (full_take / MANIFEST).write_text('{"schema": "vbeam.take", ')
    with pytest.raises(TakeError, match=r"take\.json: not valid JSON"):
        Take.open(full_take)


def test_missing_field_is_reported_with_its_path(full_take: Path) -> None:
    path = full_take / MANIFEST
    data = json.loads(path.read_text())
    del data["streams"]["audio"]["sample_rate_hz"]
    path.write_text(json.dumps(data))
    with pytest.raises(TakeError, match=r"streams\.audio: missing field 'sample_rate_hz'"):
        Take.open(full_take)


def test_missing_take_suggests_extract(tmp_path: Path) -> None:
    with pytest.raises(TakeError, match="not a take directory") as info:
        Take.open(tmp_path / "nope")
    assert "vbeam extract" in str(info.value)


def test_update_keeps_concurrent_changes(full_take: Path) -> None:
    first = Take.open(full_take)
    second = Take.open(full_take)
    first.update(lambda m: m.with_streams(scores={**m.streams.scores, "a": m.streams.scores["ref"]}))
    second.update(lambda m: m.with_streams(scores={**m.streams.scores, "b": m.streams.scores["ref"]}))
    assert set(Take.open(full_take).manifest.streams.scores) == {"ref", "a", "b"}


def test_schema_version_constant_parses() -> None:
    major, minor = (int(p) for p in SCHEMA_VERSION.split("."))
    assert major >= 1 and minor >= 0
    assert Manifest.__dataclass_params__.frozen  # type: ignore[attr-defined]


def _future_take(full_take: Path) -> dict:
    """The take as a newer minor version (1.9) would write it: fields this vbeam does not know."""
    path = full_take / MANIFEST
    data = json.loads(path.read_text())
    data["version"] = "1.9"
    data["future_field"] = {"x": 1}
    data["streams"]["imu"] = {"file": "imu.csv", "rate_hz": 200}
    data["streams"]["audio"]["clock_drift_ppm"] = 3.5
    data["streams"]["audio"]["file"]["storage"] = "local"
    data["streams"]["beams"]["ref"]["quality"] = 0.5
    data["provenance"][0]["host"] = "robot-1"
    data["unknown"] = "a field that happens to share the holder's name"
    path.write_text(json.dumps(data))
    return data


def test_update_keeps_a_newer_minor_versions_unknown_fields(full_take: Path) -> None:
    _future_take(full_take)
    take = Take.open(full_take)
    take.update(lambda m: m.with_streams(scores={**m.streams.scores, "a": m.streams.scores["ref"]}),
                provenance("test", argv=["pytest"]))
    data = json.loads((full_take / MANIFEST).read_text())
    assert data["version"] == "1.9"
    assert data["future_field"] == {"x": 1}
    assert data["unknown"] == "a field that happens to share the holder's name"
    assert data["streams"]["imu"] == {"file": "imu.csv", "rate_hz": 200}
    assert data["streams"]["audio"]["clock_drift_ppm"] == 3.5
    assert data["streams"]["audio"]["file"]["storage"] == "local"
    assert data["streams"]["beams"]["ref"]["quality"] == 0.5
    assert data["provenance"][0]["host"] == "robot-1" and "host" not in data["provenance"][1]
    assert set(data["streams"]["scores"]) == {"ref", "a"}
    # and they survive a second read-modify-write
    Take.open(full_take).update(lambda m: m)
    assert json.loads((full_take / MANIFEST).read_text()) == data


def test_a_replaced_record_drops_the_unknown_fields_of_the_one_it_replaced(full_take: Path) -> None:
    _future_take(full_take)
    take = Take.open(full_take)
    old = take.manifest.streams.beams["ref"]
    fresh = BeamStream(old.method, old.audio, old.sidecar, old.sample_rate_hz, old.samples, old.sample_format)
    assert fresh == old  # unknown fields take no part in comparisons
    take.update(lambda m: m.with_streams(beams={"ref": fresh}))
    data = json.loads((full_take / MANIFEST).read_text())
    assert "quality" not in data["streams"]["beams"]["ref"]
    assert data["streams"]["audio"]["clock_drift_ppm"] == 3.5
