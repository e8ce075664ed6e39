from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from vbcli.errors import OutputExistsError
from vbcli.fsio import (
    FINGERPRINT_BLOCK,
    FINGERPRINT_BLOCKS,
    atomic_dir,
    atomic_open,
    atomic_path,
    fingerprint_file,
    write_text,
)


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


def test_fingerprint_of_a_small_file_covers_every_byte(tmp_path: Path) -> None:
    path = tmp_path / "small.bin"
    data = np.random.default_rng(1).bytes(100_000)
    path.write_bytes(data)
    want = hashlib.sha256(b"vbeam-fingerprint-1\0" + len(data).to_bytes(8, "little") + data).hexdigest()
    assert fingerprint_file(path) == "fp1:" + want
    path.write_bytes(data[:5000] + b"\0" + data[5001:])
    assert fingerprint_file(path) != "fp1:" + want


def test_fingerprint_of_a_large_file_samples_blocks(tmp_path: Path) -> None:
    size = FINGERPRINT_BLOCKS * FINGERPRINT_BLOCK * 3 + 12345
    data = bytearray(np.random.default_rng(2).bytes(size))
    path = tmp_path / "big.bin"
    path.write_bytes(data)
    fp = fingerprint_file(path)
    last = size - FINGERPRINT_BLOCK
    offsets = [last * k // (FINGERPRINT_BLOCKS - 1) for k in range(FINGERPRINT_BLOCKS)]
    digest = hashlib.sha256(b"vbeam-fingerprint-1\0" + size.to_bytes(8, "little"))
    for off in offsets:
        digest.update(data[off:off + FINGERPRINT_BLOCK])
    assert fp == "fp1:" + digest.hexdigest()
    # a byte inside a sampled block changes it, the last byte too; a byte between blocks does not
    for at, changes in ((offsets[7] + 10, True), (size - 1, True), (offsets[7] + FINGERPRINT_BLOCK + 10, False)):
        changed = bytearray(data)
        changed[at] ^= 0xFF
        path.write_bytes(changed)
        assert (fingerprint_file(path) != fp) is changes
    path.write_bytes(data + b"x")  # the size is part of it
    assert fingerprint_file(path) != fp
