"""``testbed serve``: the simulated lab on ROS 1, publishing what the lab's drivers publish.

One process runs the lab world (:class:`testbed.drone.LabWorld`) and the scenario's mocap
emulator (:class:`mocap.MocapEmulator`: rate, noise, latency, loss) and is, on the ROS graph,
vrpn_client_ros and one ardrone_autonomy driver per UAV (topics in :mod:`testbed.ros.topics`):

- per UAV: ``PoseStamped`` on the mocap topic (frame ``world``, stamped with the capture
  time, published when the frame arrives), ``/tf`` world -> body from the same frame,
  ``Navdata``, ``Imu`` and ``Odometry`` at :data:`NAVDATA_HZ`;
- subscriptions to ``cmd_vel`` (``Twist``) and ``ardrone/takeoff|land|reset`` (``Empty``),
  handed to the world's command link with the firmware emulation's semantics (latency,
  loss, the watchdog that lands a drone without fresh commands; ``reset`` toggles the
  emergency state as ardrone_autonomy's does);
- time: wall clock, paced to real time; with the parameter ``/use_sim_time`` true when it
  starts, it publishes ``/clock`` every physics tick (from 0) and runs at the real-time
  factor;
- ``/testbed_serve/silence_mocap`` (``std_msgs/String``, comma-separated body names, ``""``
  for none): the mocap of those bodies goes silent, as an occluded rigid body does;
- the run's bag, as a trial records one (:mod:`testbed.recorder`): mocap frames as
  published, commands and requests as received, ground truth;
- SIGINT/SIGTERM or the end of ``duration_s``: every airborne drone is sent ``land`` and the
  world goes on (publishing) until all are down, then the bag is closed.

Usage (the command, :mod:`testbed.commands.serve`, parses and checks the arguments)::

    options = ServeOptions(real_time_factor=1.0, duration_s=None)
    check_graph(master, topics, options)             # InputError before anything runs
    stats = serve(scenario, options, topics, recorder, run_summary)
"""

from __future__ import annotations

import collections
import contextlib
import functools
import heapq
import logging
import math
import os
import resource
import signal
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mocap import FrameBatch, MocapEmulator, mocap_rng
from scenarios import InputError, Scenario
from scenarios.streams import Stream
from testbed.drone import LabWorld, Mode
from testbed.recorder import Recorder
from testbed.ros import navdata as nav
from testbed.ros import wire
from testbed.ros.environment import import_ros_module, import_rospy
from testbed.ros.graph import MasterClient
from testbed.ros.telemetry import DRIVER_G, Telemetry, TelemetryModel
from testbed.ros.topics import (
    CLOCK_TOPIC,
    PUBLISHED,
    TF_TOPIC,
    WORLD_FRAME,
    DriverTopics,
)
from testbed.runs import Interrupted

log = logging.getLogger(__name__)

NODE_NAME = "testbed_serve"
READY_PARAM = f"/{NODE_NAME}/ready"
SILENCE_TOPIC = f"/{NODE_NAME}/silence_mocap"
# ardrone_autonomy publishes navdata once per loop of its ROS node: ``looprate`` 50 Hz.
NAVDATA_HZ = 50.0
# After SIGINT/SIGTERM or the end: at most this long (simulated) for the drones to land.
LAND_TIMEOUT_S = 15.0
# Behind the wall clock by more than this (seconds) counts as not keeping up: the pace is
# then re-anchored (the lag is dropped, as a simulator slower than real time runs slow)
# instead of catching up in a burst of messages a lab's nodes would never see.
KEEP_UP_LAG_S = 0.1
# Simulated unpaced before serve reports ready: the first ticks compile the world's, the
# emulator's and the recorder's kernels (seconds, once per process).
WARMUP_S = 0.1
# Sleep only when this far ahead of the wall clock (a sleep costs a system call).
PACE_SLACK_S = 0.002
# Publishers write synchronously (rospy's queue_size=None): the queued publisher hands each
# message to a thread per subscriber and then yields the CPU (``time.sleep(0)`` in
# rospy.impl.tcpros_pubsub.QueuedConnection.write_data), which on a loaded machine costs
# milliseconds per message and made serve fall behind; a subscriber's socket buffer takes
# far more than a tick's few hundred bytes. Serve writes its wire bytes to the publishers'
# connections itself (:func:`testbed.ros.wire.publish_raw`).
PUBLISHER_QUEUE = None


@dataclass(frozen=True)
class ServeOptions:
    """How to serve.

    Attributes:
        real_time_factor: simulated seconds per wall second (1 = real time); other than 1
            only with sim time.
        sim_time: publish ``/clock`` (the master's ``/use_sim_time`` was true).
        duration_s: stop (landing first) after this much simulated time; None = until a signal.
        silence: ``(body, from_s)`` pairs: the body's mocap is silent from that simulated time.
        battery_percent: every drone's charge at start.
        ignore_takeoff: bodies whose firmware ignores take-off requests (a rehearsal fault:
            a drone that does not answer, as one with a bad link or a low battery).
        seed: the world's and the mocap's seed (None: the scenario's).
    """

    real_time_factor: float = 1.0
    sim_time: bool = False
    duration_s: float | None = None
    silence: tuple[tuple[str, float], ...] = ()
    battery_percent: float = 100.0
    ignore_takeoff: tuple[str, ...] = ()
    seed: int | None = None


@dataclass
class ServeStats:
    """What happened (the summary's figures).

    Attributes:
        sim_s: simulated seconds served.
        wall_s: wall seconds from the first tick to the last.
        max_lag_s: the most the simulation was behind its pace (wall clock / factor).
        slipped_s: wall seconds dropped by re-anchoring after falling behind.
        slips: how many times it fell behind by more than :data:`KEEP_UP_LAG_S`.
        published: messages published per topic.
        received: messages received per topic.
        crashes: one line per crash.
        ignored_takeoffs: take-off requests ignored per body (``ignore_takeoff``).
        ended_by: ``duration``, ``SIGINT`` or ``SIGTERM``.
        landed: every drone landed (or in emergency) at the end.
        cpu_s: this process's CPU seconds (user + system) while serving.
        writer_cpu_s: the bag writer process's CPU seconds while serving (0 when the bag is
            written in this process, or not at all).
    """

    sim_s: float = 0.0
    wall_s: float = 0.0
    max_lag_s: float = 0.0
    slipped_s: float = 0.0
    slips: int = 0
    published: dict[str, int] = field(default_factory=lambda: collections.defaultdict(int))
    received: dict[str, int] = field(default_factory=lambda: collections.defaultdict(int))
    crashes: list[str] = field(default_factory=list)
    ignored_takeoffs: dict[str, int] = field(default_factory=dict)
    ended_by: str = ""
    landed: bool = False
    cpu_s: float = 0.0
    writer_cpu_s: float = 0.0

    def as_summary(self, factor: float) -> dict[str, Any]:
        """The serving figures for the run's summary, at real-time factor ``factor``."""
        achieved = self.sim_s / self.wall_s if self.wall_s > 0 else math.nan
        return {
            "sim_s": self.sim_s,
            "wall_s_serving": self.wall_s,
            "real_time_factor": factor,
            "achieved_real_time_factor": achieved,
            "max_lag_s": self.max_lag_s,
            "kept_up": self.slips == 0,
            "slips": self.slips,
            "slipped_s": self.slipped_s,
            "cpu_s": self.cpu_s,
            "cpu_share_of_one_core": self.cpu_s / self.wall_s if self.wall_s > 0 else math.nan,
            "writer_cpu_s_serving": self.writer_cpu_s,
            "published": dict(sorted(self.published.items())),
            "received": dict(sorted(self.received.items())),
            "crashes": list(self.crashes),
            "ignored_takeoffs": dict(sorted(self.ignored_takeoffs.items())),
            "ended_by": self.ended_by,
            "landed_at_end": self.landed,
        }


# -- checks before anything runs ---------------------------------------------------------------
def check_graph(
    master: MasterClient, topics: Sequence[DriverTopics], options: ServeOptions
) -> None:
    """Refuse (one line) a master that does not answer or already has a lab on it.

    Raises:
        scenarios.InputError: no master at the URI; another live ``testbed serve``; a live
            node already publishing one of the topics serve would publish.
    """
    if not master.answers():
        raise InputError(
            f"ROS_MASTER_URI={master.uri}: no ROS master answers; start `roscore` "
            "(or pass --start-master to start a private one)"
        )
    if master.node_alive(f"/{NODE_NAME}"):
        raise InputError(
            f"ROS_MASTER_URI={master.uri}: /{NODE_NAME} is already running there; "
            "expected one testbed serve per master"
        )
    pubs, _subs = master.system_state()
    ours = [t.topic(k) for t in topics for k in PUBLISHED]
    for topic in ours:
        live = [n for n in pubs.get(topic, ()) if master.node_alive(n)]
        if live:
            raise InputError(
                f"{topic}: already published by {', '.join(live)} on {master.uri}; expected "
                "no other driver or mocap node for the served drones (a real lab's master?)"
            )


# -- ROS side -----------------------------------------------------------------------------------
class _Inbox:
    """Messages from rospy's threads to the simulation loop, stamped with their arrival.

    A deque (appends and pops are atomic). Each item carries ``time.perf_counter()`` at its
    arrival: the loop computes ticks in batches, after their start on the wall clock, and
    hands each message to the first tick that started after it arrived (as a loop that woke
    for every tick would have).
    """

    def __init__(self) -> None:
        self.items: collections.deque[tuple[float, str, int, Any]] = collections.deque()

    def put(self, kind: str, index: int, value: Any) -> None:
        self.items.append((time.perf_counter(), kind, index, value))

    def ready(self, until: float) -> bool:
        """Whether a message arrived by ``until`` (perf_counter seconds) is waiting."""
        items = self.items
        return bool(items) and items[0][0] <= until

    def drain(self, until: float = math.inf) -> list[tuple[str, int, Any]]:
        """The messages that arrived by ``until`` (perf_counter seconds), oldest first."""
        out = []
        items = self.items
        while items and items[0][0] <= until:
            _, kind, index, value = items.popleft()
            out.append((kind, index, value))
        return out


class DriverBridge:
    """The rospy node: publishers and subscribers of every UAV (see the module doc)."""

    def __init__(
        self, topics: Sequence[DriverTopics], sim_time: bool, root_namespace: bool
    ) -> None:
        self.rospy = rospy = import_rospy()
        geometry = import_ros_module("geometry_msgs.msg")
        std = import_ros_module("std_msgs.msg")
        sensor = import_ros_module("sensor_msgs.msg")
        navm = import_ros_module("nav_msgs.msg")
        tf2 = import_ros_module("tf2_msgs.msg")
        graph = import_ros_module("rosgraph_msgs.msg")
        self.m_pose, self.m_tfs = geometry.PoseStamped, geometry.TransformStamped
        self.m_imu, self.m_odom, self.m_tf = sensor.Imu, navm.Odometry, tf2.TFMessage
        self.m_clock, self.navdata_cls = graph.Clock, nav.navdata_class()
        self.topics = tuple(topics)
        self.inbox = _Inbox()
        rospy.init_node(NODE_NAME, anonymous=False, disable_signals=True)
        if sim_time:
            # rospy subscribed this node to /clock (use_sim_time): serve is the clock's source
            # and stamps with its own time, so it need not read back every tick it publishes.
            simtime = import_ros_module("rospy.impl.simtime")
            sub = getattr(simtime, "_clock_sub", None)
            if sub is not None:
                sub.unregister()
        with warnings.catch_warnings():
            # rospy warns about queue_size=None; synchronous is the choice here (see above).
            warnings.filterwarnings("ignore", message=".*explicit keyword argument 'queue_size'")
            pub = functools.partial(rospy.Publisher, queue_size=PUBLISHER_QUEUE)
            self.pose = [pub(t.pose, self.m_pose) for t in topics]
            self.navdata = [pub(t.navdata, self.navdata_cls) for t in topics]
            self.imu = [pub(t.imu, self.m_imu) for t in topics]
            self.odom = [pub(t.odometry, self.m_odom) for t in topics]
            self.tf = pub(TF_TOPIC, self.m_tf)
            self.clock = pub(CLOCK_TOPIC, self.m_clock) if sim_time else None
        self._subs = []
        for i, t in enumerate(topics):
            self._subs.append(
                rospy.Subscriber(
                    t.cmd_vel, geometry.Twist, self._on(("cmd_vel", i)), tcp_nodelay=True
                )
            )
            for kind in ("takeoff", "land", "reset"):
                self._subs.append(
                    rospy.Subscriber(
                        t.topic(kind), std.Empty, self._on((kind, i)), tcp_nodelay=True
                    )
                )
        self._subs.append(rospy.Subscriber(SILENCE_TOPIC, std.String, self._on(("silence", -1))))
        # The driver's tf names: the drone's base link, prefixed by its namespace.
        self.base_frame = [
            "ardrone_base_link" if root_namespace else f"{t.body}/ardrone_base_link" for t in topics
        ]
        self.odom_frame = ["odom" if root_namespace else f"{t.body}/odom" for t in topics]
        # Messages go out as wire bytes (testbed.ros.wire): one struct pack each.
        self._seqs: dict[tuple[str, int], int] = {}
        self._pose_packer = wire.PosePacker(WORLD_FRAME)
        self._tf_packer = wire.TfPacker(WORLD_FRAME, [t.body for t in topics])
        self._nav_packer = [wire.NavdataPacker(f) for f in self.base_frame]
        self._imu_packer = [wire.ImuPacker(f) for f in self.base_frame]
        self._odom_packer = [
            wire.OdometryPacker(o, b) for o, b in zip(self.odom_frame, self.base_frame, strict=True)
        ]

        # Held messages (:meth:`hold`): (publisher, bytes) in publishing order.
        self._held: list[tuple[Any, bytes]] | None = None

    def _on(self, key: tuple[str, int]) -> Callable[[Any], None]:
        kind, index = key
        put = self.inbox.put

        def callback(msg: Any) -> None:
            put(kind, index, msg)

        return callback

    def publish_clock(self, t_s: float) -> None:
        """Publish ``/clock`` at ``t_s`` (with ``/use_sim_time`` only)."""
        if self.clock is not None:
            self._publish(self.clock, wire.pack_clock(wire.stamp_of(t_s)))

    def hold(self) -> None:
        """Keep what is published until :meth:`flush` (the ticks of one wake-up).

        Sent back to back, a batch's messages wake their subscribers once: a message sent
        to an idle subscriber costs several times one sent while it is awake.
        """
        if self._held is None:
            self._held = []

    def flush(self) -> None:
        """Send the held messages, in the order they were published, and stop holding."""
        held, self._held = self._held, None
        if held:
            send = wire.publish_raw
            for pub, data in held:
                send(pub.impl, data)

    def _publish(self, pub: Any, data: bytes) -> None:
        if self._held is not None:
            self._held.append((pub, data))
        else:
            wire.publish_raw(pub.impl, data)

    def _seq(self, key: tuple[str, int]) -> int:
        # rospy numbers a published header's seq per publisher from 1; so do the packers.
        n = self._seqs.get(key, 0) + 1
        self._seqs[key] = n
        return n

    def publish_frames(self, frames: FrameBatch, t0_s: float) -> int:
        """Each frame as a PoseStamped (capture-time stamp); one /tf world -> body of them all.

        The frames that arrive in one tick go out as one ``TFMessage`` (as a tf broadcaster
        sends a list of transforms), each with its own stamp.
        """
        idx = frames.body_index.tolist()
        cap = frames.capture_time_s.tolist()
        pos = frames.position_m.tolist()
        quat = frames.quaternion_xyzw.tolist()
        transforms = []
        for k, i in enumerate(idx):
            stamp = wire.stamp_of(t0_s + cap[k])
            data = self._pose_packer.pack(self._seq(("pose", i)), stamp, pos[k], quat[k])
            self._publish(self.pose[i], data)
            transforms.append((i, stamp, pos[k], quat[k]))
        if transforms:
            self._publish(self.tf, self._tf_packer.pack(transforms))
        return len(idx)

    def publish_telemetry(self, tel: Telemetry, t0_s: float) -> None:
        """Navdata, Imu and Odometry of every drone, as ardrone_autonomy fills them."""
        stamp = wire.stamp_of(t0_s + tel.t_s)
        battery = tel.battery_percent.tolist()
        state = tel.state.tolist()
        rot = tel.rot_deg.tolist()
        altd = tel.altd_mm.tolist()
        vel = tel.velocity_mm_s.tolist()
        acc = tel.acceleration_g.tolist()
        acc_m_s2 = (tel.acceleration_g * DRIVER_G).tolist()
        motors = tel.motors.tolist()
        quat = tel.quaternion_xyzw.tolist()
        rates = tel.body_rates_rad_s.tolist()
        odom = tel.odom_position_m.tolist()
        v_body = tel.velocity_body_m_s.tolist()
        tm_us = float(tel.t_s * 1e6)  # the driver's tm is microseconds since boot
        for i in range(len(self.topics)):
            nd = self._nav_packer[i].pack(
                self._seq(("navdata", i)),
                stamp,
                battery[i],
                state[i],
                rot[i],
                altd[i],
                vel[i],
                acc[i],
                motors[i],
                tm_us,
            )
            self._publish(self.navdata[i], nd)
            imu = self._imu_packer[i].pack(
                self._seq(("imu", i)), stamp, quat[i], rates[i], acc_m_s2[i]
            )
            self._publish(self.imu[i], imu)
            od = self._odom_packer[i].pack(
                self._seq(("odometry", i)), stamp, odom[i], quat[i], v_body[i], rates[i]
            )
            self._publish(self.odom[i], od)

    def set_ready(self, ready: bool) -> None:
        """Set (or delete) the ready parameter."""
        if ready:
            self.rospy.set_param(READY_PARAM, True)
        else:
            with contextlib.suppress(KeyError):
                self.rospy.delete_param(READY_PARAM)

    def shutdown(self, reason: str) -> None:
        """Unregister every topic from the master (the next serve must not see stale ones)."""
        self.rospy.signal_shutdown(reason)


# -- the loop -----------------------------------------------------------------------------------
def _twist_row(msg: Any) -> list[float]:
    """cmd_vel as the world's command columns: roll = linear.y, pitch = linear.x, vz, yaw rate."""
    return [msg.linear.y, msg.linear.x, msg.linear.z, msg.angular.z]


class _Served:
    """The world, its mocap and the bridge, advanced one physics tick at a time."""

    def __init__(
        self,
        scenario: Scenario,
        world: LabWorld,
        emulator: MocapEmulator,
        bridge: DriverBridge,
        recorder: Recorder,
        options: ServeOptions,
        stats: ServeStats,
    ) -> None:
        self.scenario, self.world, self.emulator = scenario, world, emulator
        self.bridge, self.rec, self.options, self.stats = bridge, recorder, options, stats
        self.names = world.names
        self.silenced = np.zeros(world.n, dtype=bool)
        bodies = [t.body for t in bridge.topics]
        self.deaf = np.array([b in options.ignore_takeoff for b in bodies], dtype=bool)
        self.silence_plan = sorted(
            ((t, bodies.index(b)) for b, t in options.silence), key=lambda p: p[0]
        )
        af = world.airframe
        g = scenario.physics.gravity_m_s2
        self.telemetry = TelemetryModel(
            world.state().position_m,
            af.hull_half_height_m,
            af.hover_thrust_n(g),
            af.max_thrust_n,
            g,
            options.battery_percent,
        )
        self.nav_period = 1.0 / NAVDATA_HZ
        self.next_nav = 0.0
        self.dt = world.clock.dt_s()
        self.mocap_div = world.clock.divisor("mocap")
        self.truth_div = world.clock.divisor("ground_truth")
        # Arrival times (s) of the captured frames not yet collected: the emulator is asked
        # for arrivals only on the ticks one is due, and the loop knows its next wake-up.
        self.arrivals: list[float] = []
        # A frame arrives at least this many ticks after its capture tick (6 sigma of the
        # jitter below the latency): a batch never runs past a capture's earliest arrival.
        mc = scenario.mocap
        least_s = max(mc.latency_s - 6.0 * mc.jitter_s, 0.0) if mc.enabled else 0.0
        self.least_arrival_ticks = max(1, math.ceil(least_s / self.dt - 1e-9))
        # Message stamps: simulated time on sim time, else the wall clock at t = 0 plus it.
        self.t0 = 0.0 if options.sim_time else time.time()
        self.accept_commands = True
        self.topic_of = {
            (k, i): t.topic(k)
            for i, t in enumerate(bridge.topics)
            for k in ("cmd_vel", "takeoff", "land", "reset")
        }

    def _mask(self, i: int) -> np.ndarray:
        m = np.zeros(self.world.n, dtype=bool)
        m[i] = True
        return m

    def handle_inbox(self, until: float = math.inf) -> None:
        """Hand the messages that arrived by ``until`` (perf_counter s) to the world."""
        w, t = self.world, self.world.t_s
        for kind, i, msg in self.bridge.inbox.drain(until):
            if kind == "silence":
                wanted = {b.strip() for b in str(msg.data).split(",") if b.strip()}
                bodies = [tp.body for tp in self.bridge.topics]
                self.silenced[:] = [b in wanted for b in bodies]
                self.stats.received[SILENCE_TOPIC] += 1
                log.info("mocap silenced for %s", sorted(wanted) or "nobody")
                continue
            self.stats.received[self.topic_of[(kind, i)]] += 1
            if not self.accept_commands:
                continue  # landing for the end: the operator's stop wins
            name = [self.names[i]]
            if kind == "cmd_vel":
                row = _twist_row(msg)
                if not all(math.isfinite(v) for v in row):
                    log.warning("%s: cmd_vel with NaN/inf ignored", self.names[i])
                    continue
                cmd = np.zeros((w.n, 4))
                cmd[i] = row
                w.send_command(cmd, self._mask(i))
                self.rec.record_commands(t, name, cmd[i : i + 1])
            elif kind == "takeoff" and self.deaf[i]:
                body = self.bridge.topics[i].body
                self.stats.ignored_takeoffs[body] = self.stats.ignored_takeoffs.get(body, 0) + 1
                log.warning("t=%.2f s: %s ignores take-off (--ignore-takeoff)", t, body)
            elif kind == "takeoff":
                w.takeoff(self._mask(i))
                self.rec.record_request(t, name, "takeoff")
            elif kind == "land":
                w.land(self._mask(i))
                self.rec.record_request(t, name, "land")
            elif kind == "reset":
                # ardrone_autonomy's reset toggles the emergency state.
                if Mode(int(w.firmware.mode[i])) == Mode.EMERGENCY:
                    w.reset(self._mask(i))
                else:
                    w.emergency(self._mask(i))
                self.rec.record_request(t, name, "reset")

    def tick(self, until: float = math.inf) -> None:
        """Commands in, one physics tick, then what the drivers publish at this time.

        Args:
            until: the wall clock (perf_counter s) at which this tick starts: the commands
                that arrived by then are applied (all, without pacing).
        """
        w = self.world
        if self.bridge.inbox.ready(until):
            self.handle_inbox(until)
        while self.silence_plan and self.silence_plan[0][0] <= w.t_s:
            _, i = self.silence_plan.pop(0)
            self.silenced[i] = True
            log.info("t=%.2f s: mocap of %s silenced", w.t_s, self.names[i])
        for event in w.step():
            self.stats.crashes.append(f"t={event.t_s:.2f} s {event.name}: {event.reason}")
        t = w.t_s
        self.bridge.publish_clock(t)
        arrivals = self.arrivals
        if arrivals and arrivals[0] <= t:
            # The emulator's own test (arrival <= now): the same frames as asking every tick.
            while arrivals and arrivals[0] <= t:
                heapq.heappop(arrivals)
            self._publish_frames(self.emulator.arrived(t))
        state = None
        if t + 1e-9 >= self.next_nav:
            self.next_nav += self.nav_period
            state = w.state()
            self.bridge.publish_telemetry(self.telemetry.update(state, w.motor_thrust_n), self.t0)
            self.stats.published["navdata+imu+odometry"] += w.n
        if w.tick % self.truth_div == 0:
            self.rec.record_ground_truth(t, w.state() if state is None else state)
        self.capture_if_due()

    def capture_if_due(self) -> None:
        """The mocap's capture of the poses now, on a mocap tick.

        Taken as soon as the tick's poses exist, at the end of the step that reached them
        (the emulator sees the same calls in the same order as a capture at the start of the
        next step): the arrivals of every capture up to the current tick are then known when
        the next wake-up is planned.
        """
        w = self.world
        if w.tick % self.mocap_div == 0:
            pos, quat = w.poses()
            captured = self.emulator.capture(w.t_s, pos, quat)
            for a in captured.arrival_time_s.tolist():
                heapq.heappush(self.arrivals, a)

    def _publish_frames(self, frames: FrameBatch) -> None:
        if len(frames) and self.silenced.any():
            frames = frames.select(~self.silenced[frames.body_index])
        if len(frames):
            self.bridge.publish_frames(frames, self.t0)
            self.rec.record_frames(frames)
            self.stats.published["pose+tf"] += len(frames)

    def first_tick_at(self, t_s: float) -> int:
        """The first tick whose time (``tick * dt``, as the world counts) is >= ``t_s``."""
        dt = self.dt
        k = math.ceil(t_s / dt)
        while k * dt < t_s:
            k += 1
        while (k - 1) * dt >= t_s:
            k -= 1
        return k

    def publishing_ticks(self, stop: int) -> list[int]:
        """The ticks after the current one, up to ``stop``, that publish (or may), in order.

        The next navdata, the known arrivals, the earliest arrival of the next capture (it
        may publish); every tick on sim time (``/clock``).
        """
        k = self.world.tick
        if self.options.sim_time:
            return [min(k + 1, stop), min(k + 2, stop)]
        nav = self.first_tick_at(self.next_nav - 1e-9)
        ticks = {nav, self.first_tick_at(self.next_nav + self.nav_period - 1e-9)}
        ticks.update(self.first_tick_at(a) for a in self.arrivals)
        capture = (k // self.mocap_div + 1) * self.mocap_div  # the next capture, after k
        ticks.add(capture + self.least_arrival_ticks)
        return sorted({min(max(j, k + 1), stop) for j in ticks})

    def plan(self, stop: int) -> tuple[float, int]:
        """The next wake-up: ``(simulated time to wake at, last tick to compute)``.

        A tick's messages go out within one tick of their time (a loop that steps a tick and
        then sleeps until its time sends them one tick early). So one wake-up serves the next
        publishing tick ``p`` and, when ``p + 1`` publishes too (the two bodies' frames of one
        capture often arrive a tick apart), that one: the batch wakes at ``p``'s time and
        computes through ``p + 1``; a lone ``p`` wakes at ``p - 1``'s time. The ticks in
        between are computed at the wake-up, each with the commands that arrived before it
        started (:meth:`tick`'s ``until``).
        """
        ticks = self.publishing_ticks(stop)
        p = ticks[0]
        if len(ticks) > 1 and ticks[1] == p + 1:
            return p * self.dt, p + 1
        return (p - 1) * self.dt, p

    def slip(self, sim_s: float) -> None:
        """The pace dropped ``sim_s`` simulated seconds: wall-clock stamps move on by as much."""
        if not self.options.sim_time:
            self.t0 += sim_s

    def all_down(self) -> bool:
        modes = self.world.firmware.mode
        return bool(np.isin(modes, (int(Mode.LANDED), int(Mode.EMERGENCY))).all())


class _Pacer:
    """Sleeps so that simulated time runs at ``factor`` times the wall clock.

    Falling behind by more than :data:`KEEP_UP_LAG_S` re-anchors it (and ``on_slip`` shifts the
    stamps).
    """

    def __init__(
        self,
        factor: float,
        stats: ServeStats,
        t0_s: float = 0.0,
        on_slip: Callable[[float], None] | None = None,
    ) -> None:
        self.factor = factor
        self.stats = stats
        self.t0_s = t0_s
        self.on_slip = on_slip
        self.wall0 = time.perf_counter()

    def wait(self, t_s: float) -> None:
        ahead = (t_s - self.t0_s) / self.factor - (time.perf_counter() - self.wall0)
        if ahead > PACE_SLACK_S:
            time.sleep(ahead)
            return
        lag = -ahead
        if lag > self.stats.max_lag_s:
            self.stats.max_lag_s = lag
        if lag > KEEP_UP_LAG_S:
            self.wall0 += lag
            self.stats.slips += 1
            self.stats.slipped_s += lag
            if self.on_slip is not None:
                self.on_slip(lag * self.factor)
            log.warning("t=%.2f s: %.2f s behind the wall clock; pace re-anchored", t_s, lag)

    def wall_at(self, t_s: float) -> float:
        """The wall clock (perf_counter s) at which simulated time ``t_s`` is due."""
        return self.wall0 + (t_s - self.t0_s) / self.factor

    def elapsed(self) -> float:
        return time.perf_counter() - self.wall0 + self.stats.slipped_s


def serve(
    scenario: Scenario,
    options: ServeOptions,
    topics: Sequence[DriverTopics],
    recorder: Recorder,
    root_namespace: bool = False,
    on_ready: Callable[[], None] | None = None,
) -> ServeStats:
    """Serve the scenario's lab until ``duration_s`` or a signal, then land and stop.

    Returns the stats; a signal (KeyboardInterrupt, :class:`testbed.runs.Interrupted`) is
    re-raised after the drones landed, with ``stats`` filled in ``exc.serve_stats``.
    """
    names = [t.uav for t in topics]
    seed = scenario.seed if options.seed is None else options.seed
    stats = ServeStats()
    world = LabWorld.create(scenario, names, seed=seed)
    try:
        emulator = MocapEmulator(
            scenario.mocap,
            names,
            scenario.world.capture_volume,
            mocap_rng(seed, Stream.TRIAL_MOCAP),
        )
        bridge = DriverBridge(topics, options.sim_time, root_namespace)
        try:
            served = _Served(scenario, world, emulator, bridge, recorder, options, stats)
            _run(served, options, stats, on_ready)
        finally:
            bridge.set_ready(False)
            bridge.shutdown("testbed serve ended")
    finally:
        world.close()
    return stats


class _SignalFlag:
    """SIGINT/SIGTERM noted between ticks, not raised inside one.

    SIGINT/SIGTERM noted between ticks instead of raised inside one (a tick cut in half
    would leave the world and the mocap out of step); a second signal raises at once.
    """

    def __init__(self) -> None:
        self.exc: BaseException | None = None
        self._saved: dict[int, Any] = {}

    def _handler(self, signum: int, _frame: Any) -> None:
        exc: BaseException = (
            KeyboardInterrupt()
            if signum == signal.SIGINT
            else Interrupted(f"signal {signal.Signals(signum).name}")
        )
        if self.exc is not None:
            raise exc
        self.exc = exc

    def __enter__(self) -> _SignalFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._saved[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *_exc: object) -> None:
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)


def _run(
    served: _Served,
    options: ServeOptions,
    stats: ServeStats,
    on_ready: Callable[[], None] | None,
) -> None:
    # The first ticks compile the world's, the emulator's and the recorder's kernels
    # (seconds, once per process): done before the pacing starts and before ready.
    served.bridge.publish_clock(0.0)
    served.capture_if_due()  # the capture at t = 0 (later ones end the step reaching them)
    while served.world.t_s < WARMUP_S:
        served.tick()
    world = served.world
    end = math.inf if options.duration_s is None else options.duration_s
    # The loop's condition (t < end - 1e-9) as a tick: the first tick not served.
    end_tick = 2**62 if math.isinf(end) else served.first_tick_at(end - 1e-9)
    with _SignalFlag() as flag:
        served.bridge.set_ready(True)
        if on_ready is not None:
            on_ready()
        # The pace starts at the first paced tick: what arrived while getting ready (a
        # take-off sent as soon as the ready parameter was seen) is the first tick's.
        cpu0 = _cpu_s()
        writer_pid = getattr(served.rec.writer, "pid", None)
        writer0 = _proc_cpu_s(writer_pid)
        pacer = _Pacer(options.real_time_factor, stats, world.t_s, served.slip)
        if not options.sim_time:
            served.t0 = time.time() - world.t_s  # stamps: the wall clock from here on
        _serve_until(served, pacer, end_tick, lambda: flag.exc is not None)
        stats.ended_by = "duration" if flag.exc is None else (str(flag.exc) or "SIGINT")
        if flag.exc is not None:
            log.warning("%s: landing every drone", stats.ended_by)
        # Land: the drones come down on their own firmware, the graph still sees them.
        served.accept_commands = False
        world.land()
        try:
            stop = served.first_tick_at(world.t_s + LAND_TIMEOUT_S)
            _serve_until(served, pacer, stop, served.all_down)
            # Two more navdata periods so subscribers see the landed state.
            _serve_until(served, pacer, served.first_tick_at(world.t_s + 2.0 / NAVDATA_HZ))
            pacer.wait(world.t_s)  # the last tick's time, as the wall time served
        except (KeyboardInterrupt, Interrupted):
            log.warning("second signal: stopping before every drone is down")
        signal_exc = flag.exc
    stats.landed = served.all_down()
    stats.sim_s = world.t_s - pacer.t0_s
    stats.wall_s = pacer.elapsed()
    stats.cpu_s = _cpu_s() - cpu0
    stats.writer_cpu_s = _proc_cpu_s(writer_pid) - writer0
    if signal_exc is not None:
        # The figures ride on the signal's exception to the command, which writes them.
        signal_exc.serve_stats = stats  # type: ignore[attr-defined]
        raise signal_exc


def _serve_until(
    served: _Served, pacer: _Pacer, stop: int, done: Callable[[], bool] | None = None
) -> None:
    """Serve, paced, up to tick ``stop`` or until ``done()`` after a tick.

    One sleep per wake-up of :meth:`_Served.plan`, not per physics tick: a wake-up costs
    far more than its sleep (the loop's code and data come back cold from the caches).
    """
    world, bridge = served.world, served.bridge
    while world.tick < stop and not (done is not None and done()):
        wake_s, last = served.plan(stop)
        pacer.wait(wake_s)
        bridge.hold()
        try:
            while world.tick < last:
                served.tick(pacer.wall_at(world.t_s))
                if done is not None and done():
                    return
        finally:
            bridge.flush()


def _proc_cpu_s(pid: int | None) -> float:
    """CPU seconds (user + system) of process ``pid`` so far (Linux /proc); 0 when unknown."""
    if pid is None:
        return 0.0
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = text.rsplit(")", 1)[1].split()
    # Fields 14 and 15 of stat (utime, stime), counted after the ")" closing the name.
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return float(r.ru_utime + r.ru_stime)


def parse_silence(text: str, bodies: Sequence[str]) -> tuple[str, float]:
    """``BODY@SECONDS`` (``--silence-mocap``) to ``(body, seconds)``; a one-line InputError."""
    body, sep, when = text.partition("@")
    try:
        t = float(when) if sep else 0.0
    except ValueError:
        t = math.nan
    if body not in bodies or not (t >= 0.0 and math.isfinite(t)):
        raise InputError(
            f"--silence-mocap: {text!r}; expected BODY@SECONDS with BODY one of "
            f"{', '.join(bodies)} and SECONDS >= 0"
        )
    return body, t


def parse_body(text: str, bodies: Sequence[str], option: str) -> str:
    """A body name given to ``option`` (e.g. ``--ignore-takeoff``); a one-line InputError."""
    if text not in bodies:
        raise InputError(f"{option}: {text!r}; expected a body, one of {', '.join(bodies)}")
    return text


def export_lines(msgs_dir: Path, master_uri: str) -> list[str]:
    """The shell lines that let ``rostopic echo`` decode the served Navdata."""
    return [
        f"export ROS_MASTER_URI={master_uri}",
        f"export ROS_PACKAGE_PATH={msgs_dir}:$ROS_PACKAGE_PATH",
        f"export PYTHONPATH={msgs_dir}:$PYTHONPATH",
    ]
