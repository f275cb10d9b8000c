"""``testbed bench agents``.

Decision rounds per second, agents in-process against one OS process per agent over ZeroMQ, on
the same training run (same seed, same decisions).

Figures:

- ``rounds_per_s_inprocess`` / ``rounds_per_s_processes``: training rounds (one decision
  round = every agent's state, Q vector and action announcement, and the reward) per wall
  second on ``lab_2drone``, FSR; the process team's start-up is not counted.
- ``ratio_inprocess_to_processes``: how much the wire costs.
- ``rounds_per_s_processes_3uav`` (not with ``--quick``): the same on ``paper_sim_3uav``.
- ``agent_startup_s``: starting the two agent processes and their set-up handshake.
- ``same_decisions``: 1 when both teams took exactly the same steps (they must).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from learner.agents import Team
from learner.game import CoverageGame
from learner.process_team import ProcessTeam
from learner.train import train
from scenarios import load_scenario, with_overrides

NAME = "agents"
HELP = "decision rounds/s: agents in-process vs one process per agent over ZeroMQ"


def _rate(team: Any, game: CoverageGame, episodes: int, seed: int) -> tuple[float, list[int]]:
    t0 = time.perf_counter()
    res = train(game, team, episodes, seed=seed)
    wall = time.perf_counter() - t0
    return res.total_steps / wall, res.steps_per_episode


def measure(scenario: str, episodes: int, max_steps: int, seed: int = 1) -> dict[str, float]:
    """Decision rounds per second in-process and with agent processes, on one training run."""
    s = with_overrides(load_scenario(scenario), {"learner.max_steps": max_steps, "seed": seed})
    game = CoverageGame(s)
    inproc, ref = _rate(Team(game), game, episodes, seed)
    t0 = time.perf_counter()
    with ProcessTeam(game) as pt:
        startup = time.perf_counter() - t0
        procs, got = _rate(pt, game, episodes, seed)
    return {
        "inprocess": inproc,
        "processes": procs,
        "startup_s": startup,
        "same": float(ref == got),
    }


def run(args: argparse.Namespace) -> dict[str, float]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    quick = bool(getattr(args, "quick", False))
    lab = measure("lab_2drone", 2 if quick else 20, 40 if quick else 300)
    out = {
        "rounds_per_s_inprocess": lab["inprocess"],
        "rounds_per_s_processes": lab["processes"],
        "ratio_inprocess_to_processes": lab["inprocess"] / lab["processes"],
        "agent_startup_s": lab["startup_s"],
        "same_decisions": lab["same"],
    }
    if not quick:
        sim = measure("paper_sim_3uav", 4, 300)
        out["rounds_per_s_inprocess_3uav"] = sim["inprocess"]
        out["rounds_per_s_processes_3uav"] = sim["processes"]
        out["same_decisions"] = min(lab["same"], sim["same"])
    return out
