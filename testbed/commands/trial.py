"""``testbed trial``: the hardware-in-the-loop trial.

``testbed trial SCENARIO [--policy FILE] [--episodes N] [--learn | --no-learn] [--greedy]
[--gui] [--seed S] [--out DIR] [--quiet] [--bag-format F] [--live [PORT]]``: the
hardware-in-the-loop trial.

Two (or more) emulated AR.Drones take off from their pads, fly each episode from random
cells, and cover the field as the CE-Q team decides, through the PD controllers, the mocap
emulator and the Kalman filters (:mod:`testbed.trial.session`, :mod:`testbed.trial.run`). Without ``--policy`` the team is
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
import sys
from pathlib import Path
from typing import Any

from learner.coverability import cover_check, log_cover
from learner.game import CoverageGame
from learner.process_team import AGENT_MODES
from scenarios import InputError, Scenario, load_scenario, with_overrides
from testbed.commands._common import add_agents, add_out, add_quiet, add_seed
from testbed.live.server import LiveServer, add_live, start_live
from testbed.recorder import add_bag_format
from testbed.runs import RunFolder, open_run
from testbed.trial.plant import Plant
from testbed.trial.run import check_flyable
from testbed.trial.session import SUMMARY_KEYS as SESSION_KEYS
from testbed.trial.session import SessionSetup, run_session

NAME = "trial"
HELP = (
    "hardware-in-the-loop trial: the CE-Q team flies emulated AR.Drones with mocap and PD control"
)
EXIT_CRASH = 1
#: The keys of the summary this command writes (its session's), read by ``testbed sweep``.
SUMMARY_KEYS = SESSION_KEYS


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
    """The trial itself, once every input is checked (:func:`testbed.trial.session.run_session`)."""
    setup = SessionSetup(
        scenario,
        args.policy,
        learn=scenario.trial.learn_online if args.learn is None else bool(args.learn),
        greedy=bool(getattr(args, "greedy", False)),
        cover=cover,
        gui=args.gui,
        bag_format=args.bag_format,
        quiet=args.quiet,
    )
    with open_run(args.out, NAME, scenario) as run_folder:
        end = run_session(run_folder, setup, plant, live, announce=_announce)
        _report(run_folder, args.quiet)
    return 0 if end.stop is None else EXIT_CRASH


def _announce(line: str) -> None:
    print(line, flush=True)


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
