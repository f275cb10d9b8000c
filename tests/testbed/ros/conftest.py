"""Fixtures of the ROS tests: one real roscore per session, rospy in the test process, and
``testbed serve`` as a subprocess.

The ROS tests never skip in CI: with ``CI`` set, a missing ROS is an error (``make ros``
installs it); elsewhere they skip with the reason.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import xmlrpc.client
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from testbed.ros.environment import import_rospy, ros_available
from testbed.ros.master import RosMaster

SERVE_READY_PARAM = "/testbed_serve/ready"
READY_TIMEOUT_S = 90.0


def _require_ros() -> None:
    if ros_available():
        return
    if os.environ.get("CI"):
        pytest.fail("ROS 1 is missing in CI: `make ros` must install it (the ROS tests never skip)")
    pytest.skip("ROS 1 (rospy, roscore) is not installed: run `make ros`")


@pytest.fixture(scope="session")
def ros_master(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RosMaster]:
    """A real roscore on a free port for the whole session (it takes seconds to start)."""
    _require_ros()
    with RosMaster.start(tmp_path_factory.mktemp("roscore")) as master:
        yield master


def master_call(uri: str, method: str, *args: Any) -> Any:
    """One XML-RPC call to the master; returns the value (raises on a failed call)."""
    code, msg, value = getattr(xmlrpc.client.ServerProxy(uri), method)("/testbed_tests", *args)
    if code != 1:
        raise RuntimeError(f"{method}{args}: {msg}")
    return value


def get_param(uri: str, name: str) -> Any:
    """The parameter's value, or None when unset."""
    with contextlib.suppress(RuntimeError):
        return master_call(uri, "getParam", name)
    return None


@pytest.fixture
def ros_env(ros_master: RosMaster) -> Iterator[dict[str, str]]:
    """The environment of a subprocess on the session master; this process's ROS variables
    point at it too. Teardown deletes ``/use_sim_time`` so that sim time does not leak."""
    env = ros_master.env()
    saved = {k: os.environ.get(k) for k in ("ROS_MASTER_URI", "ROS_HOME", "ROS_LOG_DIR", "ROS_IP")}
    for k in saved:
        os.environ[k] = env[k]
    yield env
    with contextlib.suppress(RuntimeError):
        master_call(ros_master.uri, "deleteParam", "/use_sim_time")
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="session")
def rospy_node(ros_master: RosMaster) -> Any:
    """rospy with this process's node (one per process) on the session master."""
    for k, v in ros_master.env().items():
        if k.startswith("ROS_"):
            os.environ[k] = v
    rospy = import_rospy()
    rospy.init_node("testbed_test", anonymous=True, disable_signals=True)
    return rospy


@dataclass
class ServeHandle:
    """A running ``testbed serve`` subprocess."""

    proc: subprocess.Popen[bytes]
    out: Path
    uri: str
    log: Path
    argv: list[str] = field(default_factory=list)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
        """Send ``sig`` and wait for the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout)

    def summary(self) -> dict[str, Any]:
        data: dict[str, Any] = json.loads((self.out / "summary.json").read_text())
        return data

    def output(self) -> str:
        return self.log.read_text(errors="replace")


def wait_ready(h: ServeHandle, timeout_s: float = READY_TIMEOUT_S) -> None:
    """Until serve sets its ready parameter (fails with its output if it exits first)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if h.proc.poll() is not None:
            raise AssertionError(f"serve exited {h.proc.returncode}:\n{h.output()}")
        if get_param(h.uri, SERVE_READY_PARAM) is True:
            return
        time.sleep(0.1)
    raise AssertionError(f"serve not ready after {timeout_s} s:\n{h.output()}")


@pytest.fixture
def serve(
    ros_env: dict[str, str], ros_master: RosMaster, tmp_path: Path
) -> Iterator[Callable[..., ServeHandle]]:
    """Factory: ``serve("lab_2drone", "--duration", "5", sim_time=True, factor=4.0)``
    starts ``testbed serve`` (waits until it is ready) and returns its :class:`ServeHandle`."""
    handles: list[ServeHandle] = []

    def start(
        scenario: str = "lab_2drone",
        *extra: str,
        sim_time: bool = False,
        factor: float | None = None,
        name: str = "serve",
    ) -> ServeHandle:
        if sim_time:
            master_call(ros_master.uri, "setParam", "/use_sim_time", True)
        out = tmp_path / name
        argv = [sys.executable, "-m", "testbed", "serve", scenario, "--out", str(out), "--quiet"]
        if factor is not None:
            argv += ["--real-time-factor", str(factor)]
        argv += list(extra)
        log = tmp_path / f"{name}.log"
        with log.open("wb") as f:
            proc = subprocess.Popen(argv, env=ros_env, stdout=f, stderr=subprocess.STDOUT)
        h = ServeHandle(proc, out, ros_master.uri, log, argv)
        handles.append(h)
        wait_ready(h)
        return h

    yield start
    for h in handles:
        if h.proc.poll() is None:
            h.proc.send_signal(signal.SIGTERM)
            try:
                h.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                h.proc.kill()
                h.proc.wait()
        # The next test must not see this one's ready flag.
        with contextlib.suppress(RuntimeError):
            master_call(ros_master.uri, "deleteParam", SERVE_READY_PARAM)
