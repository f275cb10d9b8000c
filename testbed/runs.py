"""Run folders: one per command run, with ``summary.json`` saying how the run ended.

Usage::

    with open_run(args.out, "learn", scenario) as run:
        run.summary["episodes"] = 300
        run.write_text("notes.txt", "...")          # written to a temporary name, moved in
        run.path / "policy.npz"

:func:`open_run` checks the folder before any work and refuses, in one line
(:class:`scenarios.InputError`), a path that is a file, lies under a file, cannot be written,
is locked by a run in progress, or already holds another run's ``summary.json`` (a finished
run's folder is never changed by another run; only a command that documents resuming, such
as ``testbed sweep``, passes ``resume=True`` to reopen a folder of its own command). While
the run lasts the folder is locked (``fcntl.flock`` on ``.lock`` in it, as a second
``rosbag record`` onto one file would be refused), so a second run on the same ``--out``
refuses. A ``running`` summary is on disk from the start (a run killed hard leaves it); on
leaving the block the summary is written with ``status`` completed, interrupted (SIGINT,
SIGTERM) or failed (an exception, or :meth:`RunFolder.fail`) and its ``reason``; the
exception, if any, propagates to the caller after the summary is safely on disk. A full disk
ends a run as failed with reason ``disk full``.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import json
import logging
import os
import platform
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

import numpy as np

from scenarios import InputError, Scenario, to_toml

log = logging.getLogger(__name__)

SUMMARY = "summary.json"
LOCK = ".lock"
DISK_FULL = "disk full"


class Interrupted(BaseException):
    """Raised in the main thread on SIGTERM so that ``finally`` blocks run (bags close)."""


def _raise_interrupted(signum: int, _frame: FrameType | None) -> None:
    raise Interrupted(f"signal {signal.Signals(signum).name}")


def install_signal_handlers() -> None:
    """Turn SIGTERM into :class:`Interrupted`; SIGINT already raises KeyboardInterrupt."""
    signal.signal(signal.SIGTERM, _raise_interrupted)


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is the file system running out of room (ENOSPC, EDQUOT)."""
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


def default_out(command: str, label: str = "") -> Path:
    """A new folder ``runs/<command>/<UTC timestamp>[-label]`` under the current directory.

    ``-2``, ``-3``, ... is appended when a run started in the same second has the folder.
    """
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / command / (f"{stamp}-{label}" if label else stamp)
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


def to_jsonable(value: Any) -> Any:
    """numpy scalars and arrays, paths and tuples to plain JSON values."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``, moved onto ``path`` when the block ends normally.

    A reader never sees half a file, and a write that fails (a full disk) leaves the old
    file, or none, and no temporary file behind.

    Args:
        path: the file's final path.

    Yields:
        The temporary path to write: ``.<stem>.tmp<suffix>`` in the same folder (the move is
        a rename within one file system; the suffix kept for writers that go by it, such as
        matplotlib's ``savefig`` and numpy's ``savez``).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically (a reader never sees half a file)."""
    write_text_atomic(path, json.dumps(to_jsonable(data), indent=2, sort_keys=False) + "\n")


def check_output_file(path: Path, flag: str) -> None:
    """Refuse, before any work, an output file that could not be written at the end.

    Creates the missing parent folders and a probe file beside ``path`` (removed again).

    Args:
        path: the file a command will write when it is done (``tune --apply``,
            ``bench --json``).
        flag: the flag that named it, for the message.

    Raises:
        InputError: ``path`` is a folder, lies under a file, or its folder is not writable.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{flag} {path}: is a folder; expected a file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.with_name(f".{path.name}.probe")
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise InputError(f"{flag} {path}: cannot be written ({_why(exc)})") from None


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _lock(path: Path, out_flag: str) -> IO[bytes]:
    """Create the folder and take its lock; refuse in one line if either is impossible."""
    if path.exists() and not path.is_dir():
        raise InputError(f"{out_flag} {path}: is a file; expected a run folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fh = open(path / LOCK, "a+b")  # noqa: SIM115 (held open for the run)
    except OSError as exc:
        raise InputError(f"{out_flag} {path}: cannot be created or written ({_why(exc)})") from None
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read(32).decode(errors="replace").strip()
        fh.close()
        raise InputError(
            f"{out_flag} {path}: in use by another run (locked by process {holder or '?'}); "
            "expected a folder no run is writing"
        ) from None
    # Which process holds it, for the message above (the lock, not the text, is the guard).
    with contextlib.suppress(OSError):
        fh.truncate(0)
        fh.write(f"{os.getpid()}\n".encode())
        fh.flush()
    return fh


def _earlier_run(path: Path) -> dict[str, Any] | None:
    """The summary already in ``path`` ({} when unreadable), or None when there is none."""
    summary = path / SUMMARY
    if not summary.exists():
        return None
    try:
        data = json.loads(summary.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


@dataclass
class RunFolder:
    """A run's folder and its summary (a plain dict, written as ``summary.json``).

    Attributes:
        path: the folder.
        command: the command that runs in it (``learn``, ``trial``, ...).
        summary: what ``summary.json`` will hold.
    """

    path: Path
    command: str
    summary: dict[str, Any] = field(default_factory=dict)
    _failure: str | None = None

    def fail(self, reason: str) -> None:
        """End the run as failed with ``reason`` (a crash, a dead agent) without an exception."""
        self._failure = reason

    @property
    def failed(self) -> bool:
        """Whether :meth:`fail` was called."""
        return self._failure is not None

    @property
    def failure(self) -> str | None:
        """The reason given to :meth:`fail`, if any."""
        return self._failure

    def file(self, name: str) -> Path:
        """A path inside the run folder."""
        return self.path / name

    def write_text(self, name: str, text: str) -> Path:
        """Write ``text`` to ``name`` in the folder through a temporary file; returns the path."""
        target = self.file(name)
        write_text_atomic(target, text)
        return target

    def save_summary(self) -> None:
        """Write the summary now (also done on exit); useful as a checkpoint in long runs."""
        write_json(self.path / SUMMARY, self.summary)


def _ended(run: RunFolder, exc: BaseException | None) -> None:
    """Set the summary's status and reason for how the block ended."""
    if isinstance(exc, KeyboardInterrupt | Interrupted):
        run.summary.update(status="interrupted", reason=str(exc) or "SIGINT")
    elif exc is not None and is_disk_full(exc):
        run.summary.update(status="failed", reason=DISK_FULL, disk_full=str(exc))
    elif exc is not None:
        run.summary.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
    elif run.failure is not None:
        run.summary.update(status="failed", reason=run.failure)
    else:
        run.summary.update(status="completed")


@contextlib.contextmanager
def open_run(
    out: Path | str | None,
    command: str,
    scenario: Scenario | None = None,
    argv: list[str] | None = None,
    *,
    resume: bool = False,
    out_flag: str = "--out",
) -> Iterator[RunFolder]:
    """Open a run folder for one command.

    Check and lock the run folder, write the resolved scenario and a ``running`` summary,
    and always write the final summary (see the module doc).

    Args:
        out: the folder (None: :func:`default_out`).
        command: the command's name, recorded as ``summary.command``.
        scenario: written as ``scenario.toml`` when given.
        argv: the command line recorded (default ``sys.argv[1:]``).
        resume: reopen a folder holding a summary of the same ``command`` (a command that
            documents resuming); otherwise any earlier summary refuses the folder.
        out_flag: how the folder was given, for messages.

    Raises:
        InputError: before any work, for a folder that cannot be this run's (see above).
    """
    path = Path(out) if out is not None else default_out(command, scenario.name if scenario else "")
    lock = _lock(path, out_flag)
    try:
        earlier = _earlier_run(path)
        if earlier is not None and not (resume and earlier.get("command") == command):
            what = earlier.get("command") or "another"
            status = earlier.get("status") or "unknown status"
            raise InputError(
                f"{out_flag} {path}: holds a {what} run ({status}); a run folder is never "
                "reused, expected a new or empty folder"
            )
        run = RunFolder(path=path, command=command)
        run.summary.update(
            command=command,
            status="running",
            reason=None,
            started_utc=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            argv=argv if argv is not None else sys.argv[1:],
            python=platform.python_version(),
        )
        if scenario is not None:
            run.summary["scenario"] = scenario.name
            run.write_text("scenario.toml", to_toml(scenario))
        run.save_summary()
        t0 = time.perf_counter()
        ending: BaseException | None = None
        try:
            yield run
        except BaseException as exc:
            ending = exc
            raise
        finally:
            _ended(run, ending)
            run.summary["wall_s"] = run.summary.get("wall_s", time.perf_counter() - t0)
            try:
                run.save_summary()
            except OSError as exc:  # the run's own exception, if any, is the story
                log.error("run folder %s: summary not written: %s", path, exc)
                if ending is None:
                    raise
            log.info("run folder: %s (%s)", path, run.summary["status"])
    finally:
        lock.close()  # closing the file releases the lock
