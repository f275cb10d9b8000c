"""``testbed learn SCENARIO [--approx fsr|rbf|baseline] [--episodes N] [--seed S] [--out DIR]
[--resume FILE]``: train the CE-Q team (or the baseline) on the discrete game, no physics.

Writes into DIR: ``summary.json``, ``steps_per_episode.csv``, ``steps_per_episode.png``,
``policy.npz`` (theta per agent and the resolved scenario; also saved every 50 episodes) and
``scenario.toml``.
"""

from __future__ import annotations

import argparse
import csv
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from learner.game import CoverageGame
from learner.process_team import AGENT_MODES, AgentDead, team_for, team_summary
from learner.train import evaluate_greedy, load_policy, save_policy, train
from scenarios import InputError, Scenario, ScenarioError, load_scenario, with_overrides
from testbed.commands._common import add_agents, add_out, add_quiet, add_seed
from testbed.progress import bar
from testbed.runs import open_run

NAME = "learn"
HELP = "train the CE-Q agents (FSR, RBF) or the baseline on the discrete coverage game"
CHECKPOINT_EVERY = 50
SEARCH_LIMIT = 5_000_000
log = logging.getLogger(__name__)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    parser.add_argument("--approx", choices=["fsr", "rbf", "baseline"], default=None)
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default: scenario)")
    parser.add_argument("--resume", type=Path, default=None, help="policy.npz to continue from")
    add_seed(parser)
    add_out(parser)
    add_quiet(parser)
    add_agents(parser, AGENT_MODES)


def cover_check(game: CoverageGame, source: str) -> dict[str, Any]:
    """Brute force: can the team cover the field fully without overlap? Refuses if not."""
    space = game.n_cells ** max(game.m - 1, 1)
    if space > SEARCH_LIMIT:
        return {"cover_searched": False}
    n = len(game.full_cover_configurations())
    if n == 0:
        raise ScenarioError(
            source,
            "field.mask",
            f"no configuration of the {game.m} UAVs covers the {game.n_points} field cells "
            f"fully (fb = {game.fb}) without overlap (on {game.overlap_on}); expected a "
            "coverable field",
        )
    return {"cover_searched": True, "cover_configurations": n}


def write_steps_csv(path: Path, steps: list[int], first_episode: int = 0) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["episode", "steps"])
        for e, n in enumerate(steps):
            w.writerow([first_episode + e, n])


def plot_steps(path: Path, series: dict[str, np.ndarray], title: str, cap: int) -> None:
    """Steps per episode; ``series`` maps a label to (seeds, episodes) or (episodes,)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, data in series.items():
        d = np.atleast_2d(np.asarray(data, dtype=float))
        x = np.arange(d.shape[1])
        mean = d.mean(axis=0)
        (line,) = ax.plot(
            x, mean, lw=1.2, label=f"{label} (mean of {d.shape[0]})" if len(d) > 1 else label
        )
        if len(d) > 1:
            ax.fill_between(x, d.min(axis=0), d.max(axis=0), color=line.get_color(), alpha=0.2)
    ax.axhline(cap, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("episode")
    ax.set_ylabel("steps to full coverage without overlap")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def learn_run(
    scenario: Scenario,
    approx: str,
    episodes: int,
    out: Path | None,
    *,
    resume: Path | None = None,
    quiet: bool = True,
    argv: list[str] | None = None,
    source: str | None = None,
) -> dict[str, Any]:
    """One ``testbed learn`` run; returns its summary (also in ``out/summary.json``)."""
    thetas = None
    first = 0
    if resume is not None:
        ck = load_policy(resume)
        if ck.approx != approx:
            raise InputError(f"{resume}: a {ck.approx} policy cannot resume as --approx {approx}")
        if [u.name for u in ck.scenario.uavs] != [u.name for u in scenario.uavs]:
            raise InputError(f"{resume}: its UAVs differ from the scenario's")
        thetas = ck.thetas
        first = int(ck.meta.get("episodes_done", 0))
    game = CoverageGame(scenario)
    cover = cover_check(game, source or scenario.name)
    if cover.get("cover_searched") and not quiet:
        print(
            f"field check: {cover['cover_configurations']} overlap-free full covers of the "
            f"{game.n_points} field cells exist",
            file=sys.stderr,
        )
    with (
        open_run(out, "learn", scenario, argv=argv) as run,
        team_for(game, approx, scenario.seed, thetas=thetas, log_dir=run.path) as team,
    ):
        run.summary.update(scenario=scenario.name, approx=approx, episodes=episodes, **cover)
        run.summary.update(seed=scenario.seed, first_episode=first, resumed_from=resume)
        policy = run.file("policy.npz")
        progress = bar(episodes, desc=f"learn {scenario.name} {approx}", quiet=quiet)
        recent: list[int] = []

        def on_episode(e: int, steps: int, ok: bool) -> None:
            recent.append(steps)
            progress.update(1)
            progress.set_postfix(steps=steps, mean10=f"{np.mean(recent[-10:]):.0f}")
            if (e + 1 - first) % CHECKPOINT_EVERY == 0:
                save_policy(policy, scenario, team, episodes_done=e + 1)

        try:
            res = train(
                game, team, episodes, seed=scenario.seed, first_episode=first, on_episode=on_episode
            )
        finally:
            progress.close()
            save_policy(policy, scenario, team, episodes_done=first + len(recent))
        lr = scenario.learner
        ev = evaluate_greedy(
            game, team, starts=lr.eval_starts, max_steps=lr.eval_max_steps, seed=scenario.seed
        )
        write_steps_csv(run.file("steps_per_episode.csv"), res.steps_per_episode, first)
        plot_steps(
            run.file("steps_per_episode.png"),
            {approx: np.array(res.steps_per_episode)},
            f"{scenario.name}: {approx}",
            lr.max_steps,
        )
        run.summary.update(
            steps_per_episode=res.steps_per_episode,
            episodes_reaching_goal=int(sum(res.successes)),
            last50_mean_steps=float(np.mean(res.steps_per_episode[-50:])),
            total_steps=res.total_steps,
            train_wall_s=res.wall_s,
            steps_per_s=res.steps_per_s,
            ce_paths=res.ce_paths,
            theta_bytes_per_agent=int(team.agents[0].theta.nbytes),
            **team_summary(team),
            **ev,
        )
        summary = dict(run.summary)
    summary["wall_s"] = run.summary["wall_s"]
    return summary


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = with_overrides(scenario, {"seed": args.seed}, "--seed")
    if args.agents is not None:
        scenario = with_overrides(scenario, {"agents.mode": args.agents}, "--agents")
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
        f"(mean {s['greedy_mean_steps']:.1f} steps), {s['steps_per_s']:.0f} steps/s"
    )
    return 0
