"""Agent processes drive the hardware-in-the-loop trial loop exactly as the in-process team.

The trial trains in-process (fast), then flies; ``ProcessTeam.from_team`` moves the trained
team into one process per agent, and ``fallback_rules`` gives the loop its move rules. The
flown decisions must be the in-process team's, step by step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from learner.process_team import ProcessTeam, fallback_rules
from scenarios import load_scenario, with_overrides
from testbed.recorder import open_recorder
from testbed.trial import TrialOptions, TrialResult, prepare_team, run_trial
from testbed.trial_flight import FlightLoop


def fly(tmp: Path, processes: bool) -> list[tuple[int, bool, list[list[int]]]]:
    s = with_overrides(
        load_scenario("lab_2drone"),
        {"trial.train_episodes": 200, "trial.max_steps": 12, "recording.enabled": False},
    )
    tmp.mkdir()
    team, game, _ = prepare_team(s, None, tmp)
    result = TrialResult()
    if processes:
        team = ProcessTeam.from_team(team, log_dir=tmp)
    try:
        with open_recorder(tmp, s) as rec, FlightLoop.create(s, rec) as loop:
            rules = fallback_rules(game, team)
            run_trial(loop, game, team, TrialOptions(2, False), result, rules=rules)
        if processes:
            assert team.stats.rounds > 0 and team.stats.fallbacks == 0
    finally:
        if processes:
            team.close()
    return [
        (len(e.steps), e.goal_reached, [np.asarray(st.actions).tolist() for st in e.steps])
        for e in result.episodes
    ]


def test_the_trial_flies_the_same_decisions_with_agent_processes(tmp_path: Path) -> None:
    ref = fly(tmp_path / "inprocess", processes=False)
    got = fly(tmp_path / "processes", processes=True)
    assert got == ref
    assert sum(n for n, _, _ in ref) >= 2  # it did decide and fly
