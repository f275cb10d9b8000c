"""Soak (bounded to about a minute): short trials with faults in a row, in every bag format and
writer, each cut by SIGINT or SIGTERM at a random moment or left to finish; no run folder may
disagree with itself (summary, exit status, bag, policies)."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from learner.train import load_policy
from mocap.bags import open_bag
from testbed.cli import main
from testbed.runs import Interrupted, install_signal_handlers

BUDGET_S = 50.0  # trials start while this much time has not passed
# 6 trials: each (format, writer) combination at least once, each signal (and none) twice.
MAX_TRIALS = 6
EXIT = {"completed": 0, "failed": 1, "interrupted": 130}


def _scenario(folder: Path, fmt: str, writer: str) -> Path:
    path = folder / f"soak_{fmt}_{writer}.toml"
    path.write_text(
        'extends = "lab_2drone_faults"\nname = "soak"\n'
        "[trial]\ntrain_episodes = 40\nmax_steps = 2\n"
        f'[recording]\nbag_format = "{fmt}"\nwriter = "{writer}"\n'
    )
    return path


def _check_folder(out: Path, code: int | None, planned: int) -> dict[str, Any]:
    """The folder agrees with itself and with the exit status."""
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] in EXIT, s["status"]  # never left 'running'
    assert code is None or EXIT[s["status"]] == code, (s["status"], s["reason"], code)
    assert not [p.name for p in out.rglob("*") if ".tmp" in p.name]
    episodes = s.get("episodes", [])
    if "episodes_flown" in s:
        assert s["episodes_flown"] == len(episodes)
    if s.get("goal_reached"):
        assert s["status"] == "completed" and len(episodes) == planned
        assert all(e["goal_reached"] for e in episodes)
    if s.get("bag"):
        steps = sum(e["steps"] for e in episodes)
        with open_bag(out / s["bag"]) as bag:
            decisions = bag.topics.get("/testbed/decision")
            recorded = decisions.count if decisions is not None else 0
        # A signal between a step's recording and its summary entry leaves one more.
        assert steps <= recorded <= steps + 1, (steps, recorded)
    if (out / "policy_after_trial.npz").is_file():
        done = load_policy(out / "policy.npz").meta["episodes_done"]
        after = load_policy(out / "policy_after_trial.npz").meta["episodes_done"]
        assert after == done + len(episodes)
    return s


def _signal_later(out: Path, sig: int | None, delay_s: float, stop: threading.Event) -> None:
    """Raise ``sig`` in this process ``delay_s`` after the run folder's summary appeared
    (not during the imports before it: an import cut in half stays broken in-process)."""
    if sig is None:
        return
    while not (out / "summary.json").exists():
        if stop.wait(0.02):
            return
    if not stop.wait(delay_s):
        signal.raise_signal(sig)


@pytest.mark.timeout(400)
def test_soak_trials_with_faults_and_signals(tmp_path: Path) -> None:
    install_signal_handlers()  # SIGTERM from the first timer on, not only once main set it
    rng = np.random.default_rng(15)
    combos = [("mcap", "process"), ("ros1", "inline"), ("sqlite3", "process"), ("ros1", "process")]
    scenarios = {c: _scenario(tmp_path, *c) for c in combos}
    started = time.monotonic()
    seen: dict[str, int] = {}
    k = 0
    while k < MAX_TRIALS and time.monotonic() - started < BUDGET_S:
        combo = combos[k % len(combos)]
        sig = (signal.SIGINT, signal.SIGTERM, None)[k % 3]
        delay = float(rng.uniform(0.2, 6.0))
        out = tmp_path / f"run{k}"
        argv = ["trial", str(scenarios[combo]), "--episodes", "1", "--seed", str(k)]
        stop = threading.Event()
        sender = threading.Thread(target=_signal_later, args=(out, sig, delay, stop))
        sender.start()
        try:
            code = main([*argv, "--quiet", "--out", str(out)])
        except (KeyboardInterrupt, Interrupted):  # the signal came after the run had ended
            code = -1
        finally:
            stop.set()
            sender.join()
        k += 1
        # code None: the signal landed just after main returned, and took its exit status.
        s = _check_folder(out, None if code == -1 else code, planned=1)
        seen[s["status"]] = seen.get(s["status"], 0) + 1
    print(f"soak: {k} trials, {seen}")
    assert k >= 3, f"only {k} trials in the budget"
    assert seen.get("interrupted", 0) >= 1, seen
