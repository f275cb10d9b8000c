"""Where a sweep's runs execute: a local pool of ``testbed`` processes, or a Ray cluster.

Each run is the real command line, ``testbed <command> <scenario> --out <run dir>``, in its
own process (forked from a server that imported the testbed once, so a short run does not pay
for an interpreter start), so a sweep computes exactly what a user running the commands by hand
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
import multiprocessing
import multiprocessing.context
import multiprocessing.process
import os
import shutil
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from scenarios import InputError
from testbed.sweep.spec import INPUT_FILE, RunTask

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
    _procs: set[multiprocessing.process.BaseProcess] = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, proc: multiprocessing.process.BaseProcess) -> None:
        """Track a running process."""
        with self._lock:
            self._procs.add(proc)

    def discard(self, proc: multiprocessing.process.BaseProcess) -> None:
        """Stop tracking a process."""
        with self._lock:
            self._procs.discard(proc)

    def stop(self) -> None:
        """No new runs; SIGTERM to every running one."""
        self.stopping.set()
        with self._lock:
            procs = list(self._procs)
        for proc in procs:
            if proc.pid is not None and proc.exitcode is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(proc.pid, signal.SIGTERM)


def read_summary(run_dir: Path) -> dict[str, Any]:
    """The run folder's ``summary.json`` ({} when missing or unreadable)."""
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


@dataclass(frozen=True)
class Launcher:
    """What a run's process runs: the command line's entry point, and what to import first.

    Attributes:
        entry: ``main(argv) -> exit status`` of the command line (``testbed.cli.main``); the
            caller hands it in, so the backends never import the command line they serve.
        preload: modules the fork server imports once, so that no run pays for them.
    """

    entry: Callable[[list[str]], int]
    preload: tuple[str, ...] = ()


def _forkserver(launcher: Launcher) -> multiprocessing.context.ForkServerContext:
    """Runs fork from a server that imported the testbed once (no interpreter start per run)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(launcher.preload))
    return ctx


def _noop() -> None:
    pass


def warm_up(launcher: Launcher) -> None:
    """Start the fork server now (it imports the testbed once), outside any timing."""
    proc = _forkserver(launcher).Process(target=_noop)
    proc.start()
    proc.join()


def _run_cli(
    entry: Callable[[list[str]], int], argv: tuple[str, ...], run_dir: str, log_path: str
) -> None:
    """In the run's own process: ``testbed <argv>`` exactly as the console script runs it."""
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.chdir(run_dir)
    sys.argv = ["testbed", *argv]
    try:
        code = entry(list(argv))
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    sys.exit(code)


def execute(task: RunTask, launcher: Launcher, children: Children | None = None) -> RunResult:
    """Run one task in its own process (or skip it when already completed).

    The process is forked from a server that has imported the testbed, then runs the
    ``testbed`` command line's ``main`` with the task's arguments in the run folder, output
    to ``sweep_run.log``: what ``python -m testbed ...`` does, without the interpreter start.
    """
    done = completed_summary(task)
    if done is not None:
        return RunResult(task.run_id, None, done, skipped=True)
    children = children if children is not None else Children()
    if children.stopping.is_set():
        return RunResult(task.run_id, None, {}, log_tail="not started: sweep stopping")
    run_dir = Path(task.run_dir)
    # A run not completed (failed, interrupted, or a different input) starts again in an
    # empty folder: nothing of the earlier attempt (its bag, its policy) mixes into the new.
    with contextlib.suppress(FileNotFoundError):
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / INPUT_FILE).write_text(task.scenario_toml)
    log.info("run %s: testbed %s", task.run_id, " ".join(task.argv))
    proc = _forkserver(launcher).Process(
        target=_run_cli,
        args=(launcher.entry, task.argv, str(run_dir), str(run_dir / LOG_FILE)),
        name=f"sweep-{task.run_id}",
    )
    proc.start()
    children.add(proc)
    try:
        proc.join()
    except BaseException:
        # Interrupted (SIGTERM, SIGINT, a Ray cancel): let the run end itself as interrupted.
        _terminate(proc)
        raise
    finally:
        children.discard(proc)
    return RunResult(
        task.run_id, proc.exitcode, read_summary(run_dir), log_tail=_last_line(run_dir / LOG_FILE)
    )


def _terminate(proc: multiprocessing.process.BaseProcess) -> None:
    if proc.pid is not None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
    proc.join(TERMINATE_GRACE_S)
    if proc.exitcode is None:
        proc.kill()
        proc.join()


OnResult = Callable[[RunResult], None]


def run_local(
    tasks: Sequence[RunTask], workers: int, on_result: OnResult, launcher: Launcher
) -> None:
    """Run ``tasks`` with at most ``workers`` ``testbed`` processes at a time on this machine."""
    children = Children()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep")
    pending: set[Future[RunResult]] = {pool.submit(execute, t, launcher, children) for t in tasks}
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


LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``HOST:PORT`` address; None for ``auto`` or ``ray://`` forms."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return None
    return host, int(port)


def _reachable(address: str, timeout_s: float = 3.0) -> None:
    """Refuse at once an address where nothing listens (ray.init would wait for minutes)."""
    hp = _host_port(address)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=timeout_s):
            pass
    except OSError as exc:
        raise InputError(
            f"--address {address}: cannot connect to a Ray cluster ({exc.strerror or exc}); "
            "expected the HOST:PORT of a running Ray head (ray start --head)"
        ) from None


def import_ray(local: bool) -> ModuleType:
    """Import ray, or refuse in one line; a local (or loopback) instance is kept on loopback."""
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
    hp = _host_port(address) if address else None
    if address:
        _reachable(address)
    ray = import_ray(local=address is None or (hp is not None and hp[0] in LOOPBACK_HOSTS))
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


def _ray_execute(task: RunTask, launcher: Launcher) -> RunResult:
    return execute(task, launcher)


def run_ray(
    tasks: Sequence[RunTask],
    workers: int,
    address: str | None,
    on_result: OnResult,
    launcher: Launcher,
) -> None:
    """Run ``tasks`` as Ray tasks (one CPU each), at most ``workers`` in flight."""
    with ray_session(address, workers) as ray:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
        queue = list(tasks)
        in_flight: list[Any] = []
        try:
            while queue or in_flight:
                while queue and len(in_flight) < workers:
                    in_flight.append(remote.remote(queue.pop(0), launcher))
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
    launcher: Launcher,
    address: str | None = None,
) -> None:
    """Run ``tasks`` on ``backend`` (``local`` or ``ray``); ``on_result`` sees each as it ends."""
    check_backend(backend, workers, address)
    if backend == "local":
        run_local(tasks, workers, on_result, launcher)
    else:
        run_ray(tasks, workers, address, on_result, launcher)


def check_backend(backend: str, workers: int, address: str | None) -> None:
    """Refuse a bad backend, worker count or address in one line."""
    if backend not in BACKENDS:
        raise InputError(f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise InputError(f"--workers: expected at least 1, got {workers}")
    if backend == "local" and address:
        raise InputError("--address: only with --backend ray")
