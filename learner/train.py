"""Training and evaluation of a team on the discrete game, and checkpoints (``policy.npz``).

Episodes follow Algorithm 1: a random start (m distinct cells, never already a goal state),
then steps until the team reaches the goal (GR > 0: the whole field covered without overlap)
or ``max_steps``. Epsilon decays per episode: ``max(epsilon_min, epsilon_start *
epsilon_decay ** episode)``. The greedy evaluation runs the learned policy without
exploration or learning from ``eval_starts`` random starts of at most ``eval_max_steps``.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from learner.game import CoverageGame
from learner.process_team import AgentDead, ProcessTeam, fallback_rules
from learner.teamlike import AnyTeam, TrainedTeam, runs_whole_episodes
from scenarios import InputError, Scenario, scenario_from_dict, streams, to_toml
from scenarios.streams import Stream

log = logging.getLogger(__name__)

POLICY_FORMAT = 1


@dataclass
class TrainResult:
    """What a training run did.

    Attributes:
        steps_per_episode: steps of each episode, in order.
        successes: whether each episode reached the goal.
        wall_s: wall-clock seconds of the whole run.
        total_steps: steps over all episodes.
        ce_paths: stage games solved, by path (``closed``, ``highspy``, ...).
    """

    steps_per_episode: list[int] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    wall_s: float = 0.0
    total_steps: int = 0
    ce_paths: dict[str, int] = field(default_factory=dict)

    @property
    def steps_per_s(self) -> float:
        """Steps per wall-clock second (0 before any time passed)."""
        return self.total_steps / self.wall_s if self.wall_s > 0 else 0.0


def epsilon_at(scenario: Scenario, episode: int) -> float:
    """The exploration probability of training episode ``episode`` (0-based; see module doc)."""
    lr = scenario.learner
    return max(lr.epsilon_min, lr.epsilon_start * lr.epsilon_decay**episode)


def random_start(game: CoverageGame, rng: np.random.Generator) -> np.ndarray:
    """m distinct cells that are not already a goal state."""
    for _ in range(10_000):
        s = game.random_state(rng)
        if not game.success(s):
            return s
    raise RuntimeError("could not draw a start that is not a goal state")


def step_rewards(
    game: CoverageGame, team: TrainedTeam, nxt: np.ndarray
) -> tuple[np.ndarray | float, bool]:
    """The rewards of reaching ``nxt`` (GR, or the baseline's own rewards) and the goal flag."""
    flats = []
    for c in nxt.tolist():
        flats.append(game.flat(c))
    done = game.success_flat(flats)
    return game.rewards(nxt, done, own=team.approx == "baseline"), done


def run_episode(
    game: CoverageGame,
    team: AnyTeam,
    start: np.ndarray,
    epsilon: float,
    max_steps: int,
) -> tuple[int, bool]:
    """One episode from ``start``: (steps taken, goal reached).

    A team that runs whole episodes itself (:class:`learner.compiled.CompiledTeam`) is handed
    the episode; any other team is stepped here, phase by phase.
    """
    if runs_whole_episodes(team):
        return team.run_episode(start, epsilon, max_steps)
    state = start
    # A process team whose agents did not agree falls back: every UAV stays.
    rules = fallback_rules(game, team)
    for k in range(max_steps):
        actions = team.act(state, epsilon)
        nxt = rules.step_cells(state, actions)
        r, done = step_rewards(game, team, nxt)
        team.observe(r, done)
        state = nxt
        if done:
            return k + 1, True
    team.finish(state)
    return max_steps, False


def _episodes(
    game: CoverageGame,
    team: AnyTeam,
    rng: np.random.Generator,
    epsilons: list[float],
    limit: int,
) -> Iterator[tuple[int, bool]]:
    """Episodes from random starts drawn from ``rng``, one per epsilon: (steps, reached).

    A stepped team's episodes come one at a time, each as soon as it ends (so a caller
    counting them is exact when a stop signal cuts the batch); a compiled team's come as one
    batch (its kernel call is not cut, see :meth:`CompiledTeam.run_episodes`).
    """
    many = getattr(team, "run_episodes", None)
    if many is None:
        for eps in epsilons:
            yield run_episode(game, team, random_start(game, rng), eps, limit)
        return
    starts = np.stack([random_start(game, rng) for _ in epsilons])
    steps, reached = many(starts, np.array(epsilons, dtype=float), limit)
    yield from zip(steps.tolist(), reached.tolist(), strict=True)


def train(
    game: CoverageGame,
    team: AnyTeam,
    episodes: int,
    *,
    seed: int,
    first_episode: int = 0,
    max_steps: int | None = None,
    on_episode: Callable[[int, int, bool], None] | None = None,
    batch: int = 50,
) -> TrainResult:
    """Train ``team`` for ``episodes`` episodes (numbered from ``first_episode`` for epsilon).

    Args:
        game: the game.
        team: the team (stepped here, or running whole episodes itself when compiled).
        episodes: episodes to run.
        seed: the seed of the start cells' stream.
        first_episode: the first episode's number (epsilon's schedule, resumed runs).
        max_steps: the step limit (default: the scenario's ``max_steps``).
        on_episode: called with (episode, steps, reached) after each episode; with a
            compiled team it is called at the end of each batch, for every episode of it.
        batch: episodes per call of a compiled team.

    Returns:
        What the run did.
    """
    s = game.scenario
    rng = streams.rng(seed, Stream.TRAIN, first_episode)
    limit = max_steps or s.learner.max_steps
    team.set_learning(True)
    out = TrainResult()
    t0 = time.perf_counter()
    end = first_episode + episodes
    e = first_episode
    while e < end:
        # A compiled team gets up to ``batch`` episodes in one call (the starts are drawn
        # first, in the same order: the rng serves nothing else); batches end at multiples
        # of ``batch`` from the first episode, so a caller checkpointing every ``batch``
        # episodes saves the theta of exactly that episode count.
        n = min(batch, end - e)
        for steps, ok in _episodes(
            game, team, rng, [epsilon_at(s, k) for k in range(e, e + n)], limit
        ):
            out.steps_per_episode.append(steps)
            out.successes.append(ok)
            out.total_steps += steps
            if on_episode is not None:
                on_episode(e, steps, ok)
            e += 1
    out.wall_s = time.perf_counter() - t0
    paths = getattr(team, "ce_paths", None)
    if paths is not None:
        out.ce_paths = dict(paths)
    for a in team.agents:
        solver = getattr(a, "solver", None)
        if solver is not None:
            for k, v in solver.counts.items():
                out.ce_paths[k] = out.ce_paths.get(k, 0) + v
    return out


def evaluate_greedy(
    game: CoverageGame,
    team: AnyTeam,
    *,
    starts: int,
    max_steps: int,
    seed: int,
    on_start: Callable[[int, bool], None] | None = None,
) -> dict[str, float]:
    """The learned greedy policy (no exploration, no learning) from ``starts`` random starts.

    ``on_start(steps, success)`` is called after each start (a progress display).
    """
    rng = streams.rng(seed, Stream.EVALUATE)
    team.set_learning(False)
    steps = []
    ok = 0
    done = 0
    while done < starts:
        n = min(50, starts - done)
        for k, success in _episodes(game, team, rng, [0.0] * n, max_steps):
            steps.append(k)
            ok += success
            if on_start is not None:
                on_start(k, success)
        done += n
    team.set_learning(True)
    return {
        "greedy_success_rate": ok / starts,
        "greedy_mean_steps": float(np.mean(steps)),
        "greedy_starts": starts,
        "greedy_max_steps": max_steps,
    }


# ----------------------------------------------------------------------------- checkpoints
def save_policy(
    path: Path | str,
    scenario: Scenario,
    team: TrainedTeam,
    *,
    episodes_done: int,
    extra: dict | None = None,
) -> None:
    """``policy.npz``: ``theta_<name>`` per agent, the resolved scenario text and metadata."""
    meta = {
        "format": POLICY_FORMAT,
        "approx": team.approx,
        "seed": team.seed,
        "episodes_done": int(episodes_done),
        "names": list(team.game.names),
        "overlap_on": team.game.overlap_on,
        **(extra or {}),
    }
    # Any: numpy's stub types **kwds beside allow_pickle (bool), and no theta_ key is that.
    arrays: dict[str, Any] = {f"theta_{a.name}": a.theta for a in team.agents}
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp, scenario_toml=np.array(to_toml(scenario)), meta=np.array(json.dumps(meta)), **arrays
    )
    tmp.replace(path)


def save_team_policy(
    path: Path | str,
    scenario: Scenario,
    team: TrainedTeam,
    *,
    episodes_done: int,
    first_episode: int = 0,
) -> dict[str, dict[str, Any]] | None:
    """``policy.npz`` of ``team`` (:func:`save_policy`), also of a process team with a dead agent.

    A process team whose agent died (or stopped answering) saves :meth:`ProcessTeam.salvage`'s
    thetas: the survivors' current ones and the dead agent's last snapshot. Which episode each
    is from (counted from ``first_episode``, the episodes the team started with) goes into the
    policy's metadata as ``agent_thetas``.

    Returns:
        that ``agent_thetas``, or None when every agent's theta is current.

    Raises:
        learner.process_team.AgentDead: no theta of some agent was ever received.
    """
    if not isinstance(team, ProcessTeam):
        save_policy(path, scenario, team, episodes_done=episodes_done)
        return None
    if team.dead is None:
        try:
            save_policy(path, scenario, team, episodes_done=episodes_done)
            return None
        except AgentDead:
            pass  # the team now knows which agent is dead: save what it kept
    where = team.salvage().describe(first_episode)
    save_policy(path, scenario, team, episodes_done=episodes_done, extra={"agent_thetas": where})
    log.warning(
        "%s; %s keeps %s",
        team.dead,
        Path(path).name,
        ", ".join(f"{n}'s theta after {w['episodes_done']} episodes ({w['theta']})"
                  for n, w in where.items()),
    )  # fmt: skip
    return where


@dataclass
class Checkpoint:
    """A ``policy.npz`` read back.

    Attributes:
        scenario: the resolved scenario it was trained on.
        thetas: one parameter array per agent, in team order.
        meta: ``format``, ``approx``, ``seed``, ``episodes_done``, ``names``, ``overlap_on``.
    """

    scenario: Scenario
    thetas: list[np.ndarray]
    meta: dict

    @property
    def approx(self) -> str:
        """The approximation the policy was trained with."""
        return str(self.meta["approx"])


def load_policy(path: Path | str) -> Checkpoint:
    """Read a ``policy.npz``; a missing or malformed file is a one-line user error."""
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such policy file")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            text = str(z["scenario_toml"])
            thetas = [np.array(z[f"theta_{n}"]) for n in meta["names"]]
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: not a policy file ({exc})") from None
    scenario = scenario_from_dict(tomllib.loads(text), f"{path}:scenario_toml")
    return Checkpoint(scenario, thetas, meta)
