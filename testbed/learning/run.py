"""One learning run of the CE-Q team (or the baseline) on the discrete game, into a run folder.

Used by ``testbed learn`` and ``testbed paper``: :func:`learn_run` trains, checkpoints every
``CHECKPOINT_EVERY`` episodes, evaluates the greedy policy and writes the run folder.

In-process runs use the compiled team (``learner.engine = "compiled"``, the default) when it
applies, else the agent objects. Agents as processes train as processes; their greedy
evaluation then runs in this process on the learned thetas (compiled when it applies), with
a progress display. However training ends (done, interrupted, an agent process dead),
``policy.npz`` holds every agent's theta and the summary ``episodes_done``
(:func:`save_final_policy`).
"""

from __future__ import annotations

import csv
import logging
from pathlib import Path
from typing import Any

import numpy as np

from learner.agents import Team
from learner.compiled import CompiledTeam, compiled_team
from learner.coverability import cover_check, log_cover
from learner.game import CoverageGame
from learner.process_team import ProcessTeam, team_for, team_summary
from learner.train import evaluate_greedy, load_policy, save_policy, save_team_policy, train
from scenarios import InputError, Scenario
from testbed.learning.plots import plot_steps
from testbed.progress import bar
from testbed.runs import RunFolder, open_run

CHECKPOINT_EVERY = 50
log = logging.getLogger(__name__)


def write_steps_csv(path: Path, steps: list[int], first_episode: int = 0) -> None:
    """Write ``steps_per_episode.csv``: one row per episode (number, steps)."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["episode", "steps"])
        for e, n in enumerate(steps):
            w.writerow([first_episode + e, n])


def engine_team(team: Team | ProcessTeam, scenario: Scenario) -> Team | ProcessTeam | CompiledTeam:
    """The team that runs the episodes.

    The compiled one for an in-process team when the scenario asks for it and it applies
    (:func:`learner.compiled.compiled_team`), else ``team`` itself.
    """
    if isinstance(team, Team) and scenario.learner.engine == "compiled":
        fast = compiled_team(team)
        if fast is not None:
            return fast
    return team


def engine_name(team: object) -> str:
    """``compiled``, ``agents`` (in process) or ``processes``: what stepped ``team``."""
    if isinstance(team, CompiledTeam):
        return "compiled"
    return "processes" if isinstance(team, ProcessTeam) else "agents"


def evaluate_run(
    game: CoverageGame, team: Team | ProcessTeam | CompiledTeam, *, quiet: bool = True
) -> dict[str, Any]:
    """The greedy evaluation of a run, with a progress display.

    The greedy evaluation of a run (the scenario's ``eval_starts`` and ``eval_max_steps``)
    with a progress display. A process team is evaluated in this process on its learned
    thetas (the same policy, without a message round per step).
    """
    s = game.scenario
    lr = s.learner
    evaluator: Team | ProcessTeam | CompiledTeam = team
    if isinstance(team, ProcessTeam):
        evaluator = engine_team(Team(game, team.approx, team.seed, thetas=team.thetas), s)
    progress = bar(lr.eval_starts, desc=f"greedy evaluation {s.name}", quiet=quiet)
    reached: list[bool] = []

    def on_start(steps: int, ok: bool) -> None:
        reached.append(ok)
        progress.update(1)
        progress.set_postfix(success=f"{np.mean(reached):.2f}")

    try:
        ev = evaluate_greedy(
            game, evaluator, starts=lr.eval_starts, max_steps=lr.eval_max_steps, seed=s.seed,
            on_start=on_start,
        )  # fmt: skip
    finally:
        progress.close()
    return {**ev, "eval_engine": engine_name(evaluator)}


def episodes_done(team: object, first: int, reported: int) -> int:
    """Episodes finished: process and compiled teams count them themselves, others as reported.

    ``reported``: episodes the training loop reported (``on_episode``); a team's own count
    also has the episodes of a batch that a stop cut short of being reported (a dead agent,
    an interrupt just after a compiled batch), so it always matches the weights.
    """
    if isinstance(team, ProcessTeam | CompiledTeam):
        return first + team.episodes_ended
    return first + reported


def save_final_policy(
    run: RunFolder,
    policy: Path,
    scenario: Scenario,
    team: Team | ProcessTeam | CompiledTeam,
    first: int,
    reported: int,
) -> None:
    """Write ``policy.npz`` and the summary's ``episodes_done`` at the end of training.

    A process team whose agent died saves what :func:`learner.train.save_team_policy` keeps;
    which episode each theta is from goes into the summary as ``agent_thetas``.
    """
    done = episodes_done(team, first, reported)
    run.summary["episodes_done"] = done
    where = save_team_policy(policy, scenario, team, episodes_done=done, first_episode=first)
    if where is not None:
        run.summary["agent_thetas"] = where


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
    log_cover(cover, game.m, source or scenario.name)  # warns when fewer UAVs suffice
    with (
        open_run(out, "learn", scenario, argv=argv) as run,
        team_for(game, approx, scenario.seed, thetas=thetas, log_dir=run.path) as agents,
    ):
        team = engine_team(agents, scenario)
        run.summary.update(scenario=scenario.name, approx=approx, episodes=episodes, **cover)
        run.summary.update(seed=scenario.seed, first_episode=first, resumed_from=resume)
        run.summary.update(engine=engine_name(team))
        policy = run.file("policy.npz")
        progress = bar(episodes, desc=f"learn {scenario.name} {approx}", quiet=quiet)
        recent: list[int] = []

        def on_episode(e: int, steps: int, ok: bool) -> None:
            recent.append(steps)
            progress.update(1)
            progress.set_postfix(steps=steps, mean10=f"{np.mean(recent[-10:]):.0f}")
            if (e + 1 - first) % CHECKPOINT_EVERY == 0:
                save_policy(policy, scenario, team, episodes_done=e + 1)
                # How far it got, on disk with the checkpoint (a run killed hard says so too).
                run.summary["episodes_done"] = e + 1
                run.save_summary()

        try:
            # Batches of CHECKPOINT_EVERY episodes: each checkpoint holds that episode's theta.
            res = train(
                game, team, episodes, seed=scenario.seed, first_episode=first,
                on_episode=on_episode, batch=CHECKPOINT_EVERY,
            )  # fmt: skip
        finally:
            progress.close()
            # Also when interrupted or an agent died: what it learned, and how far it got.
            save_final_policy(run, policy, scenario, team, first, len(recent))
        lr = scenario.learner
        ev = evaluate_run(game, team, quiet=quiet)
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
            **team_summary(agents),
            **ev,
        )
        summary = dict(run.summary)
    summary["wall_s"] = run.summary["wall_s"]
    return summary
