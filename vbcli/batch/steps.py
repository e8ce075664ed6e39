"""What a worker does with one step: skip it when its outputs are up to date, else run its ``vbeam``
command line in a subprocess and record what it read and wrote.

Up to date means: the step's stamp (``RESULTS/.vbeam-batch/steps/<key>.json``, written when the
step succeeded) names the same command line, every file it read and wrote still has the sha256
it recorded, and, for a step that adds to a take, every file of the take's manifest entries the
step made (``take.json``: ``aoi``, ``beams/<method>``, ...) is present with the size and sha256
the manifest gives.  Timestamps play no part: a file touched but unchanged is up to date, a file
rewritten with other bytes (or truncated) is not.  Within one step each file is read for its sha256
once (:class:`Digests`), though the stamp, the manifest and the inputs recorded before the command
all name it.

Nothing here imports Dask; the functions are plain and run on a worker as on the client.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import vbcli
from vbcli.batch.graph import DEVNULL, Step
from vbcli.fsio import sha256_file, write_bytes, write_text
from vbcli.take import MANIFEST
from vbcli.takecheck import file_refs

STATE = ".vbeam-batch"  # batch's own folder inside the results folder (stamps, the shared-filesystem token)
STDERR_SHOWN = 12  # lines of a failed step's stderr kept in its report
PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class Outcome:
    """What became of a step: ``ran``, ``up-to-date``, ``failed`` or ``skipped`` (a step it needs
    failed); ``seconds`` and ``cpu_seconds``: wall and CPU time of its command."""

    key: str
    status: str
    seconds: float = 0.0
    exit_code: int | None = None
    error: str = ""
    stdout: str = ""
    cpu_seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status in ("ran", "up-to-date")


def vbeam_command() -> list[str]:
    """How a worker runs vbeam: its own Python with this vbcli package."""
    return [sys.executable, "-m", "vbcli"]


def stamp_path(results: str | os.PathLike[str], key: str) -> Path:
    safe = key.replace("/", "__").replace(":", "--")
    return Path(results) / STATE / "steps" / f"{safe}.json"


def _at(cwd: str, name: str) -> Path:
    """``name`` (as the step gives it: relative to the client's working folder) on this machine."""
    return Path(cwd, name)


def _files(path: Path) -> Iterator[Path]:
    if path.is_dir():
        yield from sorted(p for p in path.rglob("*") if p.is_file())
    elif path.exists():
        yield path


class Digests:
    """sha256 of files, each read once while it stays the same file with the same size and times
    (device, inode, size, mtime and ctime in ns): one per step run, so that a file the stamp, the
    manifest and the step's inputs all name is read once.  ``forget`` after the command ran."""

    def __init__(self) -> None:
        self._known: dict[tuple[int, ...], str] = {}

    def __call__(self, path: Path) -> str:
        st = path.stat()
        key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        digest = self._known.get(key)
        if digest is None:
            digest = self._known[key] = sha256_file(path)
        return digest

    def forget(self) -> None:
        self._known.clear()


def hashes(paths: Sequence[str], cwd: str, digest: Digests | None = None) -> dict[str, str | None]:
    """sha256 of each file (of every file of a directory, named inside it), ``None`` for a path that
    does not exist."""
    digest = digest or Digests()
    out: dict[str, str | None] = {}
    for name in paths:
        path = _at(cwd, name)
        found = list(_files(path))
        if not found:
            out[name] = None
        for file in found:
            out[name if file == path else str(Path(name) / file.relative_to(path))] = digest(file)
    return out


def manifest_problems(step: Step, cwd: str, digest: Digests | None = None) -> list[str]:
    """How the take's manifest disagrees with what the step should have made (empty: it agrees)."""
    digest = digest or Digests()
    if step.take is None or not step.manifest:
        return []
    take = _at(cwd, step.take)
    try:
        streams = json.loads((take / MANIFEST).read_text(encoding="utf-8"))["streams"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [f"{take / MANIFEST}: not readable ({exc})"]
    entries: list[Any] = []
    for stream, key in step.manifest:
        if stream == "*":
            entries += [v for v in streams.values() if isinstance(v, dict) and v.get("made_by") == step.made_by]
            continue
        entry = streams.get(stream)
        if key is not None:
            entry = entry.get(key) if isinstance(entry, dict) else None
        if entry is None:
            return [f"{take / MANIFEST}: no {stream}{'/' + key if key else ''} entry"]
        entries.append(entry)
    problems = []
    for entry in entries:
        for ref in file_refs(entry):
            path = take / ref["path"]
            if not path.is_file() or path.stat().st_size != ref["bytes"]:
                problems.append(f"{path}: missing or not the size take.json gives")
            elif ref["sha256"] is not None and digest(path) != ref["sha256"]:
                problems.append(f"{path}: sha256 differs from take.json")
    return problems


def up_to_date(step: Step, results: str, cwd: str, digest: Digests | None = None) -> bool:
    """Whether the step's outputs exist and are what its last successful run made of its inputs."""
    digest = digest or Digests()
    try:
        stamp = json.loads(stamp_path(_at(cwd, results), step.key).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not isinstance(stamp, dict) or stamp.get("argv") != list(step.argv) or stamp.get("stdout") != step.stdout:
        return False
    recorded = {**stamp.get("inputs", {}), **stamp.get("outputs", {})}
    if any(v is None for v in stamp.get("outputs", {}).values()):
        return False
    if not recorded or hashes(list(recorded), cwd, digest) != recorded:
        return False
    return not manifest_problems(step, cwd, digest)


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """The step's process ends when its worker does (SIGKILL of the worker included), so that a
    step rerun elsewhere never races an orphan writing the same take."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _tail(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return "\n".join(lines[-STDERR_SHOWN:])


def run_step(step: Step, results: str, cwd: str, *needed: Outcome) -> Outcome:
    """Run ``step`` unless it is up to date; ``needed``: the outcomes of the steps it depends on.

    The step's paths are relative to ``cwd`` (the client's working folder, the same path on every
    worker: the shared filesystem); its command runs there.

    A failure (the command's exit 1 or 2, or any other) is returned, never raised: Dask must not
    retry a step that fails for its input.  A worker that dies while the step runs is another
    matter: Dask reruns the task elsewhere and this function starts over.
    """
    failed = [n.key for n in needed if not n.ok]
    if failed:
        return Outcome(step.key, "skipped", error=f"needs {', '.join(failed)}")
    digest = Digests()
    if up_to_date(step, results, cwd, digest):
        return Outcome(step.key, "up-to-date")
    missing = [name for name in step.inputs if not _at(cwd, name).exists()]
    if missing:
        return Outcome(step.key, "failed", error=f"missing input: {', '.join(missing)}")
    before = hashes(step.inputs, cwd, digest)
    for folder in step.mkdirs:
        _at(cwd, folder).mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()  # the command's own time: what make would spend on the step
    code, out, err, cpu = _run([*vbeam_command(), *step.argv], cwd)
    seconds = time.perf_counter() - start
    if code != 0:
        how = f"exit {code}" if code > 0 else f"killed by signal {-code}"
        error = _tail(err.decode("utf-8", "replace")) or "(nothing on stderr)"
        return Outcome(step.key, "failed", seconds, code, f"{how}: {error}", cpu_seconds=cpu)
    digest.forget()  # the command rewrote its outputs: read them afresh
    stdout = ""
    if step.stdout == DEVNULL:
        pass
    elif step.stdout is not None:
        _at(cwd, step.stdout).parent.mkdir(parents=True, exist_ok=True)
        write_bytes(_at(cwd, step.stdout), out, overwrite=True)  # whole, atomically, once the step succeeded
    else:
        stdout = out.decode("utf-8", "replace")
    stamp = {"argv": list(step.argv), "stdout": step.stdout, "inputs": before,
             "outputs": hashes(step.outputs, cwd, digest), "seconds": round(seconds, 3),
             "cpu_seconds": round(cpu, 3), "vbeam_version": vbcli.__version__}
    write_text(stamp_path(_at(cwd, results), step.key), json.dumps(stamp, indent=1, sort_keys=True) + "\n", overwrite=True)
    return Outcome(step.key, "ran", seconds, 0, stdout=stdout, cpu_seconds=cpu)


def _run(argv: list[str], cwd: str) -> tuple[int, bytes, bytes, float]:
    """Exit code (negative: the signal), stdout, stderr and CPU seconds (user + system, the
    command's and its waited-for children's: ``wait4``) of one command."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, cwd=cwd,
                                preexec_fn=_die_with_parent)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return proc.returncode, out.read(), err.read(), usage.ru_utime + usage.ru_stime


def read_token(path: str, token: str, cwd: str) -> dict[str, str]:
    """On a worker: whether it sees the client's token file ``path`` holding ``token`` (and the
    client's working folder ``cwd``), and its vbeam version."""
    try:
        seen = Path(path).read_text(encoding="utf-8").strip()
    except OSError as exc:
        seen = f"{path} not readable: {exc.strerror or exc}"
    if seen == token and not Path(cwd).is_dir():
        seen = f"no folder {cwd} (the working folder the steps' paths are relative to)"
    return {"seen": "ok" if seen == token else seen, "version": vbcli.__version__}
