"""``testbed paper``: the paper's experiment, every method over K seeds.

``testbed paper [--seeds K] [--episodes N] [--methods ...] [--rbf-widths W ...] [--jobs J]
[--engine compiled|agents] [--scenario S] [--out DIR]``.

FSR, the project's RBF, the paper's RBF (``rbf_paper``) and the independent-learner baseline
on ``paper_sim_3uav``, K seeds each (seeds ``scenario.seed + k``; by default 5 seeds of the
scenario's ``learner.episodes``, 3000 for ``paper_sim_3uav``: FSR converged), run in worker
processes (default: every CPU) with the compiled learner. ``--rbf-widths`` runs both RBFs
once per bell width (``learner.rbf_width``; a method of another width than the scenario's is
named ``rbf_w<width>`` / ``rbf_paper_w<width>``). Each run is a full ``testbed learn`` run
folder under ``DIR/<method>/seed<k>``; ``DIR/steps_per_episode.png`` shows the mean and the
min-max spread over seeds as in the paper's figure, and ``DIR/summary.json`` holds
``methods.<name>`` (a learn summary over seeds: ``steps_per_episode`` is the mean over seeds,
``greedy_success_rate`` the mean with ``_std``, ``_min``, ``_max``; ``runs`` the per-seed
summaries) and ``ranking`` (the methods from the best greedy success).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from learner.compiled import ENGINES
from learner.coverability import cover_check
from learner.game import CoverageGame
from scenarios import InputError, load_scenario
from testbed.commands._common import add_out, add_quiet
from testbed.learning.paper import APPROXES, aggregate, jobs_for, methods_for, ranking, run_jobs
from testbed.learning.plots import plot_steps
from testbed.progress import bar
from testbed.runs import default_out, open_run

NAME = "paper"
HELP = "reproduce the paper's experiment: FSR, RBF, the paper's RBF and the baseline"
SCENARIO = "paper_sim_3uav"
DEFAULT_SEEDS = 5


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument(
        "--seeds", type=int, default=DEFAULT_SEEDS, help=f"seeds per method ({DEFAULT_SEEDS})"
    )
    parser.add_argument(
        "--episodes", type=int, default=None, help="episodes per run (default: the scenario's)"
    )
    parser.add_argument(
        "--methods", nargs="+", choices=APPROXES, default=list(APPROXES),
        help="approximations to run (default: all four)",
    )  # fmt: skip
    parser.add_argument(
        "--rbf-widths", nargs="+", type=float, default=None, metavar="W",
        help="bell widths in cells for rbf and rbf_paper (default: the scenario's rbf_width)",
    )  # fmt: skip
    parser.add_argument(
        "--jobs", type=int, default=None, help="worker processes (default: the CPU count)"
    )
    parser.add_argument(
        "--engine", choices=list(ENGINES), default=None,
        help="compiled kernels (default) or the agent objects",
    )  # fmt: skip
    parser.add_argument("--scenario", default=SCENARIO, help=f"scenario (default {SCENARIO})")
    add_out(parser)
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    if args.seeds < 1:
        raise InputError(f"--seeds: expected a positive integer, got {args.seeds}")
    if args.episodes is not None and args.episodes < 1:
        raise InputError(f"--episodes: expected a positive integer, got {args.episodes}")
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs: expected a positive integer, got {args.jobs}")
    widths = list(args.rbf_widths or [])
    if any(not w > 0 for w in widths):
        raise InputError(f"--rbf-widths: expected positive widths in cells, got {widths}")
    base = load_scenario(args.scenario)
    cover_check(CoverageGame(base), str(args.scenario))  # refuse an uncoverable field now
    episodes = args.episodes or base.learner.episodes
    methods = methods_for(base, tuple(dict.fromkeys(args.methods)), widths)
    out = Path(args.out) if args.out is not None else default_out("paper", base.name)
    jobs = jobs_for(args.scenario, base, methods, args.seeds, episodes, out, args.engine)
    workers = max(1, min(args.jobs or (os.cpu_count() or 1), len(jobs)))
    with open_run(out, "paper", base) as folder:
        folder.summary.update(
            scenario=base.name, seeds=args.seeds, episodes=episodes, workers=workers,
            methods_run=[m.name for m in methods],
        )  # fmt: skip
        progress = bar(len(jobs), desc="paper runs", quiet=args.quiet)
        try:
            results = run_jobs(jobs, workers, on_done=lambda _job: progress.update(1))
        finally:
            progress.close()
        summaries = {
            m.name: aggregate(m, [results[(m.name, base.seed + k)] for k in range(args.seeds)])
            for m in methods
        }
        order = ranking(summaries)
        folder.summary["methods"] = summaries
        folder.summary["ranking"] = order
        plot_steps(
            folder.file("steps_per_episode.png"),
            {n: np.array([r["steps_per_episode"] for r in summaries[n]["runs"]]) for n in order},
            f"{base.name}: steps per episode, {args.seeds} seeds (mean, min-max)",
            base.learner.max_steps,
        )
    for name in order:
        s = summaries[name]
        print(
            f"paper {name:12s}: greedy success {s['greedy_success_rate']:.3f} "
            f"(seeds {s['greedy_success_rate_min']:.3f}-{s['greedy_success_rate_max']:.3f}), "
            f"last-50 mean {s['last50_mean_steps']:7.1f} steps, {s['steps_per_s']:.0f} steps/s"
        )
    print(f"paper: ranking {' > '.join(order)}; {folder.summary['wall_s']:.0f} s, {out}")
    return 0
