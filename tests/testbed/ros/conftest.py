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
import threading
import time
import xmlrpc.client
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from testbed.ros.environment import import_rospy, ros_available
from testbed.ros.master import RosMaster

SERVE_READY_PARAM = "/testbed_serve/ready"
READY_TIMEOUT_S = 180.0  # wall s: serve starts in seconds, but the machine may be loaded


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


def wait_subscribed(
    uri: str, topics: Iterable[str], node_prefix: str, proc: subprocess.Popen[Any]
) -> None:
    """Until a node named ``node_prefix...`` subscribes to every one of ``topics`` on the
    master at ``uri`` (fails if ``proc``, the node's process, exits first)."""
    want = set(topics)
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"{node_prefix}: exited {proc.returncode} before subscribing")
        _pubs, subs, _srvs = master_call(uri, "getSystemState")
        have = {t for t, nodes in subs if any(n.startswith(node_prefix) for n in nodes)}
        if want <= have:
            return
        time.sleep(0.1)
    raise AssertionError(f"{node_prefix}: not subscribed to {sorted(want)} in {READY_TIMEOUT_S} s")


@pytest.fixture(scope="session")
def subscribed() -> Callable[[str, Iterable[str], str, subprocess.Popen[Any]], None]:
    """:func:`wait_subscribed`: ``subscribed(uri, topics, "/record", proc)``."""
    return wait_subscribed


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


def launch_serve(
    master: RosMaster,
    folder: Path,
    scenario: str = "lab_2drone",
    *extra: str,
    sim_time: bool = False,
    factor: float | None = None,
    name: str = "serve",
) -> ServeHandle:
    """Start ``testbed serve SCENARIO --out folder/name --quiet ...`` on ``master`` and wait
    until it is ready (``sim_time`` sets ``/use_sim_time`` first)."""
    if sim_time:
        master_call(master.uri, "setParam", "/use_sim_time", True)
    out = folder / name
    argv = [sys.executable, "-m", "testbed", "serve", scenario, "--out", str(out), "--quiet"]
    if factor is not None:
        argv += ["--real-time-factor", str(factor)]
    argv += list(extra)
    log = folder / f"{name}.log"
    with log.open("wb") as f:
        proc = subprocess.Popen(argv, env=master.env(), stdout=f, stderr=subprocess.STDOUT)
    h = ServeHandle(proc, out, master.uri, log, argv)
    try:
        wait_ready(h)
    except BaseException:
        end_serve(master, h)
        raise
    return h


def end_serve(master: RosMaster, h: ServeHandle) -> None:
    """SIGTERM (then SIGKILL) a serve still running; clear its ready flag on the master."""
    if h.proc.poll() is None:
        h.proc.send_signal(signal.SIGTERM)
        try:
            h.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            h.proc.kill()
            h.proc.wait()
    # The next test must not see this one's ready flag.
    with contextlib.suppress(RuntimeError):
        master_call(master.uri, "deleteParam", SERVE_READY_PARAM)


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
        h = launch_serve(
            ros_master, tmp_path, scenario, *extra, sim_time=sim_time, factor=factor, name=name
        )
        handles.append(h)
        return h

    yield start
    for h in handles:
        end_serve(ros_master, h)


@dataclass(frozen=True)
class ServeTools:
    """:func:`launch_serve` and :func:`end_serve`, for fixtures of a wider scope."""

    launch: Callable[..., ServeHandle] = launch_serve
    end: Callable[[RosMaster, ServeHandle], None] = end_serve


@pytest.fixture(scope="session")
def serve_tools() -> ServeTools:
    """``serve_tools.launch(master, folder, ...)`` / ``serve_tools.end(master, h)``: start a
    served lab in a module- or session-scoped fixture."""
    return ServeTools()


class PlainController:
    """A lab's node in plain rospy: the drivers' topics only (no testbed code).

    Latest pose (vrpn_client_ros) and navdata (``ardrone_autonomy.msg``, imported from the
    package serve wrote, as a lab's node imports the driver's) of each drone; take-off, land
    and ``cmd_vel`` out, the latter at 20 Hz from a thread (the firmware's watchdog lands a
    drone without fresh commands).
    """

    WAIT_S = 90.0  # wall seconds: generous, the machine running the suite may be loaded

    def __init__(self, rospy: Any, msgs_dir: Path, drones: list[str]) -> None:
        if str(msgs_dir) not in sys.path:
            sys.path.insert(0, str(msgs_dir))
        from ardrone_autonomy.msg import Navdata
        from geometry_msgs.msg import PoseStamped, Twist
        from std_msgs.msg import Empty

        self.rospy, self.Twist, self.Empty = rospy, Twist, Empty
        self.pose: dict[str, Any] = {}
        self.nav: dict[str, Any] = {}
        self.states_seen: dict[str, set[int]] = {d: set() for d in drones}
        self._subs = []
        self.takeoff, self.land, self.reset, self.cmd = {}, {}, {}, {}
        for d in drones:
            self._subs.append(
                rospy.Subscriber(
                    f"/vrpn_client_node/{d}/pose", PoseStamped, self._on_pose(d), queue_size=1
                )
            )
            self._subs.append(
                rospy.Subscriber(f"/{d}/ardrone/navdata", Navdata, self._on_nav(d), queue_size=1)
            )
            self.takeoff[d] = rospy.Publisher(f"/{d}/ardrone/takeoff", Empty, queue_size=1)
            self.land[d] = rospy.Publisher(f"/{d}/ardrone/land", Empty, queue_size=1)
            self.reset[d] = rospy.Publisher(f"/{d}/ardrone/reset", Empty, queue_size=1)
            self.cmd[d] = rospy.Publisher(f"/{d}/cmd_vel", Twist, queue_size=1)
        self.command = {d: (0.0, 0.0, 0.0, 0.0) for d in drones}
        self._stop = threading.Event()
        self._closed = False
        self._sender = threading.Thread(target=self._send_loop, daemon=True)

    def _on_pose(self, d: str) -> Callable[[Any], None]:
        def cb(msg: Any) -> None:
            self.pose[d] = msg

        return cb

    def _on_nav(self, d: str) -> Callable[[Any], None]:
        def cb(msg: Any) -> None:
            self.nav[d] = msg
            self.states_seen[d].add(msg.state)

        return cb

    def wait(self, what: str, cond: Callable[[], bool], timeout: float = WAIT_S) -> None:
        """Poll ``cond`` until true; fail naming ``what`` and the navdata states."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; navdata {self.states()}")

    def states(self) -> dict[str, tuple[int, int]]:
        return {d: (n.state, n.altd) for d, n in self.nav.items()}

    def connect(self) -> None:
        """Wait for every connection and a first pose and navdata of each drone."""
        pubs = [*self.takeoff.values(), *self.land.values(), *self.reset.values()]
        pubs += self.cmd.values()
        self.wait("connections", lambda: all(p.get_num_connections() > 0 for p in pubs))
        n = len(self.cmd)
        self.wait("first poses and navdata", lambda: len(self.pose) == len(self.nav) == n)
        self._sender.start()

    def _send_loop(self) -> None:
        while not self._stop.is_set():
            for d, (lx, ly, lz, az) in list(self.command.items()):
                msg = self.Twist()
                msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.z = lx, ly, lz, az
                self.cmd[d].publish(msg)
            time.sleep(0.05)

    def stop_commands(self) -> None:
        """No more cmd_vel (the sender thread ends); poses, navdata and requests go on."""
        self._stop.set()
        if self._sender.is_alive():
            self._sender.join(timeout=5)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.stop_commands()
        for s in self._subs:
            s.unregister()
        for p in [*self.takeoff.values(), *self.land.values(), *self.reset.values()]:
            p.unregister()
        for p in self.cmd.values():
            p.unregister()


@pytest.fixture
def plain_controller(rospy_node: Any) -> Iterator[Callable[[Path, list[str]], PlainController]]:
    """Factory ``plain_controller(msgs_dir, drones)``; every controller closed after the test."""
    made: list[PlainController] = []

    def make(msgs_dir: Path, drones: list[str]) -> PlainController:
        c = PlainController(rospy_node, msgs_dir, drones)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()
