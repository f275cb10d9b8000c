"""A private ROS 1 master: ``roscore -p PORT`` on a free port, in its own ROS home.

Tests (and ``testbed serve --start-master``) use it so that no run touches a lab's master::

    with RosMaster.start(tmp_path) as master:       # roscore answering on master.uri
        env = master.env()                           # os.environ + ROS_MASTER_URI, ROS_HOME, ...
        subprocess.run(["rostopic", "list"], env=env)

The master is a real ``roscore`` (rosmaster, rosout, the parameter server). It runs in its
own process group, so :meth:`RosMaster.stop` ends it and its children (rosout) together.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import socket
import subprocess
import time
import xmlrpc.client
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from testbed.ros.environment import RosMissingError

log = logging.getLogger(__name__)

START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
CALLER_ID = "/testbed_master_probe"


class MasterError(RuntimeError):
    """roscore did not start (its log's last lines are in the message)."""


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def master_answers(uri: str, timeout_s: float = 1.0) -> bool:
    """Whether a ROS master answers ``getPid`` at ``uri`` within ``timeout_s``."""
    old = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        reply: Any = xmlrpc.client.ServerProxy(uri).getPid(CALLER_ID)
        return bool(reply[0] == 1)
    except (OSError, xmlrpc.client.Error):
        return False
    finally:
        socket.setdefaulttimeout(old)


def wait_for_master(uri: str, timeout_s: float) -> bool:
    """Poll :func:`master_answers` until it does or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if master_answers(uri, timeout_s=0.5):
            return True
        time.sleep(0.1)
    return False


@dataclass
class RosMaster:
    """A running ``roscore`` on ``port`` with its ROS home in ``home``.

    Attributes:
        port: the master's TCP port on 127.0.0.1.
        home: its ROS_HOME (logs under ``home/log``).
        process: the ``roscore`` process (leader of its own process group).
    """

    port: int
    home: Path
    process: subprocess.Popen[bytes]

    @property
    def uri(self) -> str:
        """``http://127.0.0.1:PORT/``, the ROS_MASTER_URI of this master."""
        return f"http://127.0.0.1:{self.port}/"

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """``base`` (default ``os.environ``) with this master's ROS variables set."""
        env = dict(os.environ if base is None else base)
        env.update(
            ROS_MASTER_URI=self.uri,
            ROS_HOME=str(self.home),
            ROS_LOG_DIR=str(self.home / "log"),
            ROS_IP="127.0.0.1",
        )
        env.pop("ROS_HOSTNAME", None)
        return env

    @classmethod
    def start(cls, folder: Path, port: int | None = None) -> RosMaster:
        """Start ``roscore -p PORT`` with its ROS home in ``folder`` and wait until it answers.

        Raises:
            RosMissingError: no ``roscore`` on PATH (``make ros`` installs it).
            MasterError: it exited or did not answer within :data:`START_TIMEOUT_S`.
        """
        exe = shutil.which("roscore")
        if exe is None:
            raise RosMissingError("roscore: not on PATH; install ROS 1 with `make ros`")
        folder = Path(folder)
        (folder / "log").mkdir(parents=True, exist_ok=True)
        for attempt in range(3):  # a free port can be taken between the probe and the bind
            p = free_port() if port is None else port
            master = cls(p, folder, _spawn(exe, p, folder))
            if master._wait_started():
                log.info("roscore on %s (pid %d)", master.uri, master.process.pid)
                return master
            tail = master._log_tail()
            master.stop()
            if port is not None or attempt == 2:
                raise MasterError(f"roscore -p {p} did not answer on {master.uri}: {tail}")
        raise AssertionError("unreachable")

    def _wait_started(self) -> bool:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                return False
            if master_answers(self.uri, timeout_s=0.5):
                return True
            time.sleep(0.1)
        return False

    def _log_tail(self) -> str:
        path = self.home / "roscore.out"
        try:
            lines = path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return "(no output)"
        return " | ".join(lines[-3:]) or "(no output)"

    def stop(self) -> None:
        """SIGINT the master's process group (as Ctrl-C does), SIGKILL what is left (idempotent)."""
        proc = self.process
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                log.warning("roscore (pid %d) ignored SIGINT; killing it", proc.pid)
        # Children (rosout) may outlive the leader: the group goes in any case.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=STOP_TIMEOUT_S)

    def __enter__(self) -> RosMaster:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def _spawn(exe: str, port: int, home: Path) -> subprocess.Popen[bytes]:
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}/",
        ROS_HOME=str(home),
        ROS_LOG_DIR=str(home / "log"),
        ROS_IP="127.0.0.1",
    )
    env.pop("ROS_HOSTNAME", None)
    out = (home / "roscore.out").open("wb")
    try:
        return subprocess.Popen(
            [exe, "-p", str(port)],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stop() ends rosout too
        )
    finally:
        out.close()
