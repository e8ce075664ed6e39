"""A real ROS 1 master on a free loopback port, and the processes of a test around it."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

try:
    import rosgraph  # noqa: F401
    import rospy  # noqa: F401
    ROS = True
    WHY = ""
except ImportError as exc:  # pragma: no cover - CI installs ROS (make install)
    ROS = False
    WHY = f"ROS 1 is not importable ({exc}): make install as root installs ros-core and python3-rospy"

needs_ros = pytest.mark.skipif(not ROS, reason=WHY or "ROS 1 not importable")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def ros_env(tmp: Path, port: int) -> dict[str, str]:
    return {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_IP": "127.0.0.1",
            "ROS_HOSTNAME": "127.0.0.1", "ROS_HOME": str(tmp / "ros"), "ROS_LOG_DIR": str(tmp / "ros" / "log"),
            "PYTHONPATH": str(ROOT)}


@contextlib.contextmanager
def roscore(tmp: Path) -> Iterator[dict[str, str]]:
    """``roscore -p PORT`` on a free port; yields the environment that points at it."""
    port = free_port()
    env = ros_env(tmp, port)
    proc = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        import rosgraph

        master = rosgraph.Master("/vbeam_test", master_uri=env["ROS_MASTER_URI"])
        deadline = time.monotonic() + 30
        while True:
            try:
                master.getPid()
                master.getParam("/run_id")  # roscore sets it once its launch is up
                break
            except Exception:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("roscore did not come up") from None
                time.sleep(0.1)
        yield env
    finally:
        stop(proc)


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15) -> int:
    """End ``proc`` (its own process group) with ``sig``, then kill it; its exit code."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return int(proc.returncode)


def start(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    handle = open(log, "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(args, env=env, stdout=handle, stderr=subprocess.STDOUT, start_new_session=True)


def vbeam_live(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    return start([sys.executable, "-m", "vbcli", "live", *args], env, log)


def subscribed(env: dict[str, str], topic: str, node_prefix: str, timeout: float = 20) -> None:
    """Wait until a node whose name starts with ``node_prefix`` subscribes to ``topic``."""
    import rosgraph

    master = rosgraph.Master("/vbeam_test", master_uri=env["ROS_MASTER_URI"])
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        _, subs, _ = master.getSystemState()
        if any(t == topic and any(n.startswith(node_prefix) for n in nodes) for t, nodes in subs):
            return
        time.sleep(0.1)
    raise RuntimeError(f"nothing named {node_prefix}* subscribed to {topic} within {timeout} s")


def set_param(env: dict[str, str], name: str, value: object) -> None:
    import rosgraph

    rosgraph.Master("/vbeam_test", master_uri=env["ROS_MASTER_URI"]).setParam(name, value)
