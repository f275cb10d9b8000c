"""One trial run in a run folder: plant, recorder, summary, landing after a stop, policy saved.

:func:`run_session` is ``testbed trial`` once every input is checked: the team trained (or
loaded), the drones flown over the simulated lab or a ROS plant while the bag records, and
the summary (:data:`SUMMARY_KEYS`) and plots written whatever ends the trial. A stop (a
crash, a dead agent, no safe path, a safety stop, a lost plant, a full disk) fails the run
folder with its reason and lands what can land; an interruption lands the drones and
propagates. The command (:mod:`testbed.commands.trial`) parses and checks the arguments and
turns the outcome into an exit status.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from learner.game import CoverageGame
from learner.process_team import (
    AgentDead,
    closing_team,
    fallback_rules,
    in_agents_mode,
    team_summary,
)
from learner.train import save_team_policy
from mocap.bags import DiskFullError
from scenarios import Scenario
from testbed.live.server import LiveServer, LiveView
from testbed.progress import bar
from testbed.recorder import open_recorder
from testbed.runs import DISK_FULL, Interrupted, RunFolder
from testbed.summary_keys import SummaryKeys
from testbed.trial.flight import DroneCrashError, FlightLoop
from testbed.trial.paths import NoSafePathError
from testbed.trial.plant import Plant, PlantLostError, SafetyStopError
from testbed.trial.plots import plot_all
from testbed.trial.run import (
    EpisodeRecord,
    StepRecord,
    TrialOptions,
    TrialResult,
    land_safely,
    prepare_team,
    run_trial,
    trial_figures,
)

# Simulated seconds of landing after an interruption ("keep simulating for a moment"; drones
# over each other first fly back over their pads).
INTERRUPT_LANDING_S = 6.0
LEARNED_POLICY = "policy_after_trial.npz"
log = logging.getLogger(__name__)

#: The keys of a trial's ``summary.json`` (besides the run folder's own).
SUMMARY_KEYS = SummaryKeys.of(
    always=(
        # The session's own, and the field check's (learner.coverability.cover_check).
        "seed", "learn", "greedy", "goal_reached", "episodes", "episodes_flown",
        "cover_searched",
        # The team's (testbed.trial.run.prepare_team, learner.process_team.team_summary).
        "policy", "trained_episodes", "episodes_done", "agents_mode", "bag",
        # The flight's (testbed.trial.run.trial_figures; plant: the plant's kind).
        "landed", "explored_decisions", "sim_time_s", "flight_wall_s", "real_time_factor",
        "tracking_rmse_m", "tracking_rmse_flight_m", "tracking_rmse_settled_m",
        "max_tilt_deg", "max_speed_m_s", "max_climb_m_s", "estimate_rmse_m",
        "min_separation_m", "mocap", "link", "plant",
    ),
    sometimes=(
        # The field check's figures when it searched (cover_searched).
        "cover_configurations", "fewer_uavs_can_cover", "min_team_size", "solo_cover_cells",
        "solo_cover_configurations", "idle_uav_configurations",
        # Trained here, not loaded with --policy.
        "train_wall_s", "train_last50_mean_steps",
        # Learning online (the learned policy saved); a dead agent's salvage.
        "policy_after_trial", "agent_thetas",
        # A full disk; --live.
        "disk_full", "live",
        # --agents processes (learner.process_team.team_summary).
        "agent_rounds", "agent_fallbacks", "agent_fallback_reasons", "agent_bootstrap_failures",
        # --plant ros (testbed.ros.plant.RosPlant.figures).
        "use_sim_time", "latency_ms_p50", "latency_ms_p99", "latency_periods_p99",
        "latency_samples", "messages_received", "safety_events",
        # --plant ros --dry-run (the command's dry run: no flight).
        "dry_run", "checks", "checks_failed",
    ),
)  # fmt: skip


@dataclass(frozen=True)
class SessionSetup:
    """What one trial flies, every input already checked.

    Attributes:
        scenario: the resolved scenario (flags applied, :func:`testbed.trial.run.check_flyable`).
        policy: the policy file to fly, or None to train first (``trial.train_episodes``).
        learn: update the policy online from the flown steps.
        greedy: fly the learned policy only (epsilon 0).
        cover: the field check's figures (:func:`learner.coverability.cover_check`).
        gui: the PyBullet window (simulated plant only).
        bag_format: the bag's format (None: the scenario's).
        quiet: no progress display.
    """

    scenario: Scenario
    policy: Path | None
    learn: bool
    greedy: bool
    cover: Mapping[str, Any]
    gui: bool = False
    bag_format: str | None = None
    quiet: bool = True


@dataclass(frozen=True)
class SessionEnd:
    """How a trial ended when no exception escaped it.

    Attributes:
        stop: the reason a stop failed the run folder with (``crash: ...``, ``safety: ...``,
            ``disk full``, ...), or None when every planned episode was flown.
    """

    stop: str | None = None


def _progress(
    quiet: bool, episodes: int
) -> tuple[Any, Callable[[EpisodeRecord, StepRecord], None]]:
    """A bar over episodes showing episode, step, coverage and overlap."""
    pbar = bar(episodes, desc="trial", quiet=quiet)
    done = [0]

    def on_step(ep: EpisodeRecord, st: StepRecord) -> None:
        pbar.set_postfix(episode=ep.episode, step=st.k, coverage=st.coverage, overlap=st.overlap)
        finished = ep.episode + (1 if ep.goal_reached else 0)
        if finished > done[0]:
            pbar.update(finished - done[0])
            done[0] = finished

    return pbar, on_step


def _start(run_folder: RunFolder, setup: SessionSetup) -> tuple[Any, CoverageGame, TrialOptions]:
    """The summary's first keys and the team that flies (trained or loaded); the options."""
    scenario = setup.scenario
    summary = run_folder.summary
    summary.update(seed=scenario.seed, learn=setup.learn, greedy=setup.greedy, goal_reached=False)
    summary.update(episodes=[], **setup.cover)
    trained, game, info = prepare_team(scenario, setup.policy, run_folder.path)
    # Trained (or loaded) in-process; flown by agent processes with --agents processes.
    team = in_agents_mode(trained, run_folder.path)
    summary.update(info)
    options = TrialOptions(
        scenario.trial.episodes,
        setup.learn,
        first_episode=int(info.get("episodes_done", 0)),
        greedy=setup.greedy,
    )
    return team, game, options


def run_session(
    run_folder: RunFolder,
    setup: SessionSetup,
    plant: Plant | None,
    live: LiveServer | None = None,
    *,
    announce: Callable[[str], None] = log.info,
) -> SessionEnd:
    """Fly one trial into ``run_folder`` (see the module doc).

    Args:
        run_folder: the open run folder; its summary gets :data:`SUMMARY_KEYS`.
        setup: what to fly.
        plant: a connected ROS plant, or None for the simulated lab.
        live: the Foxglove server to stream to (``--live``), or None.
        announce: gets the one line saying where the live stream is (the command prints it).

    Returns:
        How the trial ended; a stop has already failed the run folder.

    Raises:
        KeyboardInterrupt, Interrupted: after the drones landed and the summary was saved.
    """
    scenario = setup.scenario
    t_start = time.perf_counter()
    summary = run_folder.summary
    team, game, options = _start(run_folder, setup)
    result = TrialResult()
    pbar, on_step = _progress(setup.quiet, scenario.trial.episodes)
    view = None
    if live is not None:
        view = LiveView(live, scenario)
        summary["live"] = live.url
        announce(f"live: {live.url} (Foxglove: Open connection, Foxglove WebSocket)")
    stop: str | None = None
    with (
        open_recorder(run_folder.path, scenario, fmt=setup.bag_format, live=view) as rec,
        (
            FlightLoop.create(scenario, rec, gui=setup.gui)
            if plant is None
            else FlightLoop.around(scenario, plant, rec)
        ) as loop,
        closing_team(team),
    ):
        summary["bag"] = rec.path.name if rec.path is not None else None

        def checkpoint(ep: EpisodeRecord, st: StepRecord) -> None:
            on_step(ep, st)
            summary.update(trial_figures(loop, result))
            run_folder.save_summary()

        try:
            stop = _fly(run_folder, loop, game, team, options, result, checkpoint)
        finally:
            pbar.close()
            finish(run_folder, loop, result, t_start, options.episodes)
            # Whatever ended the trial (an interruption, a dead agent too), what it learned
            # is kept.
            if setup.learn:
                first = options.first_episode
                save_learned(run_folder, scenario, team, first + len(result.episodes), first)
    summary.update(team_summary(team))
    return SessionEnd(stop)


def _fly(
    run_folder: RunFolder,
    loop: FlightLoop,
    game: CoverageGame,
    team: Any,
    options: TrialOptions,
    result: TrialResult,
    on_step: Callable[[EpisodeRecord, StepRecord], None],
) -> str | None:
    """The episodes, and the landing after whatever stopped them; the stop's reason, or None.

    A stop fails ``run_folder`` with its reason and lands the drones as the stop allows (where
    they are; a lost plant is told to land, nobody answers to wait for). An interruption lands
    them safely (over their pads first) and propagates.
    """
    try:
        rules = fallback_rules(game, team)
        run_trial(loop, game, team, options, result, rules=rules, on_step=on_step)
    except DroneCrashError as crash:
        return _stopped(run_folder, f"crash: {crash}", loop, result)
    except AgentDead as dead:
        return _stopped(run_folder, f"agent: {dead}", loop, result)
    except NoSafePathError as blocked:
        return _stopped(run_folder, f"no safe path: {blocked}", loop, result)
    except SafetyStopError as stop:
        run_folder.fail(f"safety: {stop}")
        result.landed = land_after_stop(loop)
    except PlantLostError as lost:
        run_folder.fail(f"plant lost: {lost}")
        loop.plant.land()  # whoever still listens lands; nobody answers to wait for
    except DiskFullError as full:
        # As rosbag record --min-space: the bag stopped with room left to close it.
        run_folder.fail(DISK_FULL)
        run_folder.summary["disk_full"] = full.strerror
        result.landed = loop.land(ignore_crashes=True)
    except (KeyboardInterrupt, Interrupted):
        land_after_interrupt(loop, game, result)
        raise
    else:
        return None
    return run_folder.failure


def _stopped(run_folder: RunFolder, reason: str, loop: FlightLoop, result: TrialResult) -> str:
    """Fail ``run_folder`` with ``reason`` and land every drone where it is; the reason."""
    run_folder.fail(reason)
    result.landed = loop.land(ignore_crashes=True)
    return reason


def land_after_stop(loop: FlightLoop, max_s: float | None = None) -> bool:
    """Land every drone where it is after a stop; a plant lost meanwhile is logged (False).

    ``max_s``: simulated seconds of landing at most (None: the loop's default).
    """
    try:
        return loop.land(max_s, ignore_crashes=True)
    except (PlantLostError, SafetyStopError) as exc:
        log.warning("landing: %s", exc)
        loop.plant.land()
        return False


def land_after_interrupt(loop: FlightLoop, game: CoverageGame, result: TrialResult) -> None:
    """Land after an interruption, within :data:`INTERRUPT_LANDING_S` simulated seconds.

    Drones over each other fly back over their pads first; when that fails (a crash, no safe
    path, a safety stop) every drone lands where it is. ``result.landed`` says whether every
    drone landed; a plant lost meanwhile is told to land and ``result.landed`` left as it was.
    """
    try:
        result.landed = land_safely(loop, game, INTERRUPT_LANDING_S)
    except (DroneCrashError, NoSafePathError, SafetyStopError) as exc:
        log.warning("landing after the interruption: %s", exc)
        result.landed = land_after_stop(loop, INTERRUPT_LANDING_S)
    except PlantLostError as exc:
        log.warning("landing after the interruption: %s", exc)
        loop.plant.land()


def save_learned(
    run_folder: RunFolder, scenario: Scenario, team: Any, episodes_done: int, first_episode: int
) -> None:
    """Save ``policy_after_trial.npz``: the team's theta after the episodes flown.

    Also those of an interrupted or failed trial, and of a process team whose agent died (the
    survivors' current thetas, the dead agent's last snapshot; the summary's ``agent_thetas``
    says which episode each is from). ``episodes_done``: the policy's episodes in all (those
    it was loaded with, ``first_episode``, and the trial's). A failure to save is logged, never
    hides the ending.
    """
    try:
        where = save_team_policy(
            run_folder.file(LEARNED_POLICY),
            scenario,
            team,
            episodes_done=episodes_done,
            first_episode=first_episode,
        )
    except Exception:
        log.exception("%s not saved", LEARNED_POLICY)
        return
    run_folder.summary["policy_after_trial"] = LEARNED_POLICY
    if where is not None:
        run_folder.summary["agent_thetas"] = where


def finish(
    run_folder: RunFolder, loop: FlightLoop, result: TrialResult, t_start: float, planned: int
) -> None:
    """The summary's figures and the plots, whatever ended the trial.

    No plots on a full disk: the room left is the summary's. The goal is reached only when
    all ``planned`` episodes were flown and each reached it. ``t_start``: the trial's start
    (``time.perf_counter``, s), for ``wall_s``.
    """
    summary = run_folder.summary
    summary.update(trial_figures(loop, result))
    summary["goal_reached"] = bool(summary["goal_reached"]) and len(result.episodes) == planned
    summary["episodes_flown"] = len(result.episodes)
    summary["wall_s"] = time.perf_counter() - t_start
    run_folder.save_summary()
    if run_folder.failure == DISK_FULL:
        return
    try:
        plot_all(run_folder.path, loop, result)
    except Exception:  # a plot must never hide how the trial ended
        log.exception("plots failed")
