"""The minimal cases of what the bag fuzzer (tests/fuzz/test_fuzz_bags.py) found, each a regression test."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.bag.bagmaker import T0
from tests.fuzz.takes import run
from tests.fuzz.test_fuzz_bags import Damage, build
from vbcli.bag.writer import BagWriter


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap", "ros2-sqlite3"])
def test_a_bag_of_no_wanted_topic_reads_none(tmp_path: Path, fmt: str) -> None:
    """Nothing to extract (a bag whose only topic is of another type; the fuzzer: MCAP schemas lost):
    the pass asked for no connection, which the readers take for all of them (KeyError)."""
    bag = tmp_path / ("s.bag" if fmt == "ros1" else "s")
    with BagWriter(bag, fmt) as w:
        string = w.store.types["std_msgs/msg/String"]
        for k in range(3):
            w.write("/chatter", "std_msgs/msg/String", T0 + k, string(data=f"hello {k}"))
    res = run("extract", bag, "-o", tmp_path / "t")
    assert res.exit_code == 1 and "nothing to extract" in res.output
    assert not (tmp_path / "t").exists()


def _damaged_base(tmp_path: Path, fmt: str, damage: Damage) -> Path:
    """The fuzzer's base bag of ``fmt`` with ``damage`` made: the bag's path."""
    base = build(tmp_path / "base", fmt)
    damage.apply(base.root / base.storage)
    if damage.no_metadata:
        (base.root / base.bag / "metadata.yaml").unlink()
    return base.root / base.bag


def test_an_overflowing_mcap_record_length_ends_the_read(tmp_path: Path) -> None:
    """A flipped bit in a record length inside an MCAP chunk: rosbags' reader raised OverflowError
    while iterating, which ended extraction with a traceback; now it ends the read (a named stop)."""
    bag = _damaged_base(tmp_path, "ros2-mcap", Damage(flips=((6961, 2),), no_metadata=True))
    res = run("extract", bag, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1 and "reading stopped" in res.output and "OverflowError" in res.output, res.output
    assert "no message of /audio_info (AudioInfo) can be read" in res.output  # not "no AudioInfo in the bag"


def test_a_huge_mcap_record_length_is_no_memory_error(tmp_path: Path) -> None:
    """A changed byte in the length of the MCAP header record: the scan read that many bytes (MemoryError)."""
    bag = _damaged_base(tmp_path, "ros2-mcap", Damage(flips=((13, 6),)))
    res = run("extract", bag, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1 and "Traceback" not in res.output


def test_a_huge_ros1_record_length_is_no_memory_error(tmp_path: Path) -> None:
    """The same in a ROS 1 bag's header record length (read by the chunk scan)."""
    bag = _damaged_base(tmp_path, "ros1", Damage(flips=((16, 0x40),)))
    res = run("extract", bag, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1 and "Traceback" not in res.output


@pytest.mark.parametrize("cut", [36221, 36068, 36066])
def test_a_row_cut_in_two_by_the_end_of_a_sqlite3_file_is_left_out(tmp_path: Path, cut: int) -> None:
    """The end of the .db3 cuts a page inside a row's payload: SQLite returns it with zeros for the
    missing bytes (garbage audio samples, a joint row at a wrong stamp); it is left out and listed."""
    from tests.fuzz.test_fuzz_bags import exercise

    base = build(tmp_path / "base", "ros2-sqlite3")
    assert (base.root / base.storage).stat().st_size > cut
    exercise(base, Damage(cut=cut), allow=False, existing=False, overwrite=False)  # the oracle: a prefix
    damaged = _damaged_base(tmp_path / "again", "ros2-sqlite3", Damage(cut=cut))
    res = run("extract", damaged, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1 and "runs into the part of the last page" in res.output, res.output


def test_a_damaged_row_of_the_sqlite3_topics_table_is_left_out(tmp_path: Path) -> None:
    """The .db3 cut where the topics table's page holds a row with NULL name (sorting the topics raised
    TypeError); the damaged topic row is left out with a warning."""
    bag = _damaged_base(tmp_path, "ros2-sqlite3", Damage(cut=15601))
    res = run("extract", bag, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1 and "rows of the topics table are damaged" in res.output, res.output


def test_a_damaged_stored_definition_that_still_parses_is_refused_by_name(tmp_path: Path) -> None:
    """A changed byte in a sqlite3 bag's stored definition of AudioDataStamped renames its field
    ``audio``: the messages decode without it (AttributeError); now refused naming the type."""
    import sqlite3

    base = build(tmp_path / "base", "ros2-sqlite3")
    db = base.root / base.storage
    con = sqlite3.connect(db)
    con.execute("UPDATE message_definitions SET encoded_message_definition = "
                "replace(encoded_message_definition, 'AudioData audio', 'AudioData audim') "
                "WHERE topic_type = 'audio_common_msgs/msg/AudioDataStamped'")
    con.commit()
    con.close()
    res = run("extract", base.root / base.bag, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1, res.output
    assert "AudioDataStamped message lacks the fields vbeam reads" in res.output


def test_a_camera_info_definition_without_its_matrix_is_refused_by_name(tmp_path: Path) -> None:
    """The stored definition of CameraInfo with ``k`` renamed: the messages decode without the camera
    matrix; refused naming the type, as for the audio (vbcli.bag.raw.slow_decoder)."""
    import sqlite3

    base = build(tmp_path / "base", "ros2-sqlite3")
    con = sqlite3.connect(base.root / base.storage)
    changed = con.execute("UPDATE message_definitions SET encoded_message_definition = "
                          "replace(encoded_message_definition, 'float64[9] k', 'float64[9] q') "
                          "WHERE topic_type = 'sensor_msgs/msg/CameraInfo'").rowcount
    con.commit()
    con.close()
    assert changed == 1
    res = run("extract", base.root / base.bag, "-o", tmp_path / "t", "-j", "1")
    assert res.exit_code == 1, res.output
    assert "CameraInfo message lacks the fields vbeam reads" in res.output, res.output
