"""A learn run with agents as processes keeps what it learned however it ends.

- an agent process killed (SIGKILL, the scenario's fault injection) before the first
  checkpoint: ``policy.npz`` holds the survivor's current theta and the killed agent's theta
  as of its last report, each the theta the in-process team has after the episodes the
  summary says it is from; the summary is ``failed`` naming the agent and its signal;
- Ctrl-C at a terminal (SIGINT to the whole process group): the agents, in a session of
  their own, still answer, so the policy holds every agent's current theta;
- SIGKILL of the learn command itself: the summary stays ``running`` with the episodes of
  the last checkpoint, which ``policy.npz`` holds.

Real processes, real sockets, the real command line.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from learner.agents import Team
from learner.game import CoverageGame
from learner.train import load_policy, train
from scenarios import Scenario, load_scenario, to_toml, with_overrides

TESTBED = str(Path(sys.executable).with_name("testbed"))
#: Short episodes, so several end before the kill; a small evaluation (never reached here).
QUICK = {
    "learner.max_steps": 30,
    "learner.eval_starts": 3,
    "learner.eval_max_steps": 10,
    "agents.heartbeat_s": 0.1,
    "agents.dead_after_s": 1.5,
}


def _summary(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def _reference(s: Scenario, episodes: int) -> tuple[list[int], list[list[np.ndarray]]]:
    """The in-process team's steps per episode and its thetas after 0, 1, ... episodes."""
    game = CoverageGame(s)
    team = Team(game, s.learner.approx, s.seed)
    thetas = [[t.copy() for t in team.thetas]]

    def keep(e: int, steps: int, ok: bool) -> None:
        thetas.append([t.copy() for t in team.thetas])

    # batch=1: on_episode right after each episode (the batch does not change the starts).
    res = train(game, team, episodes, seed=s.seed, on_episode=keep, batch=1)
    return res.steps_per_episode, thetas


def test_agent_killed_before_the_first_checkpoint_keeps_every_theta(tmp_path: Path) -> None:
    base = with_overrides(load_scenario("lab_2drone"), QUICK)
    steps, ref = _reference(base, 14)
    n = 12  # killed before the first round of episode 13 (index 12), long before episode 50
    # The killed agent's last two possible reports differ, and both differ from its start.
    assert not np.array_equal(ref[n][1], ref[n - 1][1])
    assert not np.array_equal(ref[n - 1][1], ref[0][1])
    s = with_overrides(
        base, {"agents.kill_agent": "ardrone2", "agents.kill_at_step": sum(steps[:n])}
    )
    path = tmp_path / "killed.toml"
    path.write_text(to_toml(s))
    out = tmp_path / "run"
    argv = [TESTBED, "learn", str(path), "--agents", "processes", "--quiet", "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr[-3000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("testbed learn: failed: agent 'ardrone2' is dead"), done.stderr
    summary = _summary(out)
    assert summary["status"] == "failed"
    assert "agent 'ardrone2' is dead" in summary["reason"] and "SIGKILL" in summary["reason"]
    assert summary["episodes_done"] == n
    where = summary["agent_thetas"]
    assert where["ardrone1"] == {"episodes_done": n, "theta": "current"}
    assert where["ardrone2"]["theta"] == "last report"
    # Its report of episode n may not have left it before the kill: then it is that of n - 1.
    reported = where["ardrone2"]["episodes_done"]
    assert reported in (n - 1, n)
    ck = load_policy(out / "policy.npz")
    assert ck.meta["episodes_done"] == n and ck.meta["agent_thetas"] == where
    # The survivor had no update in the killed round: its theta is that after n episodes.
    assert np.array_equal(ck.thetas[0], ref[n][0])
    assert np.array_equal(ck.thetas[1], ref[reported][1])
    # The saved run resumes (its metadata says where from).
    resumed = tmp_path / "resumed"
    more = [TESTBED, "learn", str(path), "--resume", str(out / "policy.npz"), "--episodes", "1"]
    again = subprocess.run(
        [*more, "--quiet", "--out", str(resumed)], capture_output=True, text=True, timeout=300
    )
    assert again.returncode == 0, again.stderr[-3000:]
    assert _summary(resumed)["first_episode"] == n


def _start(argv: list[str]) -> subprocess.Popen[str]:
    # Its own process group, as a shell gives a command (a group signal spares pytest).
    return subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _long_learn(tmp_path: Path) -> tuple[subprocess.Popen[str], Path]:
    """A learn run with agent processes, far longer than any test waits; and its run folder."""
    path = tmp_path / "quick.toml"
    path.write_text(to_toml(with_overrides(load_scenario("lab_2drone"), QUICK)))
    out = tmp_path / "run"
    argv = [TESTBED, "learn", str(path), "--agents", "processes", "--episodes", "100000"]
    return _start([*argv, "--quiet", "--out", str(out)]), out


def _wait_for_checkpoint(proc: subprocess.Popen[str], out: Path) -> None:
    deadline = time.monotonic() + 240
    while "episodes_done" not in _summary(out):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "no checkpoint"
        time.sleep(0.1)


def test_ctrl_c_with_agent_processes_keeps_every_current_theta(tmp_path: Path) -> None:
    proc, out = _long_learn(tmp_path)
    try:
        _wait_for_checkpoint(proc, out)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C at a terminal does
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    s = _summary(out)
    assert s["status"] == "interrupted" and s["reason"] == "SIGINT"
    assert 50 <= s["episodes_done"] < 100000
    # Every agent answered: no theta had to be taken from an earlier report.
    assert "agent_thetas" not in s, s.get("agent_thetas")
    ck = load_policy(out / "policy.npz")
    assert ck.meta["episodes_done"] == s["episodes_done"] and "agent_thetas" not in ck.meta
    for name in ("ardrone1", "ardrone2"):
        assert "KeyboardInterrupt" not in (out / f"agent_{name}.log").read_text()


def test_sigkill_of_learn_leaves_a_running_summary_and_its_checkpoint(tmp_path: Path) -> None:
    proc, out = _long_learn(tmp_path)
    try:
        _wait_for_checkpoint(proc, out)
        proc.kill()  # the driver only: its agents notice the silence and exit by themselves
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    s = _summary(out)
    assert s["status"] == "running" and s["episodes_done"] % 50 == 0 and s["episodes_done"] >= 50
    assert load_policy(out / "policy.npz").meta["episodes_done"] == s["episodes_done"]
    # The agents exit once they saw the driver silent for dead_after_s.
    logs = {str((out / f"agent_{n}.log").resolve()) for n in ("ardrone1", "ardrone2")}
    assert len(_writing_to(logs)) == 2  # still running right after the kill
    deadline = time.monotonic() + 60
    while _writing_to(logs):
        assert time.monotonic() < deadline, "agent processes outlived their driver"
        time.sleep(0.2)


def _writing_to(paths: set[str]) -> list[int]:
    """The processes whose stderr is one of ``paths`` (the agents write their log there)."""
    found = []
    for fd in Path("/proc").glob("[0-9]*/fd/2"):
        try:
            if os.readlink(fd) in paths:
                found.append(int(fd.parts[2]))
        except OSError:  # gone meanwhile, or not ours
            continue
    return found
