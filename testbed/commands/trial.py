"""``testbed trial``: the hardware-in-the-loop trial.

``testbed trial SCENARIO [--policy FILE] [--episodes N] [--learn | --no-learn] [--greedy]
[--gui] [--seed S] [--out DIR] [--quiet] [--bag-format F] [--live [PORT]]``: the
hardware-in-the-loop trial.

Two (or more) emulated AR.Drones take off from their pads, fly each episode from random
cells, and cover the field as the CE-Q team decides, through the PD controllers, the mocap
emulator and the Kalman filters (:mod:`testbed.trial.run`). Without ``--policy`` the team is
first trained on the discrete game (``trial.train_episodes``) and saved as ``policy.npz``.
The field check (:func:`learner.coverability.cover_check`) runs first: a field no
configuration covers is refused, one that fewer UAVs than the team cover is warned about in
one line, and the summary carries the check's figures. While learning online the team
explores with probability at least ``trial.explore_epsilon`` (each episode's ``epsilon``
and ``explored_steps`` in the summary); ``--greedy`` flies the learned policy only.

Writes into DIR: ``summary.json``, the bag (``trial.mcap`` folder, or ``trial.bag`` /
sqlite3), ``footprints.png``, ``trajectories.png``, ``tracking_error.png``,
``scenario.toml``, ``policy.npz`` (trained here) and, after online learning,
``policy_after_trial.npz``. Exit status 0 when the trial completed (goal reached or not:
see ``goal_reached``), 1 after a crash (or a dead agent, or when no safe path exists), 2 for
a bad flag or scenario, 130 when interrupted. Drones over each other fly back over their
pads before they land (at the end and after an interruption).

``--live [PORT]`` streams the trial to Foxglove while it flies (:mod:`testbed.live.server`;
default port 8765; a busy port: one line, exit 2, before any work).

``--plant ros [--topics MAP.toml] [--root-namespace] [--dry-run]``: the same trial, but the
plant is the ROS graph at ``ROS_MASTER_URI`` (:mod:`testbed.ros.plant`): poses from the
mocap topics, commands and requests out on ardrone_autonomy's topics, time from the wall
clock or ``/clock`` (``/use_sim_time``); against ``testbed serve`` a rehearsal, on a lab's
master the lab's drones. Before any command the graph is checked (no master, a topic missing
or of the wrong type, a body not seen on the mocap: one line, exit 2). Safety
(:mod:`testbed.ros.safety`) ends the trial as failed (exit 1) and lands every drone; so does
a plant that stops answering. ``--dry-run`` checks every topic, type and rate without
sending anything, prints one line per check and exits (2 when one fails).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from learner.coverability import cover_check, log_cover
from learner.game import CoverageGame
from learner.process_team import (
    AGENT_MODES,
    AgentDead,
    closing_team,
    fallback_rules,
    in_agents_mode,
    team_summary,
)
from learner.train import save_policy
from mocap.bags import DiskFullError
from scenarios import InputError, Scenario, load_scenario, with_overrides
from testbed.commands._common import add_agents, add_out, add_quiet, add_seed
from testbed.live.server import LiveServer, LiveView, add_live, start_live
from testbed.progress import bar
from testbed.recorder import add_bag_format, open_recorder
from testbed.runs import DISK_FULL, Interrupted, RunFolder, open_run
from testbed.trial.flight import DroneCrashError, FlightLoop
from testbed.trial.paths import NoSafePathError
from testbed.trial.plant import Plant, PlantLostError, SafetyStopError
from testbed.trial.plots import plot_all
from testbed.trial.run import (
    EpisodeRecord,
    StepRecord,
    TrialOptions,
    TrialResult,
    check_flyable,
    land_safely,
    prepare_team,
    run_trial,
    trial_figures,
)

NAME = "trial"
HELP = (
    "hardware-in-the-loop trial: the CE-Q team flies emulated AR.Drones with mocap and PD control"
)
EXIT_CRASH = 1
# Simulated seconds of landing after an interruption ("keep simulating for a moment"; drones
# over each other first fly back over their pads).
INTERRUPT_LANDING_S = 6.0
log = logging.getLogger(__name__)


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {value}")
    return value


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    parser.add_argument(
        "--policy", type=Path, default=None, help="policy.npz to fly (default: train first)"
    )
    parser.add_argument(
        "--episodes", type=_positive, default=None, help="episodes (default: trial.episodes)"
    )
    learn = parser.add_mutually_exclusive_group()
    learn.add_argument(
        "--learn", dest="learn", action="store_true", default=None,
        help="update the policy online from the flown steps (default: trial.learn_online)",
    )  # fmt: skip
    learn.add_argument(
        "--no-learn", dest="learn", action="store_false", help="no online updates; fly greedily"
    )
    parser.add_argument(
        "--greedy", action="store_true",
        help="fly the learned policy only (epsilon 0, no exploratory decisions), learning or not",
    )  # fmt: skip
    parser.add_argument("--gui", action="store_true", help="PyBullet GUI, paced to real time")
    _register_plant(parser)
    add_agents(parser, AGENT_MODES)
    add_seed(parser)
    add_out(parser)
    add_quiet(parser)
    add_bag_format(parser)
    add_live(parser)


def _register_plant(parser: argparse.ArgumentParser) -> None:
    """``--plant``, and the ROS plant's flags (the topic map as ``testbed serve`` takes it)."""
    parser.add_argument(
        "--plant", choices=("sim", "ros"), default="sim",
        help="sim: the simulated lab in-process (default); ros: the drones on ROS_MASTER_URI's "
        "graph (testbed serve, or a lab's ardrone_autonomy and vrpn_client_ros)",
    )  # fmt: skip
    parser.add_argument(
        "--topics", type=Path, default=None, metavar="MAP.toml",
        help="with --plant ros: topic map (the format replay and serve take)",
    )  # fmt: skip
    parser.add_argument(
        "--root-namespace", action="store_true",
        help="with --plant ros: one drone in ardrone_autonomy's root namespace (/cmd_vel, ...)",
    )  # fmt: skip
    parser.add_argument(
        "--dry-run", action="store_true",
        help="with --plant ros: check every topic, type and rate, send nothing, report and exit",
    )  # fmt: skip


def _ros_topics(args: argparse.Namespace, scenario: Scenario) -> Any:
    """The ROS plant's topics (None with ``--plant sim``); refuses ROS flags without it."""
    if getattr(args, "plant", "sim") != "ros":
        for flag, given in (
            ("--dry-run", args.dry_run),
            ("--topics", args.topics is not None),
            ("--root-namespace", args.root_namespace),
        ):
            if given:
                raise InputError(f"{flag}: a flag of the ROS plant; expected --plant ros with it")
        return None
    if args.gui:
        raise InputError("--gui: the simulated lab's window; expected no --gui with --plant ros")
    from testbed.ros.topics import driver_topics, resolve_topic_map

    tmap = resolve_topic_map(scenario, args.topics)
    names = [u.name for u in scenario.uavs]
    root_namespace = bool(args.root_namespace or scenario.ros.root_namespace)
    return driver_topics(tmap, names, root_namespace=root_namespace)


def _dry_run(args: argparse.Namespace, scenario: Scenario, topics: Any) -> int:
    """``--dry-run``: every check on one line, into the summary; exit 2 when one fails."""
    from testbed.ros.plant import DRY_RUN_S, dry_run

    with open_run(args.out, NAME, scenario) as run_folder:
        checks = dry_run(scenario, topics, DRY_RUN_S)
        failed = [c for c in checks if not c.ok]
        run_folder.summary.update(
            dry_run=True,
            plant="ros",
            checks=[c.as_dict() for c in checks],
            checks_failed=len(failed),
        )
        for c in checks:
            print(c.line())
        if failed:
            run_folder.fail(f"dry run: {len(failed)} of {len(checks)} checks failed")
        print(f"run folder: {run_folder.path}")
    return 2 if failed else 0


def resolve(args: argparse.Namespace) -> Scenario:
    """The scenario with ``--seed`` and ``--episodes`` applied; refuses bad flags in one line."""
    s = load_scenario(args.scenario)
    overrides: dict[str, Any] = {}
    if args.seed is not None:
        if args.seed < 0:
            raise InputError(f"--seed: {args.seed}; expected a whole number >= 0")
        overrides["seed"] = args.seed
    if args.episodes is not None:
        overrides["trial.episodes"] = args.episodes
    if getattr(args, "agents", None) is not None:
        overrides["agents.mode"] = args.agents
    if overrides:
        s = with_overrides(s, overrides, f"{args.scenario} with flags")
    check_flyable(s, str(args.scenario))
    if args.policy is not None and not args.policy.is_file():
        raise InputError(f"--policy: {args.policy}: no such policy file")
    return s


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


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    scenario = resolve(args)
    topics = _ros_topics(args, scenario)
    if topics is not None and args.dry_run:
        return _dry_run(args, scenario, topics)
    # --live: the port is taken (or refused in one line, exit 2) before any work.
    live = start_live(args.live) if getattr(args, "live", None) is not None else None
    try:
        plant: Plant | None = None
        if topics is not None:
            from testbed.ros.plant import connect

            # Before any work: the graph checked, every drone heard (one line, exit 2, else).
            plant = connect(scenario, topics)
        # The field check before any work: refuses an uncoverable field, warns when fewer
        # UAVs than the team can cover it.
        cover = cover_check(CoverageGame(scenario), str(args.scenario))
        log_cover(cover, len(scenario.uavs), str(args.scenario))
        return _run(args, scenario, plant, cover, live)
    finally:
        if live is not None:
            live.stop()


def _run(
    args: argparse.Namespace,
    scenario: Scenario,
    plant: Plant | None,
    cover: dict[str, Any],
    live: LiveServer | None,
) -> int:
    """The trial itself, once every input is checked (see the module doc)."""
    learn = scenario.trial.learn_online if args.learn is None else bool(args.learn)
    greedy = bool(getattr(args, "greedy", False))
    t_start = time.perf_counter()
    status = 0
    with open_run(args.out, NAME, scenario) as run_folder:
        summary = run_folder.summary
        summary.update(seed=scenario.seed, learn=learn, greedy=greedy, goal_reached=False)
        summary.update(episodes=[], **cover)
        trained, game, info = prepare_team(scenario, args.policy, run_folder.path)
        # Trained (or loaded) in-process; flown by agent processes with --agents processes.
        team = in_agents_mode(trained, run_folder.path)
        summary.update(info)
        result = TrialResult()
        pbar, on_step = _progress(args.quiet, scenario.trial.episodes)
        options = TrialOptions(
            scenario.trial.episodes,
            learn,
            first_episode=int(info.get("episodes_done", 0)),
            greedy=greedy,
        )
        view = None
        if live is not None:
            view = LiveView(live, scenario)
            summary["live"] = live.url
            print(f"live: {live.url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
        with (
            open_recorder(run_folder.path, scenario, fmt=args.bag_format, live=view) as rec,
            (
                FlightLoop.create(scenario, rec, gui=args.gui)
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
                rules = fallback_rules(game, team)
                run_trial(loop, game, team, options, result, rules=rules, on_step=checkpoint)
            except DroneCrashError as crash:
                run_folder.fail(f"crash: {crash}")
                result.landed = loop.land(ignore_crashes=True)
                status = EXIT_CRASH
            except AgentDead as dead:
                run_folder.fail(f"agent: {dead}")
                result.landed = loop.land(ignore_crashes=True)
                status = EXIT_CRASH
            except NoSafePathError as blocked:
                run_folder.fail(f"no safe path: {blocked}")
                result.landed = loop.land(ignore_crashes=True)
                status = EXIT_CRASH
            except SafetyStopError as stop:
                run_folder.fail(f"safety: {stop}")
                result.landed = _land_after_stop(loop)
                status = EXIT_CRASH
            except PlantLostError as lost:
                run_folder.fail(f"plant lost: {lost}")
                loop.plant.land()  # whoever still listens lands; nobody answers to wait for
                status = EXIT_CRASH
            except DiskFullError as full:
                # As rosbag record --min-space: the bag stopped with room left to close it.
                run_folder.fail(DISK_FULL)
                summary["disk_full"] = full.strerror
                result.landed = loop.land(ignore_crashes=True)
                status = EXIT_CRASH
            except (KeyboardInterrupt, Interrupted):
                try:
                    result.landed = land_safely(loop, game, INTERRUPT_LANDING_S)
                except (DroneCrashError, NoSafePathError, SafetyStopError) as exc:
                    log.warning("landing after the interruption: %s", exc)
                    result.landed = _land_after_stop(loop, INTERRUPT_LANDING_S)
                except PlantLostError as exc:
                    log.warning("landing after the interruption: %s", exc)
                    loop.plant.land()
                raise
            finally:
                pbar.close()
                _finish(run_folder, loop, result, t_start, options.episodes)
                # Whatever ended the trial (an interruption too), what it learned is kept.
                if learn and getattr(team, "dead", None) is None:  # a dead agent's is gone
                    _save_learned(run_folder, scenario, team, options, result)
        summary.update(team_summary(team))
        _report(run_folder, args.quiet)
    return status


def _land_after_stop(loop: FlightLoop, max_s: float | None = None) -> bool:
    """Land every drone where it is after a stop; a plant lost meanwhile is logged (False)."""
    try:
        return loop.land(max_s, ignore_crashes=True)
    except (PlantLostError, SafetyStopError) as exc:
        log.warning("landing: %s", exc)
        loop.plant.land()
        return False


def _save_learned(
    run_folder: RunFolder,
    scenario: Scenario,
    team: Any,
    options: TrialOptions,
    result: TrialResult,
) -> None:
    """``policy_after_trial.npz``.

    The team's theta after the episodes flown (also those of an interrupted or failed trial); a
    failure to save is logged, never hides the ending.
    """
    try:
        save_policy(
            run_folder.path / "policy_after_trial.npz",
            scenario,
            team,
            episodes_done=options.first_episode + len(result.episodes),
        )
    except Exception:
        log.exception("policy_after_trial.npz not saved")
        return
    run_folder.summary["policy_after_trial"] = "policy_after_trial.npz"


def _finish(
    run_folder: RunFolder, loop: FlightLoop, result: TrialResult, t_start: float, planned: int
) -> None:
    """The summary's figures and the plots, whatever ended the trial.

    The summary's figures and the plots, whatever ended the trial (no plots on a full
    disk: the room left is the summary's). The goal is reached only when all ``planned``
    episodes were flown and each reached it.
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


def _report(run_folder: RunFolder, quiet: bool) -> None:
    s = run_folder.summary
    eps = s.get("episodes", [])
    steps = ", ".join(str(e["steps"]) for e in eps)
    print(
        f"trial {s.get('scenario')}: goal {'reached' if s.get('goal_reached') else 'NOT reached'}"
        f" ({len(eps)} episodes, steps {steps}); sim {s['sim_time_s']:.1f} s at "
        f"{s['real_time_factor']:.1f}x real time; tracking RMSE in flight "
        f"{s['tracking_rmse_flight_m']:.3f} m, settled {s['tracking_rmse_settled_m']:.3f} m; "
        f"min separation {s['min_separation_m']:.2f} m"
    )
    if run_folder.failure is not None:
        print(f"testbed trial: failed: {run_folder.failure}", file=sys.stderr)
    print(f"run folder: {run_folder.path}")
