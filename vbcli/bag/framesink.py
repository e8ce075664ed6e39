"""Frame files hashed and written by a separate process while the bag is read.

Writing a take's frames means hashing and copying most of the bag's bytes.
In a thread that work waits for the interpreter lock, which the reading
loop holds nearly all the time, so it does not overlap; in a process it
runs on the other core.  The reading process sends small jobs through a
pipe, never the frames themselves: for a frame whose bytes lie contiguous
in a bag file (an uncompressed ROS 1 chunk) ``(file, offset, length)``,
which the worker copies from the page cache into the frame file; for any
other frame the reading process writes the file and the worker hashes it.

The worker streams the frame index (``frames.csv``) as it goes, so memory
does not grow with the number of frames.  This module imports only the
standard library: a spawned worker starts in tens of milliseconds.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import heapq
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

# (index, stamp_ns, path relative to the take, source file or "", offset, length, prefix, transform):
# with a source, the worker copies ``length`` bytes at ``offset`` of it into the frame file, after
# ``prefix`` (a file header, usually b"") and through ``transform`` (TRANSFORMS; "" for none);
# without, the frame file was written by the reading process and the worker hashes it.
Job = tuple[int, int, str, str, int, int, bytes, str]

BATCH = 16  # jobs per message to the worker
_CREATE = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0)
_READ = os.O_RDONLY | getattr(os, "O_CLOEXEC", 0)


def write_file(path: str, payload: Any, prefix: bytes = b"") -> None:
    """Write ``prefix`` + ``payload`` (bytes-like) to ``path`` with plain system calls."""
    fd = os.open(path, _CREATE, 0o666)
    try:
        for part in (prefix, payload):
            view = memoryview(part)
            while view:  # os.write may write less than asked
                view = view[os.write(fd, view):]
    finally:
        os.close(fd)


def _swap3(data: memoryview) -> bytes:
    import numpy as np  # only workers that convert pixels pay for the import

    return np.frombuffer(data, np.uint8).reshape(-1, 3)[:, ::-1].tobytes()


def _swap16(data: memoryview) -> bytes:
    import numpy as np

    return np.frombuffer(data, "<u2").astype(">u2").tobytes()


# pixel conversions a worker applies on the way: BGR <-> RGB of 8-bit pixels; 16-bit little- <-> big-endian
TRANSFORMS = {"swap3": _swap3, "swap16": _swap16}


def _read(fd: int, buf: bytearray, length: int, offset: int, name: str) -> tuple[bytearray, memoryview]:
    if len(buf) < length:
        buf = bytearray(length + length // 4)  # reused between frames: no fresh pages per frame
    view = memoryview(buf)[:length]
    if os.preadv(fd, [view], offset) != length:
        raise OSError(0, f"{name} has fewer than {length} bytes at byte {offset} (changed while it was read?)", name)
    return buf, view


def _peak_kb() -> int:
    """This process's peak resident size in KiB since exec (VmHWM; ru_maxrss would count the pages it
    shared with the reading process between fork and exec), 0 where /proc is not there."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _serve(conn: Connection, reply: Connection, root: str, index_path: str) -> None:
    """The worker: jobs in, frame files and index rows (no header) out.

    Replies ``("ok", frames, peak resident KiB)`` or ``("error", errno, message, file)``.
    """
    fds: dict[str, int] = {}
    buf = bytearray()
    count = 0
    try:
        with open(index_path, "w", encoding="utf-8", newline="") as handle:
            rows = csv.writer(handle, lineterminator="\n")
            while (batch := conn.recv()) is not None:
                out = []
                for index, stamp_ns, rel, src, offset, length, prefix, transform in batch:
                    path = os.path.join(root, rel)
                    digest = hashlib.sha256(prefix)
                    if src:
                        if src not in fds:
                            fds[src] = os.open(src, _READ)
                        buf, view = _read(fds[src], buf, length, offset, src)
                        data = TRANSFORMS[transform](view) if transform else view
                        write_file(path, data, prefix)
                    else:
                        fd = os.open(path, _READ)
                        try:
                            buf, view = _read(fd, buf, length, 0, path)
                        finally:
                            os.close(fd)
                        data = view
                    digest.update(data)
                    out.append((index, stamp_ns, rel, digest.hexdigest()))
                    view.release()
                rows.writerows(out)
                count += len(out)
        reply.send(("ok", count, _peak_kb()))
    except EOFError:
        return  # the reading process went away without closing: nothing to report to
    except OSError as exc:
        _reply(reply, ("error", exc.errno, exc.strerror or str(exc), exc.filename))
    except Exception as exc:  # noqa: BLE001 (reported to the reading process, which raises it)
        _reply(reply, ("error", 0, f"{type(exc).__name__}: {exc}", None))
    finally:
        for fd in fds.values():
            os.close(fd)


def _reply(reply: Connection, message: tuple[Any, ...]) -> None:
    with contextlib.suppress(OSError):  # the reading process may be gone already
        reply.send(message)


def _worker_path() -> list[str]:
    """The directories holding vbcli and numpy, wherever they were installed (the worker runs without site)."""
    import importlib.util

    paths = [str(Path(__file__).resolve().parents[2])]
    spec = importlib.util.find_spec("numpy")
    if spec is not None and spec.origin:
        paths.append(str(Path(spec.origin).resolve().parents[1]))
    return list(dict.fromkeys(paths))


class SinkError(OSError):
    """The frame worker failed (its OSError, re-raised in the reading process)."""


class _Worker:
    """One ``python -m vbcli.bag.framesink`` process and its two pipes."""

    def __init__(self, root: str, index_path: str) -> None:
        jobs_r, jobs_w = os.pipe()
        reply_r, reply_w = os.pipe()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (*_worker_path(), env.get("PYTHONPATH")) if p)
        try:
            self.proc = subprocess.Popen(
                # -S: the worker needs only the standard library, vbcli and numpy (on PYTHONPATH); starts faster
                [sys.executable, "-S", "-m", "vbcli.bag.framesink", str(jobs_r), str(reply_w), root, index_path],
                pass_fds=(jobs_r, reply_w), stdin=subprocess.DEVNULL, env=env,
            )
        except BaseException:
            os.close(jobs_w)
            os.close(reply_r)
            raise
        finally:
            os.close(jobs_r)
            os.close(reply_w)
        self.index_path = index_path
        self.peak_kb = 0  # the worker's own peak resident size, known once it finished
        self.jobs = Connection(jobs_w, readable=False)
        self.reply = Connection(reply_r, writable=False)
        self.closed = False

    def send(self, batch: list[Job] | None) -> None:
        if self.reply.poll():  # the worker stopped early: it replied with its error
            self.finish()
        try:
            self.jobs.send(batch)
        except (BrokenPipeError, ConnectionResetError):
            self.finish()

    def finish(self) -> int:
        self.closed = True
        self.jobs.close()
        try:
            reply = self.reply.recv()
        except (EOFError, ConnectionResetError) as exc:
            raise SinkError(0, f"the frame writer process ended without a reply (exit status "
                               f"{self.proc.wait()})") from exc
        finally:
            self.reply.close()
            self.proc.wait()
        if reply[0] == "error":
            raise SinkError(reply[1] or 0, reply[2], reply[3])
        self.peak_kb = int(reply[2])
        return int(reply[1])

    def kill(self) -> None:
        if not self.closed:
            self.closed = True
            self.proc.kill()
            self.proc.wait()
            self.jobs.close()
            self.reply.close()


class FrameSink:
    """The reading side: queue jobs, then :meth:`close` waits for the workers and re-raises a failure.

    ``workers`` processes take batches of jobs in turn; each streams its rows
    to a part of the index, and :meth:`close` merges the parts (in frame
    order, streaming) into ``index_path`` under ``header``.  A worker is
    ``python -m vbcli.bag.framesink`` started with ``subprocess`` (not
    ``multiprocessing``, which would re-import the caller's main module).
    """

    def __init__(self, root: str, index_path: str, header: Sequence[str], workers: int = 1) -> None:
        self._index = index_path
        self._header = list(header)
        self._workers: list[_Worker] = []
        try:
            for k in range(max(1, workers)):
                self._workers.append(_Worker(root, f"{index_path}.part{k}"))
        except BaseException:
            self.abort()
            raise
        self._batch: list[Job] = []
        self._turn = 0
        self._closed = False
        self.peak_kb = 0  # the largest worker's peak resident size, after close()

    def add(self, job: Job) -> None:
        self._batch.append(job)
        if len(self._batch) >= BATCH:
            self._flush()

    def _flush(self) -> None:
        if self._batch:
            batch, self._batch = self._batch, []
            self._workers[self._turn].send(batch)
            self._turn = (self._turn + 1) % len(self._workers)

    def close(self) -> int:
        """Send the last jobs, wait for the workers, merge the index; the number of frames written."""
        if self._closed:
            return 0
        self._closed = True
        try:
            self._flush()
            for w in self._workers:
                w.send(None)
            count = sum(w.finish() for w in self._workers)
            self.peak_kb = max(w.peak_kb for w in self._workers)
            _merge([w.index_path for w in self._workers], self._index, self._header)
        except BaseException:
            self.abort()
            raise
        return count

    def abort(self) -> None:
        """Stop the workers without waiting for their jobs (the take is being discarded)."""
        self._closed = True
        for w in self._workers:
            w.kill()
        for w in self._workers:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(w.index_path)


def _merge(parts: Sequence[str], out: str, header: Sequence[str]) -> None:
    """Index parts (rows ``index,...`` ascending in each) -> one file in index order; the parts are removed."""
    handles = [open(p, encoding="utf-8", newline="") for p in parts]  # noqa: SIM115 (closed below)
    try:
        with open(out, "w", encoding="utf-8", newline="") as dst:
            csv.writer(dst, lineterminator="\n").writerow(header)
            dst.writelines(heapq.merge(*handles, key=lambda line: int(line.split(",", 1)[0])))
    finally:
        for h in handles:
            h.close()
    for p in parts:
        os.unlink(p)


def main(argv: Sequence[str]) -> int:
    """Worker entry point: ``JOBS_FD REPLY_FD ROOT INDEX_PART_PATH``."""
    jobs_fd, reply_fd, root, index_path = argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the reading process stops us
    jobs = Connection(int(jobs_fd), writable=False)
    reply = Connection(int(reply_fd), readable=False)
    try:
        _serve(jobs, reply, root, index_path)
    finally:
        jobs.close()
        reply.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
