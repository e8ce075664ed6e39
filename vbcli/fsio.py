"""Atomic file output: write to a temporary sibling, then rename.

Nothing the user had is lost: an existing output is only replaced when
``overwrite`` is true, and only once the new content is complete.  An
interrupted write leaves the previous file (or nothing) in place.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vbcli.errors import OutputExistsError

STDIO = "-"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publish_mode(path: Path, directory: bool = False) -> None:
    """Give a temporary file or directory the mode a plain ``open``/``mkdir`` would have.

    ``mkstemp``/``mkdtemp`` create private (0600/0700) entries; outputs
    should respect the user's umask like any other file they create.
    """
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


def check_writable(path: Path, overwrite: bool) -> None:
    """Raise ``OutputExistsError`` if ``path`` exists and ``overwrite`` is false."""
    if not overwrite and (path.exists() or path.is_symlink()):
        raise OutputExistsError(path)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched.
    The suffix of ``path`` is kept so that libraries choosing a format by
    extension (soundfile, OpenCV) still work on the temporary name.
    """
    final = Path(path)
    check_writable(final, overwrite)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{final.name}.partial-", suffix="".join(final.suffixes[-1:]), dir=final.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        check_writable(final, overwrite)
        _publish_mode(tmp)
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike[str], mode: str = "w", overwrite: bool = False
) -> Iterator[Any]:
    """Open ``path`` for writing atomically; ``-`` means standard output."""
    if str(path) == STDIO:
        stream = sys.stdout.buffer if "b" in mode else sys.stdout
        yield stream
        stream.flush()
        return
    with atomic_path(path, overwrite) as tmp:
        encoding = None if "b" in mode else "utf-8"
        newline = None if "b" in mode else ""
        with open(tmp, mode, encoding=encoding, newline=newline) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())


def write_text(path: str | os.PathLike[str], text: str, overwrite: bool = False) -> None:
    with atomic_open(path, "w", overwrite) as handle:
        handle.write(text)


def write_bytes(path: str | os.PathLike[str], data: bytes, overwrite: bool = False) -> None:
    with atomic_open(path, "wb", overwrite) as handle:
        handle.write(data)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Build a directory under a temporary name; move it onto ``path`` on success.

    With ``overwrite`` an existing directory is replaced only after the new
    one is complete (it is moved aside first and deleted last).
    """
    final = Path(path)
    check_writable(final, overwrite)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.partial-", dir=final.parent))
    try:
        yield tmp
        check_writable(final, overwrite)
        _publish_mode(tmp, directory=True)
        aside = None
        if final.exists():
            aside = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=final.parent))
            os.rmdir(aside)
            os.replace(final, aside)
        os.replace(tmp, final)
        if aside is not None:
            if aside.is_dir() and not aside.is_symlink():
                shutil.rmtree(aside)
            else:
                aside.unlink()
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


FINGERPRINT_BLOCKS = 64
FINGERPRINT_BLOCK = 1 << 16


def fingerprint_file(path: str | os.PathLike[str]) -> str:
    """A cheap content fingerprint of a file: ``fp1:`` + hex SHA-256 of its size and sampled blocks.

    The digest covers the size (8 bytes, little-endian) and ``FINGERPRINT_BLOCKS``
    blocks of ``FINGERPRINT_BLOCK`` bytes at evenly spaced offsets from the first
    byte to the last (the whole file when it is smaller than that).  It tells
    files apart as a hash does for all practical purposes (different
    recordings differ in their first, last and sampled bytes) while reading
    4 MiB of a file of any size; unlike :func:`sha256_file` it does not prove
    that every byte is the same.
    """
    digest = hashlib.sha256(b"vbeam-fingerprint-1\0")
    with open(path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        digest.update(size.to_bytes(8, "little"))
        if size <= FINGERPRINT_BLOCKS * FINGERPRINT_BLOCK:
            while chunk := handle.read(1 << 20):
                digest.update(chunk)
        else:
            last = size - FINGERPRINT_BLOCK
            for k in range(FINGERPRINT_BLOCKS):
                digest.update(os.pread(handle.fileno(), FINGERPRINT_BLOCK, last * k // (FINGERPRINT_BLOCKS - 1)))
    return "fp1:" + digest.hexdigest()


def sha256_file(path: str | os.PathLike[str], block: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in blocks (memory flat in the file size)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(block):
            digest.update(chunk)
    return digest.hexdigest()
