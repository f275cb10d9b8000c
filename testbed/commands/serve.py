"""``testbed serve``: the simulated lab on ROS 1.

``testbed serve SCENARIO [--real-time-factor X] [--topics MAP.toml] [--root-namespace]
[--duration S] [--start-master] [--sim-time] [--silence-mocap BODY@S] [--battery PERCENT]
[--ignore-takeoff BODY]
[--seed N] [--bag-format F] [--live [PORT]] [--out DIR] [--quiet]``: the simulated lab on ROS 1.

Publishes what a lab's drivers publish (vrpn_client_ros poses and /tf, ardrone_autonomy
navdata, IMU and odometry) and obeys ``cmd_vel`` and take-off/land/reset
(:mod:`testbed.ros.serve_node`). It joins the master at ``ROS_MASTER_URI`` (none answering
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
import contextlib
import math
import os
import resource
import tempfile
from collections.abc import Iterator
from pathlib import Path

from scenarios import InputError, load_scenario, with_overrides
from testbed.commands._common import add_out, add_quiet, add_seed
from testbed.live.server import LiveView, add_live, start_live
from testbed.recorder import add_bag_format, open_recorder
from testbed.runs import Interrupted, open_run, to_jsonable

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


@contextlib.contextmanager
def _master(start: bool) -> Iterator[str]:
    """The master's URI: ROS_MASTER_URI's, or a private roscore's (stopped on exit).

    The private master's ROS home is a temporary folder, not the run folder: that is created
    only once the input is checked.
    """
    from testbed.ros.graph import master_uri_from_env
    from testbed.ros.master import RosMaster

    if not start:
        yield master_uri_from_env()
        return
    with (
        tempfile.TemporaryDirectory(prefix="testbed-roscore-") as home,
        RosMaster.start(Path(home)) as master,
    ):
        os.environ.update({k: v for k, v in master.env().items() if k.startswith("ROS_")})
        yield master.uri


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(r.ru_utime + r.ru_stime)


def run(args: argparse.Namespace) -> int:
    # Everything a user can get wrong is checked before the run folder or a node exists.
    """Run the command (see the module doc); the exit status."""
    from testbed.ros import navdata
    from testbed.ros.environment import import_rospy
    from testbed.ros.graph import MasterClient
    from testbed.ros.serve_node import (
        ServeOptions,
        check_graph,
        export_lines,
        parse_body,
        parse_silence,
        serve,
    )
    from testbed.ros.topics import driver_topics, resolve_topic_map

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        if args.seed < 0:
            raise InputError(f"--seed: {args.seed}; expected a whole number >= 0")
        scenario = with_overrides(scenario, {"seed": args.seed}, "--seed")
    tmap = resolve_topic_map(scenario, args.topics)
    uavs = [u.name for u in scenario.uavs]
    root_namespace = bool(args.root_namespace or scenario.ros.root_namespace)
    topics = driver_topics(tmap, uavs, root_namespace=root_namespace)
    bodies = [t.body for t in topics]
    silence = tuple(parse_silence(s, bodies) for s in args.silence_mocap)
    deaf = tuple(parse_body(b, bodies, "--ignore-takeoff") for b in args.ignore_takeoff)
    import_rospy()  # a missing ROS is a one-line error here, not after the world is built
    out = args.out
    with contextlib.ExitStack() as stack:
        # --live: the port is taken (or refused in one line, exit 2) before any master or run.
        live = start_live(args.live) if getattr(args, "live", None) is not None else None
        if live is not None:
            stack.callback(live.stop)
        uri = stack.enter_context(_master(args.start_master))
        master = MasterClient(uri)
        if args.sim_time and master.answers():
            master.set_param("/use_sim_time", True)
        sim_time = bool(master.get_param("/use_sim_time", False)) if master.answers() else False
        options = ServeOptions(
            real_time_factor=args.real_time_factor,
            sim_time=sim_time,
            duration_s=args.duration,
            silence=silence,
            battery_percent=args.battery,
            ignore_takeoff=deaf,
        )
        check_graph(master, topics, options)
        if not sim_time and args.real_time_factor != 1.0:
            raise InputError(
                f"--real-time-factor {args.real_time_factor:g}: /use_sim_time is not true on "
                f"{uri}; expected 1 on the wall clock (set /use_sim_time true to run faster)"
            )
        with open_run(out, NAME, scenario) as run_folder:
            s = run_folder.summary
            msgs_dir = navdata.write_message_package(run_folder.file("ros_msgs"))
            s.update(
                master_uri=uri,
                sim_time=sim_time,
                topic_map=tmap.source,
                root_namespace=root_namespace,
                topics={t.uav: dict(t.items()) for t in topics},
                navdata_md5=navdata.NAVDATA_MD5,
                ros_msgs=str(msgs_dir),
            )

            def ready() -> None:
                clock = f", /clock at {args.real_time_factor:g}x" if sim_time else ""
                print(f"serve: ready on {uri} ({len(topics)} drones{clock})", flush=True)
                if not args.quiet:
                    for t in topics:
                        print(f"  {t.uav}: {t.pose}, {t.cmd_vel}, {t.navdata}")
                    print("  rostopic echo of Navdata needs:")
                    for line in export_lines(msgs_dir, uri):
                        print(f"    {line}")

            children0 = _children_cpu_s()
            view = None if live is None else LiveView(live, scenario)
            if live is not None:
                s["live"] = live.url
                print(f"live: {live.url} (Foxglove: Open connection, Foxglove WebSocket)")
            with open_recorder(run_folder.path, scenario, fmt=args.bag_format, live=view) as rec:
                s["bag"] = str(rec.path) if rec.path else None
                try:
                    stats = serve(
                        scenario,
                        options,
                        topics,
                        rec,
                        root_namespace=root_namespace,
                        on_ready=ready,
                    )
                except (KeyboardInterrupt, Interrupted) as exc:
                    partial = getattr(exc, "serve_stats", None)
                    if partial is not None:
                        s.update(to_jsonable(partial.as_summary(args.real_time_factor)))
                    raise
                s.update(to_jsonable(stats.as_summary(args.real_time_factor)))
            # The bag writer process (reaped when the recorder closed), start-up included.
            s["writer_cpu_s_total"] = _children_cpu_s() - children0
            print(
                f"serve: {stats.sim_s:.1f} s simulated in {stats.wall_s:.1f} s, "
                f"ended by {stats.ended_by}; run folder: {run_folder.path}"
            )
    return 0
