"""``testbed serve``: the simulated lab on ROS 1.

``testbed serve SCENARIO [--real-time-factor X] [--topics MAP.toml] [--root-namespace]
[--duration S] [--start-master] [--sim-time] [--silence-mocap BODY@S] [--battery PERCENT]
[--ignore-takeoff BODY]
[--seed N] [--bag-format F] [--live [PORT]] [--out DIR] [--quiet]``: the simulated lab on ROS 1.

Publishes what a lab's drivers publish (vrpn_client_ros poses and /tf, ardrone_autonomy
navdata, IMU and odometry) and obeys ``cmd_vel`` and take-off/land/reset
(:mod:`testbed.ros.serve_node`; the session, checks and summary are
:mod:`testbed.ros.serve_session`'s, this module parses the arguments). It joins the master at ``ROS_MASTER_URI`` (none answering
is an error, exit 2) or, with ``--start-master``, starts a private ``roscore`` on a free port
and prints its URI. ``/use_sim_time`` true on the master when it starts (or ``--sim-time``,
which sets it): ``/clock`` is published and the world runs at ``--real-time-factor``; without
sim time the factor must be 1.

Runs until SIGINT/SIGTERM (or ``--duration`` simulated seconds), then lands every drone and
closes its bag. Writes into DIR: ``summary.json``, ``scenario.toml``, the bag (``trial.mcap``
or as ``--bag-format``), ``ros_msgs/`` (the ``ardrone_autonomy`` message package for
``rostopic echo``). ``--live [PORT]`` streams the lab to Foxglove (:mod:`testbed.live.server`,
default port 8765). Exit 0 after ``--duration``, 130 after a signal, 2 for bad input.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from scenarios import InputError, load_scenario, with_overrides
from testbed.commands._common import add_out, add_quiet, add_seed
from testbed.live.server import add_live
from testbed.recorder import add_bag_format

NAME = "serve"
HELP = "the simulated lab on ROS 1: mocap, navdata, IMU, odometry out; cmd_vel, take-off, land in"


def _factor(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _percent(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 100.0:
        raise argparse.ArgumentTypeError(f"expected 0 to 100, got {text!r}")
    return value


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    parser.add_argument(
        "--real-time-factor",
        type=_factor,
        default=1.0,
        metavar="X",
        help="simulated seconds per wall second (needs /use_sim_time true unless 1; default 1)",
    )
    parser.add_argument(
        "--topics",
        type=Path,
        default=None,
        metavar="MAP.toml",
        help="topic map (the format replay takes, plus navdata/imu/odometry)",
    )
    parser.add_argument(
        "--root-namespace",
        action="store_true",
        help="one drone in ardrone_autonomy's root namespace (/cmd_vel, /ardrone/...)",
    )
    parser.add_argument(
        "--duration",
        type=_factor,
        default=None,
        metavar="S",
        help="stop (landing first) after S simulated seconds (default: until SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--start-master",
        action="store_true",
        help="start a private roscore on a free port instead of joining ROS_MASTER_URI",
    )
    parser.add_argument(
        "--sim-time",
        action="store_true",
        help="set /use_sim_time true on the master first (as `rosparam set /use_sim_time true`)",
    )
    parser.add_argument(
        "--silence-mocap",
        action="append",
        default=[],
        metavar="BODY@S",
        help="the mocap of BODY goes silent from S simulated seconds (repeatable)",
    )
    parser.add_argument(
        "--battery",
        type=_percent,
        default=100.0,
        metavar="PERCENT",
        help="every drone's battery charge at start (default 100)",
    )
    parser.add_argument(
        "--ignore-takeoff",
        action="append",
        default=[],
        metavar="BODY",
        help="rehearsal fault: BODY's drone ignores take-off requests (repeatable)",
    )
    add_seed(parser)
    add_bag_format(parser)
    add_live(parser)
    add_out(parser)
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    from testbed.ros.serve_session import ServeRequest, SessionHooks, ready_lines, run_session

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        if args.seed < 0:
            raise InputError(f"--seed: {args.seed}; expected a whole number >= 0")
        scenario = with_overrides(scenario, {"seed": args.seed}, "--seed")
    request = ServeRequest(
        scenario=scenario,
        topics_path=args.topics,
        root_namespace=args.root_namespace,
        real_time_factor=args.real_time_factor,
        duration_s=args.duration,
        start_master=args.start_master,
        set_sim_time=args.sim_time,
        silence=tuple(args.silence_mocap),
        ignore_takeoff=tuple(args.ignore_takeoff),
        battery_percent=args.battery,
        out=args.out,
        bag_format=args.bag_format,
        live_port=getattr(args, "live", None),
    )
    hooks = SessionHooks(
        on_ready=lambda info: print("\n".join(ready_lines(info, args.quiet)), flush=True),
        on_live=lambda url: print(f"live: {url} (Foxglove: Open connection, Foxglove WebSocket)"),
    )
    result = run_session(request, hooks)
    print(
        f"serve: {result.sim_s:.1f} s simulated in {result.wall_s:.1f} s, "
        f"ended by {result.ended_by}; run folder: {result.run_folder}"
    )
    return 0
