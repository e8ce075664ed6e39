"""Atomic file output: write to a temporary sibling, then rename.

Nothing the user had is lost: an existing output is only replaced when
``overwrite`` is true, and only once the new content is complete.  An
interrupted write leaves the previous file (or nothing) in place.

A command declares the files it reads (:func:`declare_inputs`); from then
on no output may be one of them, contain one, or be a file inside an input
directory, with or without ``overwrite`` (:class:`OutputIsInputError`,
checked by :func:`check_writable`, so by every atomic writer).  The
temporary ``.NAME.partial-*`` paths being written are known
(:func:`shown_path` names the user's path instead; :func:`remove_partials`
deletes them when a worker process is terminated).  :func:`read_text` is the
one reader of a user's text file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vbcli.errors import NotTextError, OutputExistsError, OutputIsInputError, VbeamError

STDIO = "-"


# --------------------------------------------------------------------------- outputs never replace inputs


@dataclass(frozen=True)
class Input:
    """A path a command reads.

    ``label`` names it in messages ("the input s.bag", "audio.wav, a file of
    the input take T"); ``tree``: a directory whose files are all inputs;
    ``written``: the command itself updates it (a file of a take it adds to),
    so only outputs the user named are checked against it.
    """

    path: Path  # resolved: symlinks and .. followed
    label: str
    tree: bool = False
    written: bool = False
    shown: str = ""  # the path as the user gave it


_INPUTS: list[Input] = []


def resolved(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.realpath(os.fspath(path)))


def input_entry(path: str | os.PathLike[str], label: str | None = None, tree: bool | None = None,
                written: bool = False) -> Input:
    """An :class:`Input` for ``path``; a directory is a tree of inputs unless ``tree`` says otherwise."""
    real = resolved(path)
    kind = "directory " if real.is_dir() else ""
    return Input(real, label or f"the input {kind}{os.fspath(path)}", real.is_dir() if tree is None else tree,
                 written, os.fspath(path))


def declare_inputs(entries: Iterable[Input]) -> None:
    """Set the inputs of the running command (replacing any declared before)."""
    _INPUTS[:] = list(entries)


def declared_inputs() -> list[Input]:
    return list(_INPUTS)


def clear_inputs() -> None:
    _INPUTS.clear()
    _SHOWN.clear()


def _conflict(out: Path, entry: Input, user_named: bool) -> str | None:
    if entry.written and not user_named:
        return None
    inp = entry.path
    same = out == inp
    if not same and out.exists() and inp.exists():
        with contextlib.suppress(OSError):
            same = os.path.samefile(out, inp)
    if same:
        return "is"
    if inp.is_relative_to(out):
        return "contains"
    if entry.tree and out.is_relative_to(inp) and (out.exists() or out.is_symlink()):
        return "is a file of"
    return None


def check_not_input(path: str | os.PathLike[str], user_named: bool = False) -> None:
    """Raise ``OutputIsInputError`` if writing ``path`` would replace a declared input.

    Refused: ``path`` is an input (or the same file, through symlinks, ``..``
    or a hard link), a directory holding one, or an existing file inside an
    input directory.  ``user_named``: the user gave ``path`` (``-o``), so the
    files of a take the command updates itself are refused too.
    """
    if not _INPUTS or os.fspath(path) == STDIO:
        return
    out = resolved(path)
    for entry in _INPUTS:
        kind = _conflict(out, entry, user_named)
        if kind is not None:
            raise OutputIsInputError(
                f"output {os.fspath(path)} {kind} {entry.label}: a command never writes over its own "
                "inputs, with or without --overwrite",
                hint="choose another output path",
            )


def check_outputs(paths: Iterable[str | os.PathLike[str] | None]) -> None:
    """:func:`check_not_input` for every output the user named (``None`` and ``-`` skipped)."""
    for path in paths:
        if path is not None:
            check_not_input(path, user_named=True)


# --------------------------------------------------------------------------- partial outputs

_PARTIALS: dict[Path, tuple[Path, int]] = {}  # temporary path -> (final path, pid that writes it)
_SHOWN: dict[str, str] = {}  # the temporary paths of this command (the latest SHOWN_KEPT) -> final paths
SHOWN_KEPT = 1024


def _begin_partial(tmp: Path, final: Path) -> None:
    _PARTIALS[tmp] = (final, os.getpid())
    _SHOWN[str(tmp)] = str(final)
    while len(_SHOWN) > SHOWN_KEPT:
        del _SHOWN[next(iter(_SHOWN))]


def _end_partial(tmp: Path) -> None:
    _PARTIALS.pop(tmp, None)


def shown_path(text: str) -> str:
    """``text`` with every temporary ``.NAME.partial-*`` path replaced by the output it becomes."""
    for tmp in sorted(_SHOWN, key=len, reverse=True):
        if tmp in text:
            text = text.replace(tmp, _SHOWN[tmp])
    return text


def remove_partials() -> None:
    """Delete the temporary outputs this process is writing (a terminated worker's last act)."""
    me = os.getpid()
    for tmp, (_, pid) in list(_PARTIALS.items()):
        if pid != me:
            continue
        with contextlib.suppress(OSError):
            if tmp.is_dir() and not tmp.is_symlink():
                shutil.rmtree(tmp)
            else:
                tmp.unlink()
        _PARTIALS.pop(tmp, None)


PARTIAL_MARKERS = (".partial-", ".old-", ".sim-")


def is_partial_name(name: str) -> bool:
    """A name vbeam's writers give to temporary outputs (``.NAME.partial-*``, ``.NAME.old-*``...)."""
    if name.endswith(".partial"):
        return True
    return name.startswith(".") and any(marker in name for marker in PARTIAL_MARKERS)


# --------------------------------------------------------------------------- reading a user's text


def read_text(path: str | os.PathLike[str], what: str = "text",
              error: type[VbeamError] = NotTextError) -> str:
    """A user's text file (``-``: standard input) as a string.

    A file that is not UTF-8 (binary, or another encoding) raises ``error``
    (``NotTextError``, or the caller's class) naming the file and ``what`` it
    should be; a missing file raises ``FileNotFoundError``.
    """
    stdin = os.fspath(path) == STDIO
    shown = "<stdin>" if stdin else os.fspath(path)
    data = sys.stdin.buffer.read() if stdin else Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise error(
            f"{shown}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); expected {what}",
            hint="is it the right file? Text in another encoding converts with: iconv -t UTF-8",
        ) from None


def read_json(path: str | os.PathLike[str], what: str = "JSON", error: type[VbeamError] = VbeamError) -> Any:
    """A user's JSON file, parsed; ``error`` naming the file when it is missing, not UTF-8 or not JSON."""
    try:
        text = read_text(path, what, error)
    except FileNotFoundError:
        raise error(f"{os.fspath(path)}: file not found; expected {what}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{os.fspath(path)}: not valid JSON ({exc.msg}, line {exc.lineno} column {exc.colno}); "
                    f"expected {what}") from None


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


def check_writable(path: str | os.PathLike[str], overwrite: bool) -> None:
    """Raise ``OutputIsInputError`` if ``path`` would replace an input (:func:`check_not_input`),
    ``OutputExistsError`` if it exists and ``overwrite`` is false."""
    check_not_input(path)
    path = Path(path)
    if not overwrite and (path.exists() or path.is_symlink()):
        raise OutputExistsError(path)


_OUTPUT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}


def _name_output(exc: OSError, tmp: Path, final: Path) -> OSError:
    """An OSError of writing ``tmp`` renamed to name ``final`` (the disk is full: say which output)."""
    if exc.filename == str(tmp) or (exc.filename is None and exc.errno in _OUTPUT_ERRNOS):
        return OSError(exc.errno, exc.strerror or str(exc), str(final))
    return exc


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
    _begin_partial(tmp, final)
    try:
        yield tmp
        check_writable(final, overwrite)
        _publish_mode(tmp)
        os.replace(tmp, final)
    except OSError as exc:
        named = _name_output(exc, tmp, final)
        if named is exc:
            raise
        raise named from exc
    finally:
        if tmp.exists():
            tmp.unlink()
        _end_partial(tmp)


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
    _begin_partial(tmp, final)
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
        _end_partial(tmp)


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
