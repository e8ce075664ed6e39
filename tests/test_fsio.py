from __future__ import annotations

import errno
import hashlib
import io
import os
from pathlib import Path

import numpy as np
import pytest

from vbcli import fsio
from vbcli.errors import NotTextError, OutputExistsError, OutputIsInputError, TakeError
from vbcli.fsio import (
    FINGERPRINT_BLOCK,
    FINGERPRINT_BLOCKS,
    atomic_dir,
    atomic_open,
    atomic_path,
    fingerprint_file,
    write_bytes,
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


# --------------------------------------------------------------------------- outputs never replace inputs


@pytest.fixture
def inputs():
    """Declare inputs for one test; they are forgotten after it."""
    yield lambda *entries: fsio.declare_inputs(entries)
    fsio.clear_inputs()


def test_an_input_is_never_written_over_through_a_symlink_dotdot_or_hard_link(tmp_path: Path, inputs) -> None:
    bag = tmp_path / "s.bag"
    bag.write_bytes(b"recording")
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.bag").symlink_to(bag)
    os.link(bag, tmp_path / "hard.bag")
    inputs(fsio.input_entry(bag))
    for out in (bag, tmp_path / "sub" / ".." / "s.bag", tmp_path / "link.bag", tmp_path / "hard.bag"):
        with pytest.raises(OutputIsInputError, match=f"output {out} is the input {bag}"):
            write_bytes(out, b"take", overwrite=True)
        with pytest.raises(OutputIsInputError), atomic_dir(out, overwrite=True):
            pass
    assert bag.read_bytes() == b"recording"
    write_bytes(tmp_path / "other.bin", b"fine")  # other outputs are written as before


def test_a_directory_holding_an_input_is_not_replaced(tmp_path: Path, inputs) -> None:
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "s.bag").write_bytes(b"recording")
    inputs(fsio.input_entry(rec / "s.bag"))
    with pytest.raises(OutputIsInputError, match="contains the input"), \
            atomic_dir(tmp_path / "rec" / "x" / "..", overwrite=True):
        pass
    assert (rec / "s.bag").read_bytes() == b"recording"


def test_files_of_an_input_directory_are_inputs(tmp_path: Path, inputs) -> None:
    refs = tmp_path / "refs"
    refs.mkdir()
    (refs / "text").write_text("u1 hello\n")
    inputs(fsio.input_entry(refs))
    with pytest.raises(OutputIsInputError, match=f"is a file of the input directory {refs}"):
        write_text(refs / "text", "x", overwrite=True)
    write_text(refs / "new", "a new file beside the inputs harms none")
    assert (refs / "text").read_text() == "u1 hello\n"


def test_files_a_command_updates_are_refused_only_as_named_outputs(tmp_path: Path, inputs) -> None:
    manifest = tmp_path / "take" / "take.json"
    manifest.parent.mkdir()
    manifest.write_text("{}")
    inputs(fsio.input_entry(manifest, "take.json, a file of the input take take", written=True))
    write_text(manifest, '{"updated": 1}', overwrite=True)  # the command itself updates the take
    with pytest.raises(OutputIsInputError, match="is take.json, a file of the input take take"):
        fsio.check_outputs([None, "-", manifest])


def test_temporary_paths_are_named_as_their_outputs(tmp_path: Path) -> None:
    final = tmp_path / "beams" / "ds.wav"
    with atomic_path(final) as tmp:
        assert tmp.name.startswith(".ds.wav.partial-")
        message = fsio.shown_path(f"{tmp}: cannot write")
        with atomic_path(tmp, overwrite=True) as inner:
            assert fsio.shown_path(f"{inner}: x") == f"{final}: x"
        tmp.write_bytes(b"x")
    assert message == f"{final}: cannot write"


def test_a_full_disk_names_the_output_not_its_temporary_file(tmp_path: Path) -> None:
    final = tmp_path / "out.txt"
    with pytest.raises(OSError) as info, atomic_open(final, "w") as handle:
        handle.write("x")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(final)
    assert not final.exists() and list(tmp_path.iterdir()) == []


def test_a_worker_removes_only_its_own_partials(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "a.wav") as a, atomic_dir(tmp_path / "d") as d:
        a.write_bytes(b"x")
        (d / "f").write_bytes(b"y")
        with monkeypatch.context() as m:
            m.setattr(os, "getpid", lambda: -1)  # another process: they are not its partials
            fsio.remove_partials()
        assert a.exists() and d.exists()
        fsio.remove_partials()
        assert not a.exists() and not d.exists()
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_read_text_names_a_binary_file(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "hyp.txt"
    path.write_bytes(b"u1 hello\nu2 \x89PNG\r\n")
    with pytest.raises(NotTextError, match=r"hyp.txt: not UTF-8 text \(byte 0x89 on line 2\); expected hyps"):
        fsio.read_text(path, "hyps")
    with pytest.raises(TakeError, match="not UTF-8 text"):
        fsio.read_text(path, "hyps", TakeError)
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(b"\xff\xfe")))
    with pytest.raises(NotTextError, match="<stdin>: not UTF-8 text"):
        fsio.read_text("-")
    path.write_text("héllo\n", encoding="utf-8")
    assert fsio.read_text(path) == "héllo\n"
