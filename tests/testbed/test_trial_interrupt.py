"""``testbed trial`` stopped by a signal, in a real subprocess: the drones land, the bag
closes readable, the summary says interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mocap.bags.bagfile import open_bag
from mocap.bags.messages import DECISION_TOPIC, SCENARIO_TOPIC
from scenarios import load_scenario
from testbed.trial.run import prepare_team

EXIT_INTERRUPTED = 130


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("policy")
    prepare_team(load_scenario("lab_2drone"), None, out)
    return out / "policy.npz"


def _wait_for_a_step(summary: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> dict:
    """Poll the summary the trial checkpoints after every step until one step is flown."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            raise AssertionError(f"trial ended early: {proc.communicate()}")
        if summary.is_file():
            try:
                s = json.loads(summary.read_text())
            except json.JSONDecodeError:
                s = {}
            if s.get("episodes") and s["episodes"][-1]["steps"] >= 1:
                return s
        time.sleep(0.2)
    raise AssertionError("no step flown in time")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_lands_the_drones_and_leaves_a_readable_bag(policy, tmp_path, sig) -> None:
    out = tmp_path / "run"
    # Many episodes: the trial is still flying when the signal comes.
    cmd = [sys.executable, "-m", "testbed", "trial", "lab_2drone", "--policy", str(policy),
           "--episodes", "20", "--out", str(out), "--quiet"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        running = _wait_for_a_step(out / "summary.json", proc)
        assert running["status"] == "running"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "interrupted" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted"
    assert s["reason"] == ("signal SIGTERM" if sig == signal.SIGTERM else "SIGINT")
    assert s["landed"] is True
    assert len(s["episodes"]) < 20
    with open_bag(out / s["bag"]) as reader:
        decisions = list(reader.messages([DECISION_TOPIC]))
        truth = list(reader.messages(["/ardrone2/ground_truth"]))
        # The resolved scenario is stamped at the run's t = 0 (the bag's epoch clock).
        (start,) = list(reader.messages([SCENARIO_TOPIC]))
    assert len(decisions) == sum(e["steps"] for e in s["episodes"])
    assert truth[-1].message.pose.pose.position.z < 0.1  # on the floor
    sim_end_s = (truth[-1].stamp_ns - start.stamp_ns) / 1e9
    assert sim_end_s == pytest.approx(s["sim_time_s"], abs=0.1)
