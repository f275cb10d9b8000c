"""``testbed learn``: train the CE-Q team (or the baseline) on the discrete game.

``testbed learn SCENARIO [--approx fsr|rbf|rbf_paper|baseline] [--episodes N] [--seed S]
[--engine compiled|agents] [--out DIR] [--resume FILE]``: train the CE-Q team (or the
baseline) on the discrete game, no physics.

Writes into DIR: ``summary.json``, ``steps_per_episode.csv``, ``steps_per_episode.png``,
``policy.npz`` (theta per agent and the resolved scenario; also saved every 50 episodes) and
``scenario.toml``.

With ``--agents processes`` a dead agent process ends the run failed (exit 1, the reason
names the agent and its exit signal), and ``policy.npz`` still holds every agent's theta:
the survivors' current one, the dead agent's as of its last report (the end of its last
episode); the summary's ``agent_thetas`` says which episode each is from.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from learner.compiled import ENGINES
from learner.process_team import AGENT_MODES, AgentDead
from scenarios import InputError, load_scenario, with_overrides
from testbed.commands._common import add_agents, add_out, add_quiet, add_seed
from testbed.learning.run import learn_run
from testbed.summary_keys import SummaryKeys

NAME = "learn"
HELP = "train the CE-Q agents (FSR, RBF) or the baseline on the discrete coverage game"
log = logging.getLogger(__name__)

#: The keys of the summary this command writes (:func:`testbed.learning.run.learn_run`), read
#: by ``testbed sweep``; a new key goes here (tests/testbed/test_reliability_sweep.py checks).
SUMMARY_KEYS = SummaryKeys.of(
    always=(
        "approx", "episodes", "seed", "first_episode", "resumed_from", "engine",
        "episodes_done", "steps_per_episode", "episodes_reaching_goal", "last50_mean_steps",
        "total_steps", "train_wall_s", "steps_per_s", "ce_paths", "theta_bytes_per_agent",
        "agents_mode", "greedy_success_rate", "greedy_mean_steps", "greedy_starts",
        "greedy_max_steps", "eval_engine", "cover_searched",
    ),
    sometimes=(
        # The field check's figures when it searched (learner.coverability.cover_check).
        "cover_configurations", "fewer_uavs_can_cover", "min_team_size", "solo_cover_cells",
        "solo_cover_configurations", "idle_uav_configurations",
        # --agents processes (learner.process_team.team_summary); a dead agent's salvage.
        "agent_rounds", "agent_fallbacks", "agent_fallback_reasons", "agent_bootstrap_failures",
        "agent_thetas",
    ),
)  # fmt: skip


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    parser.add_argument("--approx", choices=["fsr", "rbf", "rbf_paper", "baseline"], default=None)
    parser.add_argument(
        "--engine",
        choices=list(ENGINES),
        default=None,
        help="in-process team: compiled kernels (the default) or the agent objects",
    )
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default: scenario)")
    parser.add_argument("--resume", type=Path, default=None, help="policy.npz to continue from")
    add_seed(parser)
    add_out(parser)
    add_quiet(parser)
    add_agents(parser, AGENT_MODES)


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = with_overrides(scenario, {"seed": args.seed}, "--seed")
    if args.agents is not None:
        scenario = with_overrides(scenario, {"agents.mode": args.agents}, "--agents")
    if args.engine is not None:
        scenario = with_overrides(scenario, {"learner.engine": args.engine}, "--engine")
    if args.episodes is not None and args.episodes < 1:
        raise InputError(f"--episodes: expected a positive integer, got {args.episodes}")
    approx = args.approx or scenario.learner.approx
    episodes = args.episodes or scenario.learner.episodes
    try:
        s = learn_run(
            scenario, approx, episodes, args.out, resume=args.resume, quiet=args.quiet,
            source=str(args.scenario),
        )  # fmt: skip
    except AgentDead as exc:
        # The run folder's summary already says failed, with this reason.
        print(f"testbed learn: failed: {exc}", file=sys.stderr)
        return 1
    print(
        f"learn {s['scenario']} {approx}: {episodes} episodes, last-50 mean "
        f"{s['last50_mean_steps']:.1f} steps, greedy success {s['greedy_success_rate']:.3f} "
        f"(mean {s['greedy_mean_steps']:.1f} steps), {s['steps_per_s']:.0f} steps/s ({s['engine']})"
    )
    return 0
