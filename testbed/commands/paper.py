"""``testbed paper [--seeds K] [--episodes N] [--out DIR]``: the paper's experiment.

FSR, RBF and the independent-learner baseline on ``paper_sim_3uav``, K seeds each (seeds
``scenario.seed + k``), run in parallel worker processes. Each run is a full ``testbed learn``
run folder under ``DIR/<method>/seed<k>``; ``DIR/steps_per_episode.png`` shows the mean and
the min-max spread over seeds as in the paper's figure, and ``DIR/summary.json`` holds
``methods.fsr``, ``methods.rbf`` and ``methods.baseline``, each a learn summary over seeds
(``steps_per_episode`` is the mean over seeds; ``runs`` the per-seed summaries).
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from learner.coverability import cover_check
from learner.game import CoverageGame
from scenarios import InputError, load_scenario, with_overrides
from testbed.commands._common import add_out, add_quiet
from testbed.learning.plots import plot_steps
from testbed.learning.run import learn_run
from testbed.progress import bar
from testbed.runs import default_out, open_run

NAME = "paper"
HELP = "reproduce the paper's experiment: FSR, RBF and the baseline on paper_sim_3uav"
METHODS = ("fsr", "rbf", "baseline")
SCENARIO = "paper_sim_3uav"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3, help="seeds per method (default 3)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default: scenario)")
    parser.add_argument(
        "--jobs", type=int, default=None, help="worker processes (default: CPU count, at most 9)"
    )
    parser.add_argument("--scenario", default=SCENARIO, help=f"scenario (default {SCENARIO})")
    add_out(parser)
    add_quiet(parser)


def _one(job: tuple[str, str, int, int, str]) -> dict[str, Any]:
    source, approx, seed, episodes, out = job
    s = with_overrides(load_scenario(source), {"seed": seed}, "--seeds")
    return learn_run(s, approx, episodes, Path(out), quiet=True)


def aggregate(approx: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One learn summary over seeds."""
    steps = np.array([r["steps_per_episode"] for r in runs], dtype=float)
    total = sum(r["total_steps"] for r in runs)
    train_wall = sum(r["train_wall_s"] for r in runs)
    return {
        "scenario": runs[0]["scenario"],
        "approx": approx,
        "episodes": runs[0]["episodes"],
        "seeds": [r["seed"] for r in runs],
        "steps_per_episode": steps.mean(axis=0).tolist(),
        "steps_per_episode_min": steps.min(axis=0).tolist(),
        "steps_per_episode_max": steps.max(axis=0).tolist(),
        "last50_mean_steps": float(steps[:, -50:].mean()),
        "episodes_reaching_goal": float(np.mean([r["episodes_reaching_goal"] for r in runs])),
        "wall_s": float(sum(r["wall_s"] for r in runs)),
        "total_steps": int(total),
        "steps_per_s": total / train_wall if train_wall > 0 else 0.0,
        "greedy_success_rate": float(np.mean([r["greedy_success_rate"] for r in runs])),
        "greedy_mean_steps": float(np.mean([r["greedy_mean_steps"] for r in runs])),
        "greedy_success_rate_per_seed": [r["greedy_success_rate"] for r in runs],
        "runs": runs,
    }


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    if args.seeds < 1:
        raise InputError(f"--seeds: expected a positive integer, got {args.seeds}")
    if args.episodes is not None and args.episodes < 1:
        raise InputError(f"--episodes: expected a positive integer, got {args.episodes}")
    base = load_scenario(args.scenario)
    cover_check(CoverageGame(base), str(args.scenario))  # refuse an uncoverable field now
    episodes = args.episodes or base.learner.episodes
    out = Path(args.out) if args.out is not None else default_out("paper", base.name)
    jobs = [
        (args.scenario, approx, base.seed + k, episodes, str(out / approx / f"seed{k}"))
        for approx in METHODS
        for k in range(args.seeds)
    ]
    workers = max(1, min(args.jobs or (os.cpu_count() or 1), len(jobs), 9))
    with open_run(out, "paper", base) as folder:
        folder.summary.update(scenario=base.name, seeds=args.seeds, episodes=episodes)
        results: dict[tuple[str, int], dict[str, Any]] = {}
        progress = bar(len(jobs), desc="paper runs", quiet=args.quiet)
        # The slow CE-Q runs first so that the pool stays busy to the end.
        order = sorted(range(len(jobs)), key=lambda i: METHODS.index(jobs[i][1]) != 0)
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_one, jobs[i]): i for i in order}
            for fut, i in futures.items():
                res = fut.result()
                results[(jobs[i][1], jobs[i][2])] = res
                progress.update(1)
        progress.close()
        methods = {
            approx: aggregate(approx, [results[(approx, base.seed + k)] for k in range(args.seeds)])
            for approx in METHODS
        }
        folder.summary["methods"] = methods
        folder.summary["workers"] = workers
        plot_steps(
            folder.file("steps_per_episode.png"),
            {m: np.array([r["steps_per_episode"] for r in methods[m]["runs"]]) for m in METHODS},
            f"{base.name}: steps per episode, {args.seeds} seeds (mean, min-max)",
            base.learner.max_steps,
        )
    for m in METHODS:
        s = methods[m]
        print(
            f"paper {m:8s}: last-50 mean {s['last50_mean_steps']:7.1f} steps, greedy success "
            f"{s['greedy_success_rate']:.3f}, {s['steps_per_s']:.0f} steps/s"
        )
    return 0
