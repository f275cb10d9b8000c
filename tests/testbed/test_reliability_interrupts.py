"""Interrupted runs keep what they learned and say how far they got; the messages a user sees
on the way: "interrupted (SIGINT)", a failed trial's reason, -v anywhere, -vv without
matplotlib's font debugging."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from learner.agents import Team
from learner.game import CoverageGame
from learner.train import load_policy, train
from scenarios import load_scenario
from testbed.cli import build_parser
from testbed.commands.trial import _report
from testbed.learning.run import engine_team
from testbed.runs import RunFolder
from testbed.trial.run import prepare_team

TESTBED = str(Path(sys.executable).with_name("testbed"))


def _summary(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def _signal_when(proc: subprocess.Popen[str], ready: Any, sig: int, timeout_s: float = 240) -> str:
    """Send ``sig`` once ``ready()`` holds; returns stderr after the process ended."""
    deadline = time.monotonic() + timeout_s
    try:
        while not ready():
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the run never got there"
            time.sleep(0.1)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return err


def _quick_trial(tmp_path: Path, train_episodes: int) -> Path:
    path = tmp_path / "quick.toml"
    path.write_text(
        f'extends = "lab_2drone"\nname = "quick"\n[trial]\ntrain_episodes = {train_episodes}\n'
        "[recording]\nenabled = false\n"
    )
    return path


def test_interrupted_learn_keeps_its_policy_and_says_how_far(tmp_path: Path) -> None:
    out = tmp_path / "learn"
    argv = [TESTBED, "learn", "lab_2drone", "--episodes", "100000", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True)
    err = _signal_when(proc, lambda: "episodes_done" in _summary(out), signal.SIGINT)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "testbed learn: interrupted (SIGINT)", err
    s = _summary(out)
    assert s["status"] == "interrupted" and s["reason"] == "SIGINT"
    assert 50 <= s["episodes_done"] < 100000
    ck = load_policy(out / "policy.npz")
    assert ck.meta["episodes_done"] == s["episodes_done"]
    # The count matches the weights exactly, wherever the signal fell (most often inside a
    # compiled batch of 50): the saved theta is the one after exactly that many episodes.
    scenario = load_scenario("lab_2drone")
    team = engine_team(Team(CoverageGame(scenario), ck.approx, scenario.seed), scenario)
    train(CoverageGame(scenario), team, s["episodes_done"], seed=scenario.seed)
    assert all(np.array_equal(a, b) for a, b in zip(ck.thetas, team.thetas, strict=True))


def test_trial_interrupted_while_training_keeps_the_policy(tmp_path: Path) -> None:
    """The trial's training before the flight, cut by SIGINT after 7 episodes."""
    scenario = load_scenario(_quick_trial(tmp_path, 100000))

    def interrupt_at_seven(e: int, steps: int, ok: bool) -> None:
        if e + 1 == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        prepare_team(scenario, None, tmp_path, on_episode=interrupt_at_seven)
    assert load_policy(tmp_path / "policy.npz").meta["episodes_done"] == 7


def test_trial_interrupted_in_episode_one_of_three(tmp_path: Path) -> None:
    out = tmp_path / "trial"
    argv = [TESTBED, "trial", str(_quick_trial(tmp_path, 200)), "--episodes", "3"]
    proc = subprocess.Popen(
        [*argv, "--quiet", "--out", str(out)], stderr=subprocess.PIPE, text=True
    )
    err = _signal_when(proc, lambda: bool(_summary(out).get("episodes")), signal.SIGTERM)
    assert proc.returncode == 130, err
    s = _summary(out)
    assert s["status"] == "interrupted"
    assert s["goal_reached"] is False  # not every planned episode was flown
    assert 1 <= s["episodes_flown"] < 3
    assert s["policy_after_trial"] == "policy_after_trial.npz"
    ck = load_policy(out / "policy_after_trial.npz")
    assert ck.meta["episodes_done"] == 200 + s["episodes_flown"]


class _Zeros(dict):  # type: ignore[type-arg]
    """A summary whose figures not set here read 0.0."""

    def __missing__(self, key: str) -> float:
        return 0.0


def test_failed_trial_prints_its_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = RunFolder(tmp_path, "trial", summary=_Zeros())
    run.summary.update(
        scenario="lab_2drone", episodes=[{"steps": 4}], goal_reached=False, sim_time_s=3.0,
        real_time_factor=9.0, tracking_rmse_m=0.02, min_separation_m=1.4,
    )  # fmt: skip
    run.fail("agent: agent 'ardrone2' is dead: no heartbeat for 2.10 s")
    _report(run, quiet=True)
    captured = capsys.readouterr()
    assert "goal NOT reached" in captured.out
    assert (
        captured.err
        == "testbed trial: failed: agent: agent 'ardrone2' is dead: no heartbeat for 2.10 s\n"
    )


def test_verbose_before_or_after_the_command() -> None:
    for argv, level in (
        (["-v", "learn", "lab_2drone"], 1),
        (["learn", "lab_2drone", "-v"], 1),
        (["-v", "learn", "-v", "lab_2drone"], 2),
        (["learn", "lab_2drone", "-vv"], 2),
    ):
        args = build_parser("learn").parse_args(argv)
        assert args.verbose + args.verbose_after == level, argv


def test_debug_output_without_matplotlib_font_lines(tmp_path: Path) -> None:
    argv = [TESTBED, "learn", "lab_2drone", "--episodes", "2", "--quiet", "-vv"]
    done = subprocess.run(
        [*argv, "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    assert any(line.startswith("DEBUG ") for line in lines) or any(
        line.startswith("INFO ") for line in lines
    )
    assert not [line for line in lines if "matplotlib" in line and line.startswith("DEBUG")]
    assert len(lines) < 300
