"""Where a sweep's runs execute: a local pool of ``testbed`` processes, or a Ray cluster.

Each run is the real command line, ``python -m testbed <command> <scenario> --out <run dir>``,
in its own process, so a sweep computes exactly what a user running the commands by hand
would. A run whose folder already holds a completed ``summary.json`` for the same input is
skipped. On SIGINT or SIGTERM the running children are sent SIGTERM (they end their runs as
interrupted) and nothing completed is lost.

The Ray backend needs the optional extra (``pip install .[ray]``). Without an address it starts
a local Ray instance that listens on loopback only; with one it joins that cluster, whose nodes
must have the project installed and see the sweep's folder (a shared file system); the
summaries come back to the driver as task results either way.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from scenarios import InputError
from testbed.sweep import INPUT_FILE, RunTask

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
#: Seconds a child gets to end its run after SIGTERM before it is killed.
TERMINATE_GRACE_S = 20.0
LOG_FILE = "sweep_run.log"


@dataclass(frozen=True)
class RunResult:
    """How one run ended.

    Attributes:
        run_id: the run folder's name.
        returncode: the command's exit status; None when the run was skipped.
        summary: its ``summary.json`` ({} when the command left none).
        skipped: True when an earlier sweep had completed it.
        log_tail: the last line of its log (for runs that left no summary).
    """

    run_id: str
    returncode: int | None
    summary: dict[str, Any]
    skipped: bool = False
    log_tail: str = ""


@dataclass
class Children:
    """The running child processes of this sweep process, so an interruption can stop them."""

    stopping: threading.Event = field(default_factory=threading.Event)
    _procs: set[subprocess.Popen[bytes]] = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, proc: subprocess.Popen[bytes]) -> None:
        with self._lock:
            self._procs.add(proc)

    def discard(self, proc: subprocess.Popen[bytes]) -> None:
        with self._lock:
            self._procs.discard(proc)

    def stop(self) -> None:
        """No new runs; SIGTERM to every running one."""
        self.stopping.set()
        with self._lock:
            procs = list(self._procs)
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)


def read_summary(run_dir: Path) -> dict[str, Any]:
    try:
        data = json.loads((run_dir / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def completed_summary(task: RunTask) -> dict[str, Any] | None:
    """The summary of an earlier completed run of exactly this task, else None."""
    run_dir = Path(task.run_dir)
    try:
        same_input = (run_dir / INPUT_FILE).read_text() == task.scenario_toml
    except OSError:
        return None
    summary = read_summary(run_dir)
    return summary if same_input and summary.get("status") == "completed" else None


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][-300:] if lines else ""


def execute(task: RunTask, children: Children | None = None) -> RunResult:
    """Run one task as a real ``testbed`` process (or skip it when already completed)."""
    done = completed_summary(task)
    if done is not None:
        return RunResult(task.run_id, None, done, skipped=True)
    children = children if children is not None else Children()
    if children.stopping.is_set():
        return RunResult(task.run_id, None, {}, log_tail="not started: sweep stopping")
    run_dir = Path(task.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").unlink(missing_ok=True)
    (run_dir / INPUT_FILE).write_text(task.scenario_toml)
    cmd = [sys.executable, "-m", "testbed", *task.argv]
    log.info("run %s: %s", task.run_id, " ".join(cmd))
    with open(run_dir / LOG_FILE, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=run_dir)
        children.add(proc)
        try:
            code = proc.wait()
        except BaseException:
            # Interrupted (SIGTERM, SIGINT, a Ray cancel): let the run end itself as interrupted.
            _terminate(proc)
            raise
        finally:
            children.discard(proc)
    return RunResult(
        task.run_id, code, read_summary(run_dir), log_tail=_last_line(run_dir / LOG_FILE)
    )


def _terminate(proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(TERMINATE_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


OnResult = Callable[[RunResult], None]


def run_local(tasks: Sequence[RunTask], workers: int, on_result: OnResult) -> None:
    """Run ``tasks`` with at most ``workers`` ``testbed`` processes at a time on this machine."""
    children = Children()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep")
    pending: set[Future[RunResult]] = {pool.submit(execute, t, children) for t in tasks}
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                on_result(fut.result())
    except BaseException:
        children.stop()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def import_ray(local: bool) -> ModuleType:
    """Import ray, or refuse in one line; a local instance is kept on loopback."""
    if local and "ray" not in sys.modules:
        # Read by ray at import: off, a local instance binds 127.0.0.1 instead of the host's IP.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise InputError(
            "--backend ray: the ray package is not installed; expected `pip install .[ray]`"
        ) from None
    return ray


@contextlib.contextmanager
def ray_session(address: str | None, workers: int) -> Iterator[ModuleType]:
    """Connect to the cluster at ``address``, or start a local instance with ``workers`` CPUs.

    An already initialised Ray (a test's, a notebook's) is reused and left running.
    """
    ray = import_ray(local=address is None)
    if ray.is_initialized():
        yield ray
        return
    if address:
        try:
            ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise InputError(
                f"--address {address}: cannot connect to a Ray cluster ({exc})"
            ) from None
    else:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def _ray_execute(task: RunTask) -> RunResult:
    return execute(task)


def run_ray(
    tasks: Sequence[RunTask], workers: int, address: str | None, on_result: OnResult
) -> None:
    """Run ``tasks`` as Ray tasks (one CPU each), at most ``workers`` in flight."""
    with ray_session(address, workers) as ray:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
        queue = list(tasks)
        in_flight: list[Any] = []
        try:
            while queue or in_flight:
                while queue and len(in_flight) < workers:
                    in_flight.append(remote.remote(queue.pop(0)))
                done, in_flight = ray.wait(in_flight, num_returns=1)
                for ref in done:
                    on_result(ray.get(ref))
        except BaseException:
            for ref in in_flight:
                # Not forced: the task sees KeyboardInterrupt and ends its child cleanly.
                ray.cancel(ref)
            with contextlib.suppress(Exception):
                ray.wait(in_flight, num_returns=len(in_flight), timeout=TERMINATE_GRACE_S)
            raise


def run_tasks(
    tasks: Sequence[RunTask],
    backend: str,
    workers: int,
    on_result: OnResult,
    address: str | None = None,
) -> None:
    """Run ``tasks`` on ``backend`` (``local`` or ``ray``); ``on_result`` sees each as it ends."""
    if backend not in BACKENDS:
        raise InputError(f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise InputError(f"--workers: expected at least 1, got {workers}")
    if backend == "local":
        if address:
            raise InputError("--address: only with --backend ray")
        run_local(tasks, workers, on_result)
    else:
        run_ray(tasks, workers, address, on_result)
