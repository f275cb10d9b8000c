"""The hardware-in-the-loop trial: the learner's discrete steps flown by emulated AR.Drones.

One discrete step, as ``docs/architecture.md`` draws it::

    filter estimates --snap--> joint state S_k --team.act--> joint action A_k
        --game.step_cells--> target cells --cell_to_m--> waypoints (cell centres, level altitude)
        --schedule_moves--> waves (paths that come too close are flown in rank order)
        --FlightLoop.fly--> PD control through the firmware until settled or timed out
    estimated poses --FOV pyramids on the floor vs the field markers--> f_i, o_i --> GR
        --team.observe--> (online update when learning) --> S_{k+1} = snap(estimates)

Episodes start from random cells (flown there from wherever the drones are); the trial takes
off from the pads first and lands at the end. The decision step goes only through the
learner's team interface (``act``, ``observe``, ``finish``, ``set_learning``), so that a
process-backed team (``learner.process_team.ProcessTeam``) can be dropped in.

API::

    team, game, info = prepare_team(scenario, policy=None, out=run.path)   # trains if no policy
    result = TrialResult()
    with FlightLoop.create(scenario, recorder) as loop:
        run_trial(loop, game, team, TrialOptions(episodes=1, learn=True), result)
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from learner.agents import Team
from learner.game import CoverageGame, coverage_counts
from learner.teamlike import TeamLike
from learner.train import epsilon_at, load_policy, random_start, save_policy, train
from scenarios import InputError, Scenario, ScenarioError, streams
from scenarios.streams import Stream
from testbed.trial.flight import FlightLoop
from testbed.trial.paths import schedule_moves

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# The flight from the pads (or the last goal) to an episode's start cells is longer than a
# one-cell step: this many step timeouts per wave.
START_TIMEOUT_STEPS = 3.0


class GameLike(Protocol):
    """What the trial needs of the game (``CoverageGame``, or one with a fallback rule)."""

    def step_cells(self, state: IntArray, actions: IntArray) -> IntArray:
        """The next joint state from ``state`` (m, 3) after ``actions`` (m,)."""
        ...


@dataclass(frozen=True)
class TrialOptions:
    """How to run the trial.

    Episodes, online learning, the episodes already learnt, and ``greedy`` (every flown decision
    is the learned policy's: epsilon 0, even while learning).
    """

    episodes: int
    learn: bool
    first_episode: int = 0
    greedy: bool = False

    def epsilon(self, s: Scenario, episode: int) -> float:
        """The exploration probability of trial episode ``episode`` (0-based).

        The training schedule's, at least ``trial.explore_epsilon``, while learning and not
        greedy; else 0.
        """
        if self.greedy or not self.learn:
            return 0.0
        return max(epsilon_at(s, self.first_episode + episode), s.trial.explore_epsilon)


@dataclass(frozen=True)
class StepRecord:
    """One discrete step: index (1-based), cells before and after, estimated poses, counts.

    ``estimate_m`` (m, 3) is where the filters put the UAVs when the step was scored (after
    the dwell); coverage and overlap are sum_i f_i and sum_i o_i from those poses, and
    ``covered_by_uav`` (m,) the f_i. ``explored`` says whether the decision was the team's
    exploratory (random joint) action; None when the team cannot tell (the baseline's
    independent learners).
    """

    k: int
    t_s: float
    cells: IntArray
    actions: IntArray
    next_cells: IntArray
    estimate_m: FloatArray
    coverage: int
    overlap: int
    reward: float
    settled: bool
    covered_by_uav: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    explored: bool | None = None
    dwelt: bool = True


@dataclass
class EpisodeRecord:
    """One episode of the trial.

    One episode: its start cells, its exploration probability and its steps, and whether
    the team goal held at the end.
    """

    episode: int
    start_cells: IntArray
    start_estimate_m: FloatArray
    steps: list[StepRecord] = field(default_factory=list)
    goal_reached: bool = False
    epsilon: float = 0.0

    def summary(self, names: tuple[str, ...] | list[str] = ()) -> dict[str, Any]:
        """The episode's entry in the trial summary.

        ``names`` (team order) key ``coverage_by_uav``, the field points each UAV covers at the
        end (from the estimates).

        ``explored_steps`` are the steps (1-based) whose decision was exploratory; null
        when the team cannot tell (the baseline).
        """
        last = self.steps[-1] if self.steps else None
        by_uav = (
            {n: int(c) for n, c in zip(names, last.covered_by_uav, strict=False)} if last else {}
        )
        unknown = any(st.explored is None for st in self.steps)
        return {
            "episode": self.episode,
            "steps": len(self.steps),
            "goal_reached": self.goal_reached,
            "start_cells": self.start_cells.tolist(),
            "final_cells": last.next_cells.tolist() if last else None,
            "coverage_by_uav": by_uav,
            "timeouts": sum(not st.settled for st in self.steps),
            "dwell_incomplete": sum(not st.dwelt for st in self.steps),
            "epsilon": self.epsilon,
            "explored_steps": None if unknown else [st.k for st in self.steps if st.explored],
        }


@dataclass
class TrialResult:
    """Filled while the trial runs, so an interrupted or crashed trial still reports."""

    episodes: list[EpisodeRecord] = field(default_factory=list)
    flight_wall_s: float = 0.0
    landed: bool = False
    started_wall: float = field(default_factory=time.perf_counter)

    @property
    def goal_reached(self) -> bool:
        """Whether there were episodes and every one reached the goal."""
        return bool(self.episodes) and all(e.goal_reached for e in self.episodes)


# ------------------------------------------------------------------------------ scenario
def check_flyable(s: Scenario, source: str) -> None:
    """Refuse (one line, :class:`scenarios.ScenarioError`) a scenario the drones cannot fly.

    The grid's waypoints inside the capture volume (the geofence) with half a hull of margin,
    the top level below the firmware's ceiling, cells wider than a hull (neighbours would
    touch), the pads inside the volume.
    """
    g, hull = s.grid, s.drone.hull_size_m
    lo = np.asarray(s.world.capture_volume.min_m)
    hi = np.asarray(s.world.capture_volume.max_m)
    half = 0.5 * hull
    x0, y0 = g.origin_m
    xs = (x0 + 0.5 * g.cell_size_m, x0 + (g.nx - 0.5) * g.cell_size_m)
    ys = (y0 + 0.5 * g.cell_size_m, y0 + (g.ny - 0.5) * g.cell_size_m)
    top = g.nz * g.level_height_m
    if (
        min(xs) - half < lo[0]
        or max(xs) + half > hi[0]
        or min(ys) - half < lo[1]
        or max(ys) + half > hi[1]
    ):
        raise ScenarioError(
            source,
            "world.capture_volume",
            f"cell centres span x {xs[0]:.2f}..{xs[1]:.2f} m, y {ys[0]:.2f}..{ys[1]:.2f} m; "
            f"expected them at least half a hull ({half:.3f} m) inside the capture volume "
            f"{lo.tolist()} to {hi.tolist()}",
        )
    if top + s.drone.hull_height_m > hi[2]:
        raise ScenarioError(
            source,
            "world.capture_volume",
            f"the top level flies at {top:.2f} m; expected the capture volume's top "
            f"({hi[2]} m) above it by a hull height ({s.drone.hull_height_m} m)",
        )
    if top >= s.firmware.altitude_max_m:
        raise ScenarioError(
            source,
            "firmware.altitude_max_m",
            f"{s.firmware.altitude_max_m} m is not above the top level ({g.nz} levels of "
            f"{g.level_height_m} m = {top:.2f} m); expected a higher ceiling or lower levels",
        )
    if g.cell_size_m <= hull:
        raise ScenarioError(
            source,
            "grid.cell_size_m",
            f"{g.cell_size_m} m; expected more than the hull size {hull} m (drones in "
            "neighbouring cells would touch)",
        )
    for k, u in enumerate(s.uavs):
        if u.pad_m is not None and not (
            lo[0] + half <= u.pad_m[0] <= hi[0] - half
            and lo[1] + half <= u.pad_m[1] <= hi[1] - half
        ):
            raise ScenarioError(
                source,
                f"uavs[{k}].pad_m",
                f"{list(u.pad_m)}; expected a pad inside the capture volume {lo.tolist()} to "
                f"{hi.tolist()}",
            )


# ---------------------------------------------------------------------------------- team
def check_policy_fits(scenario: Scenario, policy_scenario: Scenario, path: Path) -> None:
    """A policy flies a scenario only with the same UAVs (names, team order) and grid."""
    names = [u.name for u in scenario.uavs]
    theirs = [u.name for u in policy_scenario.uavs]
    if names != theirs:
        raise InputError(f"{path}: a policy for UAVs {theirs}; the scenario flies {names}")
    g, h = scenario.grid, policy_scenario.grid
    if (g.nx, g.ny, g.nz) != (h.nx, h.ny, h.nz):
        raise InputError(
            f"{path}: a policy for a {h.nx} x {h.ny} x {h.nz} grid; the scenario's grid is "
            f"{g.nx} x {g.ny} x {g.nz}"
        )


def prepare_team(
    scenario: Scenario,
    policy: Path | None,
    out: Path,
    *,
    on_episode: Callable[[int, int, bool], None] | None = None,
) -> tuple[Team, CoverageGame, dict[str, Any]]:
    """The team that flies: loaded from ``policy``, or trained on the discrete game first.

    Without a policy, trains ``trial.train_episodes`` episodes (seconds, no physics) and saves
    ``out/policy.npz``. Returns (team, game, facts for the summary).
    """
    game = CoverageGame(scenario)
    if policy is not None:
        ck = load_policy(policy)
        check_policy_fits(scenario, ck.scenario, policy)
        try:
            team = Team(game, ck.approx, scenario.seed, thetas=ck.thetas)
        except ValueError as exc:
            raise InputError(f"{policy}: does not fit the scenario ({exc})") from None
        done = int(ck.meta.get("episodes_done", 0))
        return team, game, {"policy": str(policy), "trained_episodes": 0, "episodes_done": done}
    team = Team(game, None, scenario.seed)
    episodes = scenario.trial.train_episodes
    t0 = time.perf_counter()
    path = out / "policy.npz"
    trained = [0]

    def counted(e: int, steps: int, ok: bool) -> None:
        trained[0] = e + 1
        if on_episode is not None:
            on_episode(e, steps, ok)

    try:
        res = (
            train(game, team, episodes, seed=scenario.seed, on_episode=counted)
            if episodes
            else None
        )
    except BaseException:
        # Interrupted while training: what was learned so far is kept, and how far it got.
        save_policy(path, scenario, team, episodes_done=trained[0])
        raise
    save_policy(path, scenario, team, episodes_done=episodes)
    info: dict[str, Any] = {
        "policy": path.name,
        "trained_episodes": episodes,
        "episodes_done": episodes,
        "train_wall_s": time.perf_counter() - t0,
    }
    if res is not None:
        tail = res.steps_per_episode[-50:]
        info["train_last50_mean_steps"] = float(np.mean(tail))
    return team, game, info


# ---------------------------------------------------------------------------------- steps
def counts_from_estimates(
    game: CoverageGame, positions_m: FloatArray
) -> tuple[IntArray, IntArray, NDArray[np.bool_]]:
    """f_i, o_i and the (m, P) cover mask of the field from estimated poses (eqs. 1 and 6)."""
    over = game.cell_points_m if game.overlap_on == "cells" else None
    return coverage_counts(positions_m, game.points_m, game.tan_half, overlap_points_m=over)


def rewards_from_counts(
    game: CoverageGame, team: TeamLike, f: IntArray, o: IntArray
) -> tuple[FloatArray | float, bool]:
    """GR (eq. 7) and the goal flag; the baseline's own rewards for a baseline team."""
    done = bool(f.sum() >= game.fb and o.sum() <= 0)
    if team.approx == "baseline":
        pen = game.scenario.learner.baseline_overlap_penalty
        return game.reward * f / max(game.n_points, 1) - pen * o, done
    return (game.reward if done else 0.0), done


def clearance_m(scenario: Scenario) -> float:
    """How close two moving paths may come: ``world.min_separation_m`` plus the hull size."""
    return scenario.world.min_separation_m + scenario.drone.hull_size_m


def fly_moves(
    loop: FlightLoop,
    game: CoverageGame,
    start_m: FloatArray,
    goal_m: FloatArray,
    timeout_s: float,
) -> bool:
    """Fly ``start_m`` -> ``goal_m`` (m, 3) in safe waves; True when every wave settled."""
    s = game.scenario
    waves = schedule_moves(
        start_m,
        goal_m,
        game.rank_order,
        clearance_m(s),
        game.names,
        game.geo.cell_to_m(game.cells),
        floor_m=s.drone.hull_size_m,
        split_vertical=True,
    )
    if not waves:
        return loop.fly(goal_m, timeout_s).settled
    ok = True
    cur = np.asarray(start_m, dtype=float)
    for wave in waves:
        # Each wave's drones follow references along the straight paths it was planned on.
        ok = loop.fly(wave.targets, timeout_s, start_m=cur).settled and ok
        cur = wave.targets
    return ok


def where_drones_are(loop: FlightLoop) -> FloatArray:
    """(m, 3) m: where to plan each drone's next path from.

    (m, 3) m: each drone's waypoint when its estimate is within twice the settle
    tolerance of it (a settled drone: planning from the exact cell centre keeps the paths'
    clearances from flipping with centimetres of error), else its estimate.
    """
    est = loop.estimate
    far = np.linalg.norm(est.position_m - loop.waypoints, axis=1) > (
        2.0 * loop.s.trial.settle_position_tol_m
    )
    use_estimate = est.valid & far
    return np.where(use_estimate[:, None], est.position_m, loop.waypoints)


def fly_to_cells(loop: FlightLoop, game: CoverageGame, cells: IntArray, timeout_s: float) -> bool:
    """Every drone from where it is to the centre of its cell (m, 3), safely."""
    return fly_moves(loop, game, where_drones_are(loop), game.geo.cell_to_m(cells), timeout_s)


def land_safely(loop: FlightLoop, game: CoverageGame, max_s: float | None = None) -> bool:
    """Land every drone, none onto another.

    Land every drone; when two are over each other (floor distance under the path
    clearance), first fly all back over their pads in safe waves, so that none lands onto
    another. True when all are down within ``max_s`` of landing.
    """
    pos = where_drones_are(loop)
    a, b = np.triu_indices(len(pos), 1)
    floor_gap = np.linalg.norm(pos[a, :2] - pos[b, :2], axis=1)
    if floor_gap.size and floor_gap.min() < clearance_m(game.scenario):
        log.info("drones over each other: back over the pads before landing")
        fly_moves(
            loop, game, pos, loop.home_m, START_TIMEOUT_STEPS * game.scenario.trial.step_timeout_s
        )
    return loop.land(max_s)


def dwell(loop: FlightLoop, dwell_s: float, max_s: float) -> bool:
    """Hold the waypoints until every drone has settled for ``dwell_s``.

    Hold the waypoints until every drone has stayed within the ``[trial]`` settle
    tolerances for ``dwell_s`` seconds without a break (as a lab reads its cameras once the
    team hovers); True when that happened within ``max_s`` seconds of simulation.
    """
    if dwell_s <= 0.0:
        return True
    tick_s = 1.0 / loop.s.controller.rate_hz
    t0 = loop.t_s
    since = t0 if loop.settled() else None
    while loop.t_s - t0 < max_s:
        loop.run_for(tick_s)
        if not loop.settled():
            since = None
        elif since is None:
            since = loop.t_s
        elif loop.t_s - since >= dwell_s - 1e-9:
            return True
    return False


def decision_explored(team: TeamLike) -> bool | None:
    """Whether the team's last decision was exploratory.

    Whether the team's last decision was its exploratory (random joint) action, from the
    agents' decision paths (in-process agents, or the agent processes' last replies); None
    when the team cannot tell (the baseline's independent learners explore each on its own).
    """
    if team.approx == "baseline":
        return None
    paths = getattr(team, "last_paths", None)
    if paths is None:
        agents = getattr(team, "agents", None)
        if not agents:
            return None
        paths = [getattr(a, "last_path", None) for a in agents]
    values = list(paths.values()) if isinstance(paths, dict) else list(paths)
    if not values or any(p is None for p in values):
        return None
    return any(p == "explore" for p in values)


def discrete_step(
    loop: FlightLoop,
    game: CoverageGame,
    rules: GameLike,
    team: TeamLike,
    k: int,
    epsilon: float,
    episode: int,
) -> StepRecord:
    """One decision, its flight and its reward (see the module doc)."""
    est = loop.estimate.position_m
    cells = game.geo.snap(est)
    t_decide = loop.t_s
    actions = np.asarray(team.act(cells, epsilon), dtype=np.int64)
    explored = decision_explored(team) if epsilon > 0.0 else False
    targets = np.asarray(rules.step_cells(cells, actions), dtype=np.int64)
    goal = game.geo.cell_to_m(targets)
    moving = (targets != cells).any(axis=1)
    # A drone that stays holds its cell centre; a moving one flies from where it is.
    start = np.where(moving[:, None], where_drones_are(loop), goal)
    tr = game.scenario.trial
    settled = fly_moves(loop, game, start, goal, tr.step_timeout_s)
    # Scored as a lab reads its cameras: after the team has hovered settled for the dwell.
    dwelt = dwell(loop, tr.dwell_s, tr.step_timeout_s) if settled else False
    reached = np.array(loop.estimate.position_m)
    f, o, _ = counts_from_estimates(game, reached)
    reward, done = rewards_from_counts(game, team, f, o)
    next_cells = game.geo.snap(reached)
    team.observe(reward, done)
    gr = float(np.sum(reward)) / (game.m if np.ndim(reward) else 1)
    loop.recorder.record_decision(
        t_decide, k, cells, actions, next_cells, gr, int(f.sum()), int(o.sum()),
        episode=episode, uavs=game.names,
    )  # fmt: skip
    return StepRecord(
        k, loop.t_s, cells, actions, next_cells, reached, int(f.sum()), int(o.sum()), gr, settled,
        covered_by_uav=np.asarray(f, dtype=np.int64), explored=explored, dwelt=dwelt,
    )  # fmt: skip


def run_trial(
    loop: FlightLoop,
    game: CoverageGame,
    team: TeamLike,
    options: TrialOptions,
    result: TrialResult,
    *,
    rules: GameLike | None = None,
    on_step: Callable[[EpisodeRecord, StepRecord], None] | None = None,
) -> TrialResult:
    """Take off, fly ``options.episodes`` episodes, land; fills ``result`` as it goes.

    Raises :class:`testbed.trial.flight.DroneCrashError` on a crash (the caller lands the rest)
    and lets KeyboardInterrupt / ``testbed.runs.Interrupted`` through.
    """
    s = game.scenario
    rules = game if rules is None else rules
    rng = streams.rng(s.seed, Stream.TRIAL_STARTS)
    team.set_learning(options.learn)
    t0 = result.started_wall = time.perf_counter()
    try:
        loop.takeoff()
        for e in range(options.episodes):
            epsilon = options.epsilon(s, e)
            start = random_start(game, rng)
            fly_to_cells(loop, game, start, START_TIMEOUT_STEPS * s.trial.step_timeout_s)
            rec = EpisodeRecord(e, start, np.array(loop.estimate.position_m), epsilon=epsilon)
            result.episodes.append(rec)
            for k in range(1, s.trial.max_steps + 1):
                step = discrete_step(loop, game, rules, team, k, epsilon, e)
                rec.steps.append(step)
                rec.goal_reached = step.coverage >= game.fb and step.overlap == 0
                if on_step is not None:
                    on_step(rec, step)
                if rec.goal_reached:
                    break
            else:
                team.finish(game.geo.snap(loop.estimate.position_m))
            log.info(
                "episode %d: %d steps, goal %s", e, len(rec.steps), "reached" if rec.goal_reached
                else "not reached",
            )  # fmt: skip
        result.landed = land_safely(loop, game)
    finally:
        result.flight_wall_s = time.perf_counter() - t0
    return result


def _explored_total(result: TrialResult) -> int | None:
    """Exploratory decisions flown over the trial; None when the team cannot tell."""
    steps = [st for e in result.episodes for st in e.steps]
    if any(st.explored is None for st in steps):
        return None
    return sum(bool(st.explored) for st in steps)


def trial_figures(loop: FlightLoop, result: TrialResult) -> dict[str, Any]:
    """The summary's figures of a (possibly unfinished) trial."""
    sim = loop.t_s
    wall = result.flight_wall_s or time.perf_counter() - result.started_wall
    return {
        "goal_reached": result.goal_reached,
        "landed": result.landed,
        "episodes": [e.summary(loop.names) for e in result.episodes],
        "explored_decisions": _explored_total(result),
        "sim_time_s": sim,
        "flight_wall_s": wall,
        "real_time_factor": sim / wall if wall > 0 else math.nan,
        # tracking_rmse_m is tracking_rmse_settled_m (kept under its first name).
        "tracking_rmse_m": loop.tracking_rmse_m(),
        **loop.flight_figures(),
        "estimate_rmse_m": loop.estimate_rmse_m(),
        "min_separation_m": loop.min_separation_m,
        "mocap": loop.mocap_counts(),
        "link": loop.link_counts(),
        # The plant's kind and its own figures (on ROS: the mocap-to-command latency).
        **loop.plant.figures(),
    }
