"""One ``testbed serve`` session: the master, the checks, the run folder, the bag, the lab.

:func:`run_session` is the whole command after argument parsing
(:mod:`testbed.commands.serve`): it checks everything a user can get wrong before a run
folder or a node exists (one-line :class:`scenarios.InputError`), joins the master (or starts
a private ``roscore``), serves (:func:`testbed.ros.serve_node.serve`) and fills the run's
``summary.json``. It prints nothing: the command is told what to show through
:class:`SessionHooks`.

Usage::

    request = ServeRequest(scenario=s, real_time_factor=1.0, duration_s=20.0)
    result = run_session(request, SessionHooks(on_ready=print_ready))
"""

from __future__ import annotations

import contextlib
import os
import resource
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from scenarios import InputError, Scenario
from testbed.runs import Interrupted, open_run, to_jsonable

COMMAND = "serve"


@dataclass(frozen=True)
class ServeRequest:
    """What ``testbed serve`` was asked to do (its parsed arguments).

    Attributes:
        scenario: the scenario (its seed already overridden by ``--seed``).
        topics_path: ``--topics MAP.toml`` (None: the scenario's ``[ros]`` section).
        root_namespace: ``--root-namespace`` (or the scenario's ``ros.root_namespace``).
        real_time_factor: simulated seconds per wall second.
        duration_s: stop after this much simulated time (None: until a signal).
        start_master: start a private ``roscore`` instead of joining ``ROS_MASTER_URI``.
        set_sim_time: set ``/use_sim_time`` true on the master first.
        silence: ``BODY@S`` texts (``--silence-mocap``).
        ignore_takeoff: body names (``--ignore-takeoff``).
        battery_percent: every drone's charge at start.
        out: the run folder (None: a new one under ``runs/``).
        bag_format: the bag's storage (None: the scenario's).
        live_port: ``--live`` port (None: no live view).
    """

    scenario: Scenario
    topics_path: Path | None = None
    root_namespace: bool = False
    real_time_factor: float = 1.0
    duration_s: float | None = None
    start_master: bool = False
    set_sim_time: bool = False
    silence: tuple[str, ...] = ()
    ignore_takeoff: tuple[str, ...] = ()
    battery_percent: float = 100.0
    out: Path | None = None
    bag_format: str | None = None
    live_port: int | None = None


@dataclass(frozen=True)
class ReadyInfo:
    """What the command shows once the lab is ready.

    Attributes:
        master_uri: the master the lab is on.
        sim_time: ``/clock`` is published.
        real_time_factor: the factor on sim time.
        topics: per UAV ``(uav, pose topic, cmd_vel topic, navdata topic)``.
        export_lines: shell lines that let ``rostopic echo`` decode Navdata.
        live_url: the Foxglove URL with ``--live``, else None.
    """

    master_uri: str
    sim_time: bool
    real_time_factor: float
    topics: tuple[tuple[str, str, str, str], ...]
    export_lines: tuple[str, ...]
    live_url: str | None


@dataclass(frozen=True)
class SessionResult:
    """How the session ended: the figures the command prints.

    Attributes:
        sim_s: simulated seconds served.
        wall_s: wall seconds serving.
        ended_by: ``duration``, ``SIGINT`` or ``SIGTERM``.
        run_folder: where the summary and the bag are.
    """

    sim_s: float
    wall_s: float
    ended_by: str
    run_folder: Path


@dataclass(frozen=True)
class SessionHooks:
    """Callbacks to the command (it prints; the library does not).

    Attributes:
        on_ready: called once the lab is ready, before it is served.
        on_live: called with the live view's URL when ``--live`` started it.
    """

    on_ready: Callable[[ReadyInfo], None] = field(default=lambda _info: None)
    on_live: Callable[[str], None] = field(default=lambda _url: None)


@contextlib.contextmanager
def master_uri(start: bool) -> Iterator[str]:
    """The master's URI: ``ROS_MASTER_URI``'s, or a private roscore's (stopped on exit).

    The private master's ROS home is a temporary folder, not the run folder: that is created
    only once the input is checked. Its ``ROS_*`` variables are exported to this process.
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


def run_session(req: ServeRequest, hooks: SessionHooks) -> SessionResult:
    """Serve the lab of ``req`` (see the module doc) until its duration or a signal.

    Raises:
        scenarios.InputError: bad input (topic map, bodies, factor without sim time, no
            master, a busy master), before any run folder or node exists.
        KeyboardInterrupt, testbed.runs.Interrupted: after SIGINT/SIGTERM, once the drones
            landed and the summary was written.
    """
    from testbed.live.server import LiveView, start_live
    from testbed.recorder import open_recorder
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

    scenario = req.scenario
    tmap = resolve_topic_map(scenario, req.topics_path)
    uavs = [u.name for u in scenario.uavs]
    root_namespace = bool(req.root_namespace or scenario.ros.root_namespace)
    topics = driver_topics(tmap, uavs, root_namespace=root_namespace)
    bodies = [t.body for t in topics]
    silence = tuple(parse_silence(s, bodies) for s in req.silence)
    deaf = tuple(parse_body(b, bodies, "--ignore-takeoff") for b in req.ignore_takeoff)
    import_rospy()  # a missing ROS is a one-line error here, not after the world is built
    with contextlib.ExitStack() as stack:
        # --live: the port is taken (or refused in one line) before any master or run.
        live = start_live(req.live_port) if req.live_port is not None else None
        if live is not None:
            stack.callback(live.stop)
        uri = stack.enter_context(master_uri(req.start_master))
        master = MasterClient(uri)
        if req.set_sim_time and master.answers():
            master.set_param("/use_sim_time", True)
        sim_time = bool(master.get_param("/use_sim_time", False)) if master.answers() else False
        options = ServeOptions(
            real_time_factor=req.real_time_factor,
            sim_time=sim_time,
            duration_s=req.duration_s,
            silence=silence,
            battery_percent=req.battery_percent,
            ignore_takeoff=deaf,
        )
        check_graph(master, topics, options)
        if not sim_time and req.real_time_factor != 1.0:
            raise InputError(
                f"--real-time-factor {req.real_time_factor:g}: /use_sim_time is not true on "
                f"{uri}; expected 1 on the wall clock (set /use_sim_time true to run faster)"
            )
        with open_run(req.out, COMMAND, scenario) as run_folder:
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
            info = ReadyInfo(
                master_uri=uri,
                sim_time=sim_time,
                real_time_factor=req.real_time_factor,
                topics=tuple((t.uav, t.pose, t.cmd_vel, t.navdata) for t in topics),
                export_lines=tuple(export_lines(msgs_dir, uri)),
                live_url=None if live is None else live.url,
            )
            children0 = _children_cpu_s()
            view = None if live is None else LiveView(live, scenario)
            if live is not None:
                s["live"] = live.url
                hooks.on_live(live.url)
            with open_recorder(run_folder.path, scenario, fmt=req.bag_format, live=view) as rec:
                s["bag"] = str(rec.path) if rec.path else None
                try:
                    stats = serve(
                        scenario,
                        options,
                        topics,
                        rec,
                        root_namespace=root_namespace,
                        on_ready=lambda: hooks.on_ready(info),
                    )
                except (KeyboardInterrupt, Interrupted) as exc:
                    partial = getattr(exc, "serve_stats", None)
                    if partial is not None:
                        s.update(to_jsonable(partial.as_summary(req.real_time_factor)))
                    raise
                s.update(to_jsonable(stats.as_summary(req.real_time_factor)))
            # The bag writer process (reaped when the recorder closed), start-up included.
            s["writer_cpu_s_total"] = _children_cpu_s() - children0
            return SessionResult(stats.sim_s, stats.wall_s, stats.ended_by, run_folder.path)


def ready_lines(info: ReadyInfo, quiet: bool) -> Sequence[str]:
    """The lines ``testbed serve`` prints once ready (fewer with ``quiet``)."""
    clock = f", /clock at {info.real_time_factor:g}x" if info.sim_time else ""
    lines = [f"serve: ready on {info.master_uri} ({len(info.topics)} drones{clock})"]
    if not quiet:
        lines += [f"  {uav}: {pose}, {cmd}, {nav}" for uav, pose, cmd, nav in info.topics]
        lines.append("  rostopic echo of Navdata needs:")
        lines += [f"    {line}" for line in info.export_lines]
    return lines
