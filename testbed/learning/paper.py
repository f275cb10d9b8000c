"""The paper's experiment: every method on one scenario over K seeds, in worker processes.

A method is an approximation (``fsr``, ``rbf``, ``rbf_paper`` or ``baseline``) and, for the two
RBFs, a bell width (``learner.rbf_width``). Every (method, seed) pair is one full ``testbed
learn`` run folder under ``DIR/<method>/seed<k>`` (seed ``scenario.seed + k``); the runs go to
a pool of worker processes, the longest first, each stepping its team with the compiled
learner when it applies. :func:`aggregate` folds one method's runs into one summary (mean,
min and max over seeds per episode), :func:`ranking` orders the methods.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learner.compiled import warm_up
from learner.game import CoverageGame
from scenarios import Scenario, load_scenario, with_overrides
from testbed.learning.run import learn_run

APPROXES = ("fsr", "rbf", "rbf_paper", "baseline")
# Relative cost of one episode budget, to start the longest runs first (measured on
# paper_sim_3uav with the compiled learner: the baseline runs every episode to the cap).
_COST = {"baseline": 10.0, "rbf_paper": 2.0, "rbf": 1.5, "fsr": 1.0}


@dataclass(frozen=True)
class Method:
    """One curve of the figure.

    Attributes:
        approx: ``fsr``, ``rbf``, ``rbf_paper`` or ``baseline``.
        rbf_width: the bells' width in cells (``learner.rbf_width``) for the RBFs, else None.
        name: the key in the summary and the folder name: the approximation, with ``_w<width>``
            when the width is not the scenario's.
    """

    approx: str
    rbf_width: float | None
    name: str


def methods_for(scenario: Scenario, approxes: tuple[str, ...], widths: list[float]) -> list[Method]:
    """The methods: every approximation, the RBFs once per width (default: the scenario's)."""
    own = float(scenario.learner.rbf_width)
    out = []
    for approx in approxes:
        if approx in ("rbf", "rbf_paper"):
            for w in widths or [own]:
                name = approx if w == own else f"{approx}_w{w:g}"
                out.append(Method(approx, float(w), name))
        else:
            out.append(Method(approx, None, approx))
    return out


@dataclass(frozen=True)
class Job:
    """One learn run of the experiment (picklable for the worker processes)."""

    source: str
    method: Method
    seed: int
    episodes: int
    out: str
    engine: str | None


def _warm(source: str, approxes: tuple[str, ...]) -> None:
    """A worker's start: the compiled kernels loaded before its first timed run.

    The field check's warning (fewer UAVs suffice) is said once by the command, not per run.
    """
    logging.getLogger("learner.coverability").setLevel(logging.ERROR)
    warm_up(CoverageGame(load_scenario(source)), approxes)


def _run_job(job: Job) -> dict[str, Any]:
    over: dict[str, Any] = {"seed": job.seed}
    if job.method.rbf_width is not None:
        over["learner.rbf_width"] = job.method.rbf_width
    if job.engine is not None:
        over["learner.engine"] = job.engine
    s = with_overrides(load_scenario(job.source), over, "testbed paper")
    return learn_run(s, job.method.approx, job.episodes, Path(job.out), quiet=True)


def jobs_for(
    source: str, base: Scenario, methods: list[Method], seeds: int, episodes: int, out: Path,
    engine: str | None,
) -> list[Job]:  # fmt: skip
    """Every (method, seed) run, the most expensive first (the pool stays busy to the end)."""
    jobs = [
        Job(source, m, base.seed + k, episodes, str(out / m.name / f"seed{k}"), engine)
        for m in methods
        for k in range(seeds)
    ]
    return sorted(jobs, key=lambda j: -_COST.get(j.method.approx, 1.0))


def run_jobs(
    jobs: list[Job], workers: int, on_done: Callable[[Job], None] | None = None
) -> dict[tuple[str, int], dict[str, Any]]:
    """Run ``jobs`` on ``workers`` processes (in this process when 1).

    Args:
        jobs: the runs, in the order to start them.
        workers: worker processes.
        on_done: called with each job as it completes (a progress display).

    Returns:
        The learn summaries by (method name, seed).
    """
    results: dict[tuple[str, int], dict[str, Any]] = {}
    if workers <= 1:
        for job in jobs:
            results[(job.method.name, job.seed)] = _run_job(job)
            if on_done is not None:
                on_done(job)
        return results
    first = jobs[0]
    approxes = tuple(sorted({j.method.approx for j in jobs}))
    with ProcessPoolExecutor(
        max_workers=workers, initializer=_warm, initargs=(first.source, approxes)
    ) as pool:
        futures = {pool.submit(_run_job, job): job for job in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            results[(job.method.name, job.seed)] = fut.result()
            if on_done is not None:
                on_done(job)
    return results


def aggregate(method: Method, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One learn summary over seeds.

    Args:
        method: the method the runs share.
        runs: the per-seed learn summaries.

    Returns:
        Per-episode mean, min and max of the steps, the greedy success mean and its spread
        (std, min, max), throughput, and the per-seed summaries under ``runs``.
    """
    steps = np.array([r["steps_per_episode"] for r in runs], dtype=float)
    greedy = np.array([r["greedy_success_rate"] for r in runs], dtype=float)
    total = sum(r["total_steps"] for r in runs)
    train_wall = sum(r["train_wall_s"] for r in runs)
    return {
        "scenario": runs[0]["scenario"],
        "approx": method.approx,
        "rbf_width": method.rbf_width,
        "episodes": runs[0]["episodes"],
        "seeds": [r["seed"] for r in runs],
        "engine": sorted({str(r.get("engine", "agents")) for r in runs}),
        "steps_per_episode": steps.mean(axis=0).tolist(),
        "steps_per_episode_min": steps.min(axis=0).tolist(),
        "steps_per_episode_max": steps.max(axis=0).tolist(),
        "last50_mean_steps": float(steps[:, -50:].mean()),
        "episodes_reaching_goal": float(np.mean([r["episodes_reaching_goal"] for r in runs])),
        "wall_s": float(sum(r["wall_s"] for r in runs)),
        "total_steps": int(total),
        "steps_per_s": total / train_wall if train_wall > 0 else 0.0,
        "greedy_success_rate": float(greedy.mean()),
        "greedy_success_rate_std": float(greedy.std()),
        "greedy_success_rate_min": float(greedy.min()),
        "greedy_success_rate_max": float(greedy.max()),
        "greedy_mean_steps": float(np.mean([r["greedy_mean_steps"] for r in runs])),
        "greedy_success_rate_per_seed": greedy.tolist(),
        "theta_bytes_per_agent": int(runs[0]["theta_bytes_per_agent"]),
        "runs": runs,
    }


def ranking(methods: dict[str, dict[str, Any]]) -> list[str]:
    """Method names from the best.

    Higher mean greedy success first, then fewer steps in the last 50 training episodes.
    """
    return sorted(
        methods,
        key=lambda m: (-methods[m]["greedy_success_rate"], methods[m]["last50_mean_steps"]),
    )


__all__ = [
    "APPROXES",
    "Job",
    "Method",
    "aggregate",
    "jobs_for",
    "methods_for",
    "ranking",
    "run_jobs",
]
