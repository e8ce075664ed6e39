from __future__ import annotations

from pathlib import Path

import pytest

from vbcli.errors import OutputExistsError
from vbcli.fsio import atomic_dir, atomic_open, atomic_path, write_text


def test_interrupted_write_leaves_previous_file_intact(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(target, "w", overwrite=True) as handle:
        handle.write("new partial")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_refuses_to_overwrite_without_flag(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(OutputExistsError, match="output exists") as info:
        write_text(target, "new")
    assert "--overwrite" in str(info.value)
    assert target.read_text() == "old"


def test_overwrites_with_flag(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    write_text(target, "new", overwrite=True)
    assert target.read_text() == "new"


def test_atomic_path_keeps_suffix_for_format_detection(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "x.wav") as tmp:
        assert tmp.suffix == ".wav"
        assert tmp.parent == tmp_path
        tmp.write_bytes(b"1")
    assert (tmp_path / "x.wav").read_bytes() == b"1"


def test_atomic_dir_replaces_only_when_complete(tmp_path: Path) -> None:
    target = tmp_path / "take"
    target.mkdir()
    (target / "keep").write_text("old")
    with pytest.raises(ValueError), atomic_dir(target, overwrite=True) as tmp:
        (tmp / "new").write_text("new")
        raise ValueError("failed half way")
    assert (target / "keep").read_text() == "old"
    with atomic_dir(target, overwrite=True) as tmp:
        (tmp / "new").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take"]


def test_outputs_respect_the_umask(tmp_path: Path) -> None:
    import os

    old = os.umask(0o022)
    try:
        write_text(tmp_path / "f.txt", "x")
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "inner").write_text("y")
    finally:
        os.umask(old)
    assert (tmp_path / "f.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755
