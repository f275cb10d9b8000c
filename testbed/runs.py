"""Run folders: one per command run, with ``summary.json`` saying how the run ended.

Usage::

    with open_run(args.out, "learn", scenario) as run:
        run.summary["episodes"] = 300
        run.path / "policy.npz"

On leaving the block the summary is written with ``status`` completed, interrupted (SIGINT,
SIGTERM) or failed (an exception, or :meth:`RunFolder.fail`) and its ``reason``; the
exception, if any, propagates to the caller after the summary is safely on disk.
"""

from __future__ import annotations

import contextlib
import datetime as dt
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
from typing import Any

import numpy as np

from scenarios import Scenario, to_toml

log = logging.getLogger(__name__)


class Interrupted(BaseException):
    """Raised in the main thread on SIGTERM so that ``finally`` blocks run (bags close)."""


def _raise_interrupted(signum: int, _frame: FrameType | None) -> None:
    raise Interrupted(f"signal {signal.Signals(signum).name}")


def install_signal_handlers() -> None:
    """Turn SIGTERM into :class:`Interrupted`; SIGINT already raises KeyboardInterrupt."""
    signal.signal(signal.SIGTERM, _raise_interrupted)


def default_out(command: str, label: str = "") -> Path:
    """``runs/<command>/<UTC timestamp>[-label]`` under the current directory."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / command / (f"{stamp}-{label}" if label else stamp)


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


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically (a reader never sees half a file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(data), indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)


@dataclass
class RunFolder:
    """A run's folder and its summary (a plain dict, written as ``summary.json``)."""

    path: Path
    command: str
    summary: dict[str, Any] = field(default_factory=dict)
    _failure: str | None = None

    def fail(self, reason: str) -> None:
        """End the run as failed with ``reason`` (a crash, a dead agent) without an exception."""
        self._failure = reason

    @property
    def failed(self) -> bool:
        return self._failure is not None

    def file(self, name: str) -> Path:
        """A path inside the run folder."""
        return self.path / name

    def save_summary(self) -> None:
        """Write the summary now (also done on exit); useful as a checkpoint in long runs."""
        write_json(self.path / "summary.json", self.summary)


@contextlib.contextmanager
def open_run(
    out: Path | str | None,
    command: str,
    scenario: Scenario | None = None,
    argv: list[str] | None = None,
) -> Iterator[RunFolder]:
    """Create the run folder, write the resolved scenario, and always write the summary."""
    path = Path(out) if out is not None else default_out(command, scenario.name if scenario else "")
    path.mkdir(parents=True, exist_ok=True)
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
        (path / "scenario.toml").write_text(to_toml(scenario))
    t0 = time.perf_counter()
    try:
        yield run
    except (KeyboardInterrupt, Interrupted) as exc:
        run.summary.update(status="interrupted", reason=str(exc) or "SIGINT")
        raise
    except BaseException as exc:
        run.summary.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
        raise
    else:
        if run._failure is not None:
            run.summary.update(status="failed", reason=run._failure)
        else:
            run.summary.update(status="completed")
    finally:
        run.summary["wall_s"] = run.summary.get("wall_s", time.perf_counter() - t0)
        run.save_summary()
        log.info("run folder: %s (%s)", path, run.summary["status"])
