"""The trial's plant on ROS 1: whatever answers on the lab's driver and mocap topics.

:class:`RosPlant` is a :class:`testbed.trial.plant.Plant` (the same trial, filters, PD and
recording fly it as the simulated lab): poses from vrpn_client_ros's
``/vrpn_client_node/<body>/pose`` (``geometry_msgs/PoseStamped``), navdata from
ardrone_autonomy's ``/<ns>/ardrone/navdata`` (``ardrone_autonomy/Navdata``), commands out on
``/<ns>/cmd_vel`` (``geometry_msgs/Twist``) and requests on ``/<ns>/ardrone/takeoff|land|reset``
(``std_msgs/Empty``); topic names from the topic map ``testbed replay`` and ``testbed serve``
take (:mod:`testbed.ros.topics`). Against ``testbed serve`` it is a rehearsal; pointed at a
lab's master it flies the lab's drones.

Time: the plant's clock is ROS time since the plant connected: the wall clock, or ``/clock``
when the parameter ``/use_sim_time`` is true (the trial then follows the served world at its
real-time factor). One event per control period (``controller.rate_hz``): :meth:`advance`
waits for the next tick, which runs as soon as the frames it needs have arrived (the mocap
callback wakes it). The ticks sit on a grid of *capture* times (the PoseStamped stamps), one
period apart: a tick waits for every drone's frame captured at its grid point
(:func:`tick_ready`, :func:`tick_grid`), so the arrival jitter of the frames does not move
the ticks' phase. It then applies the safety rules (:mod:`testbed.ros.safety`) and checks that
the plant still answers (navdata of every drone, and ``/clock`` on sim time).

Latency: every mocap message's arrival (wall clock, in rospy's thread) to the publication of
the command the control tick computed from it (the first tick whose filters took that frame);
:meth:`RosPlant.figures` gives p50/p99 in ms.

Checks before any command (:func:`check_graph`, :func:`connect`): the master answers, every
topic has a publisher (or, for commands, a subscriber: the driver) of the driver's type,
every body is seen on the mocap; :func:`dry_run` also measures the rates without sending
anything.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mocap import FrameBatch
from scenarios import InputError, Scenario
from testbed.drone import Mode
from testbed.ros.environment import import_ros_module, import_rospy
from testbed.ros.graph import MasterClient, master_uri_from_env
from testbed.ros.navdata import navdata_class
from testbed.ros.safety import SafetyMonitor, SafetyRules
from testbed.ros.topics import CLOCK_TOPIC, TOPIC_TYPES, DriverTopics
from testbed.trial.plant import Navdata, PlantLostError, SafetyStopError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

NODE_NAME = "testbed_trial"
# How long connect waits for each body's first pose and each drone's first navdata (plant s).
FIRST_MESSAGE_S = 5.0
# How long connect waits for each command topic's subscriber to connect (wall s).
CONNECT_S = 5.0
# No navdata from a drone for this long (plant s): its driver is gone.
NAVDATA_LOST_S = 1.0
# /clock standing still for this long (wall s) on sim time: the simulated lab is gone.
CLOCK_LOST_S = 2.0
# A control tick takes the frames captured from this fraction of a period before its grid
# point on, and waits for them at most this fraction of a period past their usual arrival
# (then it runs without them: a lost frame). A quarter period is half a frame at 100 Hz
# mocap and 50 Hz control, so exactly one capture of each drone falls to each grid point.
TICK_WINDOW = 0.25
# The usual arrival of a frame is its capture time plus this quantile of the recent frames'
# delays (arrival minus capture, plant s), over the last LAG_FRAMES frames: a high one, so
# that a tick does not give up on frames that are merely a little late.
LAG_QUANTILE = 90.0
LAG_FRAMES = 64
# --dry-run listens this long (plant s) to measure each topic's rate.
DRY_RUN_S = 3.0
# ardrone_autonomy's navdata (and imu, odometry) rate: its node's ``looprate``, 50 Hz.
DRIVER_RATE_HZ = 50.0
# A measured rate counts as the nominal one down to this fraction of it (losses, jitter).
RATE_TOLERANCE = 0.5
# The topics the trial reads, and the ones it writes (the driver subscribes to those).
READ = ("pose", "navdata")
WRITTEN = ("cmd_vel", "takeoff", "land", "reset")
# ardrone_autonomy's navdata ``state`` -> the firmware modes the trial knows. 0 (unknown) is
# what a drone in emergency reports; 1 init and 5 test are on the ground; 7 (go to fix
# point) and 9 (looping) fly.
STATE_MODE: dict[int, Mode] = {
    0: Mode.EMERGENCY,
    1: Mode.LANDED,
    2: Mode.LANDED,
    3: Mode.FLYING,
    4: Mode.HOVERING,
    5: Mode.LANDED,
    6: Mode.TAKING_OFF,
    7: Mode.FLYING,
    8: Mode.LANDING,
    9: Mode.FLYING,
}


# -- checks ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicCheck:
    """One check of the graph: the topic, what was expected, what was found, and the verdict."""

    topic: str
    expected: str
    found: str
    ok: bool

    def line(self) -> str:
        """The check as one report line (``ok`` or ``FAIL``, topic, found and expected)."""
        return (
            f"{'ok  ' if self.ok else 'FAIL'} {self.topic}: {self.found}; expected {self.expected}"
        )

    def as_dict(self) -> dict[str, Any]:
        """The check as a dict (for the summary)."""
        return {"topic": self.topic, "expected": self.expected, "found": self.found, "ok": self.ok}


def master_check(master: MasterClient) -> TopicCheck:
    """Whether the master at ``master.uri`` answers."""
    ok = master.answers()
    return TopicCheck(
        f"ROS_MASTER_URI={master.uri}",
        "a running ROS master (roscore, or testbed serve --start-master)",
        "answers" if ok else "no ROS master answers",
        ok,
    )


def check_graph(master: MasterClient, topics: Sequence[DriverTopics]) -> list[TopicCheck]:
    """Check the graph's topics and types without sending anything.

    Every topic the trial reads has a publisher, every one it writes a subscriber (the
    driver), each of the driver's type (the master's registrations; nothing is sent).
    """
    pubs, subs = master.system_state()
    types = master.topic_types()
    alive: dict[str, bool] = {}

    def live(nodes: tuple[str, ...]) -> tuple[str, ...]:
        # A node killed hard leaves its registrations behind: only live ones count.
        for n in nodes:
            if n not in alive:
                alive[n] = master.node_alive(n)
        return tuple(n for n in nodes if alive[n])

    out = []
    for t in topics:
        for key in READ + WRITTEN:
            topic, want = t.topic(key), TOPIC_TYPES[key]
            nodes = live(pubs.get(topic, ()) if key in READ else subs.get(topic, ()))
            role = "publisher" if key in READ else "subscriber (the drone's driver)"
            expected = f"a {role} of {want}"
            if not nodes:
                found = "no " + role.split(" ")[0]
                out.append(TopicCheck(topic, expected, found, False))
            elif types.get(topic) != want:
                found = f"type {types.get(topic)} ({', '.join(nodes)})"
                out.append(TopicCheck(topic, expected, found, False))
            else:
                out.append(TopicCheck(topic, expected, f"{want} from {', '.join(nodes)}", True))
    return out


def refuse_bad_graph(master: MasterClient, topics: Sequence[DriverTopics]) -> None:
    """Raise the first failed check as one line (before any command is sent).

    Raises:
        scenarios.InputError: no master, a topic missing or of the wrong type.
    """
    m = master_check(master)
    if not m.ok:
        raise InputError(f"{m.topic}: {m.found}; expected {m.expected}")
    for c in check_graph(master, topics):
        if not c.ok:
            raise InputError(f"{c.topic}: {c.found}; expected {c.expected}")


# -- the clock ------------------------------------------------------------------------------
class _Clock:
    """ROS time (wall, or /clock on sim time) since ``t0``, and waiting on it."""

    def __init__(self, rospy: Any, sim_time: bool) -> None:
        self.rospy = rospy
        self.sim_time = sim_time
        self._cond = import_ros_module("rospy.rostime").get_rostime_cond()
        self.t0 = 0.0  # set by start

    def raw(self) -> float:
        return float(self.rospy.get_time())

    def now(self) -> float:
        return self.raw() - self.t0

    def start(self, wait_s: float) -> None:
        """Sim time: wait (wall) for the first /clock, then count from it."""
        if not self.sim_time:
            self.t0 = self.raw()
            return
        end = time.monotonic() + wait_s
        while self.raw() <= 0.0:
            if time.monotonic() > end:
                raise InputError(
                    f"{CLOCK_TOPIC}: no clock within {wait_s} s; expected the simulated lab's "
                    "clock (the parameter /use_sim_time is true)"
                )
            time.sleep(0.01)
        self.t0 = self.raw()

    def wait_until(self, t_s: float, ready: Callable[[float], bool] | None = None) -> float:
        """Return once ROS time reaches ``t_s`` (plant seconds), or as soon as ``ready(now)``.

        ``ready`` is called with the lock of :attr:`cond` held; whoever makes it true must
        ``notify_all`` that condition (the mocap callback does), so no wake-up is missed.

        Returns:
            the plant time it returned at.

        Raises:
            PlantLostError: on sim time, /clock stood still for :data:`CLOCK_LOST_S` (wall).
        """
        last, since = self.now(), time.monotonic()
        while True:
            with self._cond:
                now = self.now()
                if now >= t_s or (ready is not None and ready(now)):
                    return now
                if not self.sim_time:
                    # Wall clock: sleep until the deadline unless a frame wakes us first.
                    self._cond.wait(t_s - now)
                    continue
                self._cond.wait(0.05)  # /clock notifies this condition at every tick
            if now != last:
                last, since = now, time.monotonic()
            elif time.monotonic() - since > CLOCK_LOST_S:
                raise PlantLostError(
                    f"{CLOCK_TOPIC}: stood still for {CLOCK_LOST_S} s at t = {now:.2f} s; "
                    "the simulated lab (testbed serve) stopped"
                )

    @property
    def cond(self) -> Any:
        """The condition :meth:`wait_until` waits on (rospy's clock condition)."""
        return self._cond


# -- when a control tick runs ----------------------------------------------------------------
def tick_ready(
    now_s: float,
    grid_s: float,
    last_capture_s: FloatArray,
    last_arrival_s: FloatArray,
    period_s: float,
) -> bool:
    """Whether the control tick on the capture-time grid point ``grid_s`` can run at ``now_s``.

    It can once every drone heard in the last two periods has a frame captured at or after
    ``grid_s`` minus :data:`TICK_WINDOW` periods, and at least one drone has. Times in plant
    seconds; ``last_capture_s`` (n,): each drone's newest capture stamp, ``last_arrival_s``
    (n,): its newest frame's arrival (-inf before any).
    """
    fresh = last_capture_s >= grid_s - TICK_WINDOW * period_s
    expected = last_arrival_s >= now_s - 2.0 * period_s
    return bool(fresh.any() and (fresh | ~expected).all())


def tick_grid(
    last_grid_s: float,
    now_s: float,
    lag_s: float,
    newest_capture_s: float,
    newest_arrival_s: float,
    period_s: float,
) -> float:
    """The capture-time grid point of the next control tick (plant seconds).

    One period after the last one's (``last_grid_s``), unless the grid and the frames part:

    - the frames flow (one arrived within the last period) and the tick's frames would have
      arrived more than :data:`TICK_WINDOW` periods ago (``lag_s``: the usual arrival delay),
      i.e. the trial ran late: the grid moves to the newest capture (the tick runs on it at
      once);
    - the frames flow and the grid point is more than a period past the newest capture (the
      capture clock jumped back, or the grid started off the frames): it moves to one period
      after the newest capture;
    - no frames flow and the grid point is past: whole periods are skipped, keeping the grid.
    """
    grid = last_grid_s + period_s
    window = TICK_WINDOW * period_s
    late = grid + lag_s + window < now_s
    if newest_arrival_s >= now_s - period_s:
        if late:
            return newest_capture_s
        if grid - window > newest_capture_s + period_s:
            return newest_capture_s + period_s
        return grid
    if late:
        grid += (math.floor((now_s - lag_s - window - grid) / period_s) + 1) * period_s
    return grid


def tick_deadline_s(grid_s: float, lag_s: float, period_s: float) -> float:
    """When the tick on ``grid_s`` gives up on its frames (plant seconds).

    :data:`TICK_WINDOW` periods past their usual arrival, ``lag_s`` after their capture.
    """
    return grid_s + lag_s + TICK_WINDOW * period_s


def usual_lag_s(lag_ring_s: FloatArray, frames: int) -> float:
    """A frame's usual delay, arrival minus capture (plant s; 0 before any frame).

    The :data:`LAG_QUANTILE` quantile of the ring of the last :data:`LAG_FRAMES` delays
    (``lag_ring_s``), of which the first ``frames`` are filled.
    """
    n = min(frames, LAG_FRAMES)
    return float(np.percentile(lag_ring_s[:n], LAG_QUANTILE)) if n else 0.0


def capture_s(stamp_s: float, t0_s: float, arrival_s: float) -> float:
    """A frame's capture time in plant seconds: its stamp (ROS s) since ``t0_s``.

    An unstamped frame (stamp 0, as a node that never sets its header sends) counts as
    captured at its arrival (``arrival_s``, plant s), as vrpn_client_ros stamps its own.
    """
    return stamp_s - t0_s if stamp_s > 0.0 else arrival_s


# -- the plant ------------------------------------------------------------------------------
class _Mailbox:
    """What rospy's threads heard, for the trial's thread (appends to a deque are atomic)."""

    def __init__(self, n: int) -> None:
        # (body index, capture s, arrival plant s, arrival wall perf_counter, x, y, z, qx..qw)
        self.poses: collections.deque[tuple[float, ...]] = collections.deque()
        self.last_pose_s = np.full(n, -math.inf)  # each drone's newest arrival, plant s
        self.last_capture_s = np.full(n, -math.inf)  # and its last frame's capture stamp
        # Arrival minus capture of the last LAG_FRAMES frames (a ring), plant s.
        self.lag_s = np.full(LAG_FRAMES, math.nan)
        self.frames = 0
        self.position_m = np.full((n, 3), math.nan)
        self.state = np.full(n, -1, dtype=np.int64)
        self.battery = np.full(n, math.nan)
        self.last_navdata_s = np.full(n, -math.inf)
        self.counts: collections.Counter[str] = collections.Counter()
        self.lock = threading.Lock()


class RosPlant:
    """The lab's drones on ROS (see the module doc). Build with :func:`connect`."""

    def __init__(
        self,
        scenario: Scenario,
        topics: Sequence[DriverTopics],
        rospy: Any,
        clock: _Clock,
        mail: _Mailbox,
        subscribers: list[Any],
    ) -> None:
        self.s = scenario
        self.topics = tuple(topics)
        self.names = tuple(t.uav for t in topics)
        self.n = len(self.names)
        self.rospy = rospy
        self.clock = clock
        self.mail = mail
        self._subs = subscribers
        geometry = import_ros_module("geometry_msgs.msg")
        std = import_ros_module("std_msgs.msg")
        self._twist, self._empty = geometry.Twist, std.Empty
        pub = rospy.Publisher
        self._cmd = [
            pub(t.cmd_vel, geometry.Twist, queue_size=10, tcp_nodelay=True) for t in topics
        ]
        self._req = {
            k: [pub(t.topic(k), std.Empty, queue_size=10) for t in topics]
            for k in ("takeoff", "land", "reset")
        }
        self.period_s = 1.0 / scenario.controller.rate_hz
        self.safety = SafetyMonitor(
            SafetyRules.from_scenario(scenario), self.names, tuple(t.pose for t in topics)
        )
        self._event = 0
        self._t = clock.now()
        self._grid = self._t
        self._hold = np.zeros(self.n, dtype=bool)
        self._stopped = False
        self._closed = False
        self._batch_wall: list[float] = []  # arrival (wall) of the frames of the last batch
        self._batch_plant: list[float] = []
        self.latency_ms: list[float] = []
        self.latency_plant_s: list[float] = []
        self.min_separation_m = math.inf
        self.commands_sent = 0
        self._everyone = np.ones(self.n, dtype=bool)

    # -- setup -----------------------------------------------------------------------------
    def wait_for_drivers(self, connect_s: float, first_s: float) -> None:
        """Every command topic's driver connected, every body's pose and every navdata heard.

        Raises:
            scenarios.InputError: a driver not connected, a body not seen on the mocap, a
                drone without navdata (one line naming the topic).
        """
        end = time.monotonic() + connect_s
        for pubs in [self._cmd, *self._req.values()]:
            for p in pubs:
                while p.get_num_connections() < 1:
                    if time.monotonic() > end:
                        raise InputError(
                            f"{p.resolved_name}: no subscriber connected within {connect_s} s; "
                            "expected the drone's driver (ardrone_autonomy) listening"
                        )
                    time.sleep(0.02)
        t_end = self.clock.now() + first_s
        wall_end = time.monotonic() + max(first_s, CLOCK_LOST_S) * 4.0
        while True:
            seen = np.isfinite(self.mail.last_pose_s)
            heard = np.isfinite(self.mail.last_navdata_s)
            if seen.all() and heard.all():
                break
            if self.clock.now() > t_end or time.monotonic() > wall_end:
                i = int(np.flatnonzero(~seen)[0]) if not seen.all() else -1
                if i >= 0:
                    t = self.topics[i]
                    raise InputError(
                        f"{t.pose}: no pose within {first_s} s; expected mocap body "
                        f"{t.body!r} (UAV {t.uav}) in view"
                    )
                t = self.topics[int(np.flatnonzero(~heard)[0])]
                raise InputError(
                    f"{t.navdata}: no navdata within {first_s} s; expected the driver of "
                    f"{t.uav} publishing {TOPIC_TYPES['navdata']}"
                )
            time.sleep(0.01)
        self._t = self.clock.now()
        self._restart_grid()

    # -- Plant: time -----------------------------------------------------------------------
    def start(self) -> None:
        # What arrived while the team trained is history: the filters start from the last
        # pose (kept in the mailbox), the events from now.
        """Begin the plant's events now (after any setup, e.g. training the team)."""
        self.mail.poses.clear()
        self._t = self.clock.now()
        self._restart_grid()

    def _restart_grid(self) -> None:
        """Count the ticks' grid from the newest capture (from now before any frame)."""
        newest = float(self.mail.last_capture_s.max())
        self._grid = newest if math.isfinite(newest) else self._t

    @property
    def t_s(self) -> float:
        """The plant's time now, seconds."""
        return self._t

    @property
    def event(self) -> int:
        """An index of the current event, increasing with each :meth:`advance`."""
        return self._event

    @property
    def floor_z_m(self) -> float:
        """A landed drone's body height above the floor, m."""
        return 0.5 * self.s.drone.hull_height_m

    def deadline_s(self, seconds: float) -> float:
        """The plant time ``seconds`` from now, on the plant's own time grid."""
        return self._t + seconds

    def sense(self) -> float | None:
        """Do the plant's own work due at the current event (once per event)."""
        return self._t  # every event is a control tick

    def advance(self) -> None:
        """Run the plant to its next event: the next control tick.

        The tick's grid point is one period of capture time after the last one's
        (:func:`tick_grid`); it runs as soon as every drone still heard has a frame of that
        capture (:func:`tick_ready`; at once, not at the next poll), else :data:`TICK_WINDOW`
        periods after the frames' usual arrival (a lost frame). At 100 Hz mocap and 50 Hz
        control it runs on every other capture, as the frames arrive, whatever their jitter.
        """
        mail = self.mail
        now = self.clock.now()
        lag = usual_lag_s(mail.lag_s, mail.frames)
        grid = tick_grid(
            self._grid,
            now,
            lag,
            float(mail.last_capture_s.max()),
            float(mail.last_pose_s.max()),
            self.period_s,
        )

        def frames_in(now: float) -> bool:
            return tick_ready(now, grid, mail.last_capture_s, mail.last_pose_s, self.period_s)

        self._t = self.clock.wait_until(tick_deadline_s(grid, lag, self.period_s), frames_in)
        self._grid = grid
        self._event += 1
        self._check_alive()
        self._apply_safety()

    def _check_alive(self) -> None:
        quiet = self._t - self.mail.last_navdata_s > NAVDATA_LOST_S
        if quiet.any():
            t = self.topics[int(np.flatnonzero(quiet)[0])]
            raise PlantLostError(
                f"{t.navdata}: no navdata for more than {NAVDATA_LOST_S} s at t = "
                f"{self._t:.2f} s; the driver of {t.uav} stopped"
            )

    def _apply_safety(self) -> None:
        mode = self.navdata()
        with self.mail.lock:
            last = self.mail.last_pose_s.copy()
            pos = self.mail.position_m.copy()
        v = self.safety.check(self._t, last, pos, mode.mode, mode.battery_percent)
        newly_held = v.hold & ~self._hold
        for i in np.flatnonzero(newly_held):
            log.warning("t=%.2f s: %s blind (no mocap): hovering", self._t, self.names[i])
        self._hold = v.hold
        if v.land.any():
            self._hold_zero(v.land)
            self.land(v.land)
        if v.stop is not None and not self._stopped:
            self._stopped = True
            raise SafetyStopError(v.stop)

    def _hold_zero(self, mask: BoolArray) -> None:
        for i in np.flatnonzero(mask):
            self._cmd[i].publish(self._twist())

    # -- Plant: sensing --------------------------------------------------------------------
    def arrived(self) -> FrameBatch:
        """Mocap frames that arrived since the last call, in arrival order."""
        q = self.mail.poses
        rows = []
        while q:
            rows.append(q.popleft())
        if not rows:
            self._batch_wall, self._batch_plant = [], []
            return FrameBatch.empty(self.names)
        a = np.asarray(rows, dtype=float)
        self._batch_plant = a[:, 2].tolist()
        self._batch_wall = a[:, 3].tolist()
        if self.n > 1:
            with self.mail.lock:
                pos = self.mail.position_m.copy()
            if np.isfinite(pos).all():
                d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
                closest = float(d[np.triu_indices(self.n, 1)].min())
                self.min_separation_m = min(self.min_separation_m, closest)
        return FrameBatch.of_arrays(
            self.names,
            a[:, 0].astype(np.int64),
            a[:, 1].copy(),
            a[:, 2].copy(),
            a[:, 4:7].copy(),
            a[:, 7:11].copy(),
        )

    def positions_m(self) -> FloatArray:
        """(n, 3) m: each drone's last mocap position."""
        with self.mail.lock:
            return self.mail.position_m.copy()

    def truth(self) -> None:
        """None: a lab has no ground truth."""
        return None

    def navdata(self) -> Navdata:
        """Each drone's firmware state and battery at the current event."""
        with self.mail.lock:
            state = self.mail.state.copy()
            battery = self.mail.battery.copy()
        mode = np.array([int(STATE_MODE.get(int(c), Mode.LANDED)) for c in state], np.int8)
        return Navdata(mode, battery)

    # -- Plant: commanding -----------------------------------------------------------------
    def send_command(self, command: FloatArray) -> None:
        """Send (n, 4) normalised commands (cmd_vel: pitch, roll, climb, yaw rate in [-1, 1])."""
        cmd = np.minimum(np.maximum(np.asarray(command, dtype=float), -1.0), 1.0)
        cmd[self._hold] = 0.0  # a blind drone hovers on its own firmware
        for i in range(self.n):
            m = self._twist()
            # cmd_vel: linear.x pitch (forward), linear.y roll (left), linear.z climb, angular.z yaw.
            m.linear.x, m.linear.y, m.linear.z = cmd[i, 1], cmd[i, 0], cmd[i, 2]
            m.angular.z = cmd[i, 3]
            self._cmd[i].publish(m)
        self.commands_sent += self.n
        if self._batch_wall:
            done = time.perf_counter()
            self.latency_ms.extend((done - a) * 1e3 for a in self._batch_wall)
            now = self.clock.now()
            self.latency_plant_s.extend(now - a for a in self._batch_plant)
            self._batch_wall, self._batch_plant = [], []

    def _request(self, kind: str, mask: ArrayLike | None) -> BoolArray:
        m = self._everyone if mask is None else np.asarray(mask, dtype=bool)
        for i in np.flatnonzero(m):
            self._req[kind][i].publish(self._empty())
        return m

    def takeoff(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to take off."""
        m = self._request("takeoff", mask)
        self.safety.takeoff_requested(self._t, m)

    def land(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to land."""
        self._request("land", mask)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to leave emergency."""
        self._request("reset", mask)

    def show_targets(self, points_m: FloatArray) -> None:
        """Nothing to show: no GUI (the lab's own rviz shows /tf)."""
        pass  # no GUI: the lab's own rviz shows /tf

    # -- figures ---------------------------------------------------------------------------
    def mocap_counts(self) -> dict[str, int]:
        # A lab's mocap drops lost frames silently: only what arrived is known.
        """Frames captured (or received), lost (or outside the volume) and occluded."""
        return {"captured": int(self.mail.counts["pose"]), "lost": 0, "occluded": 0}

    def link_counts(self) -> dict[str, int]:
        """Command packets sent and lost on the link."""
        return {"sent": self.commands_sent, "lost": 0}

    def figures(self) -> dict[str, object]:
        """The plant's own figures for the trial summary (``plant``: its kind, and more)."""
        return {
            "plant": "ros",
            "use_sim_time": self.clock.sim_time,
            **latency_figures(self.latency_ms, self.latency_plant_s, self.period_s),
            "messages_received": dict(sorted(self.mail.counts.items())),
            "safety_events": list(self.safety.events),
        }

    def close(self) -> None:
        """Release the plant (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.unregister()
        for pubs in [self._cmd, *self._req.values()]:
            for p in pubs:
                with contextlib.suppress(Exception):
                    p.unregister()


def latency_figures(
    latency_ms: Sequence[float], latency_plant_s: Sequence[float], period_s: float
) -> dict[str, float]:
    """p50 and p99 of the mocap-to-command latency.

    p50 and p99 of the mocap-to-command latency: wall ms (``latency_ms_p50``,
    ``latency_ms_p99``) and in control periods of plant time (``latency_periods_p99``);
    NaN without samples.
    """
    if not len(latency_ms):
        return {
            "latency_ms_p50": math.nan,
            "latency_ms_p99": math.nan,
            "latency_periods_p99": math.nan,
        }
    wall = np.asarray(latency_ms)
    plant = np.asarray(latency_plant_s)
    return {
        "latency_ms_p50": float(np.percentile(wall, 50)),
        "latency_ms_p99": float(np.percentile(wall, 99)),
        "latency_periods_p99": float(np.percentile(plant, 99) / period_s),
        "latency_samples": float(len(wall)),
    }


# -- connecting -----------------------------------------------------------------------------
def _init_node(rospy: Any) -> None:
    if not rospy.core.is_initialized():
        rospy.init_node(NODE_NAME, anonymous=True, disable_signals=True)


def _subscribe(
    rospy: Any, topics: Sequence[DriverTopics], clock: _Clock, mail: _Mailbox
) -> list[Any]:
    geometry = import_ros_module("geometry_msgs.msg")
    nav_cls = navdata_class()
    subs = []
    for i, t in enumerate(topics):

        def on_pose(msg: Any, i: int = i) -> None:
            wall = time.perf_counter()
            now = clock.now()
            p, o = msg.pose.position, msg.pose.orientation
            cap = capture_s(msg.header.stamp.to_sec(), clock.t0, now)
            mail.poses.append((i, cap, now, wall, p.x, p.y, p.z, o.x, o.y, o.z, o.w))
            with mail.lock:
                mail.last_pose_s[i] = now
                mail.last_capture_s[i] = cap  # one connection per topic: in order
                mail.lag_s[mail.frames % LAG_FRAMES] = now - cap
                mail.frames += 1
                mail.position_m[i] = (p.x, p.y, p.z)
            mail.counts["pose"] += 1
            with clock.cond:  # a control tick may be waiting for this frame
                clock.cond.notify_all()

        def on_navdata(msg: Any, i: int = i) -> None:
            now = clock.now()
            with mail.lock:
                mail.state[i] = int(msg.state)
                mail.battery[i] = float(msg.batteryPercent)
                mail.last_navdata_s[i] = now
            mail.counts["navdata"] += 1

        subs.append(rospy.Subscriber(t.pose, geometry.PoseStamped, on_pose, tcp_nodelay=True))
        subs.append(rospy.Subscriber(t.navdata, nav_cls, on_navdata, tcp_nodelay=True))
    return subs


def connect(
    scenario: Scenario,
    topics: Sequence[DriverTopics],
    *,
    master_uri: str | None = None,
    first_message_s: float = FIRST_MESSAGE_S,
) -> RosPlant:
    """Check the graph, join it and wait for every drone and driver.

    Check the graph, join it as a node, and wait until every drone is heard and every
    driver listens; nothing is sent before that.

    Raises:
        scenarios.InputError: no master, a topic missing or of the wrong type, a driver not
            listening, a body not seen on the mocap (one line naming the topic).
    """
    master = MasterClient(master_uri or master_uri_from_env())
    refuse_bad_graph(master, topics)
    rospy = import_rospy()
    _init_node(rospy)
    sim_time = bool(master.get_param("/use_sim_time", False))
    clock = _Clock(rospy, sim_time)
    clock.start(first_message_s)
    mail = _Mailbox(len(topics))
    subs = _subscribe(rospy, topics, clock, mail)
    plant = RosPlant(scenario, topics, rospy, clock, mail, subs)
    try:
        plant.wait_for_drivers(CONNECT_S, first_message_s)
    except BaseException:
        plant.close()
        raise
    log.info(
        "ROS plant: %d drones on %s (%s)", plant.n, master.uri, "sim time" if sim_time else "wall"
    )
    return plant


def dry_run(
    scenario: Scenario,
    topics: Sequence[DriverTopics],
    window_s: float,
    *,
    master_uri: str | None = None,
) -> list[TopicCheck]:
    """Report every topic, type and rate without sending anything.

    Every topic's publisher or subscriber and type, and the rates of what the drones
    publish over ``window_s`` (plant s), without sending anything.
    """
    master = MasterClient(master_uri or master_uri_from_env())
    m = master_check(master)
    if not m.ok:
        return [m]
    checks = [m, *check_graph(master, topics)]
    rospy = import_rospy()
    _init_node(rospy)
    sim_time = bool(master.get_param("/use_sim_time", False))
    clock = _Clock(rospy, sim_time)
    try:
        clock.start(window_s)
    except InputError as exc:
        return [*checks, TopicCheck(CLOCK_TOPIC, "a clock (use_sim_time is true)", str(exc), False)]
    counts: collections.Counter[str] = collections.Counter()
    classes = {
        "pose": import_ros_module("geometry_msgs.msg").PoseStamped,
        "navdata": navdata_class(),
        "imu": import_ros_module("sensor_msgs.msg").Imu,
        "odometry": import_ros_module("nav_msgs.msg").Odometry,
    }
    subs = []
    for t in topics:
        for key, cls in classes.items():
            topic = t.topic(key)

            def count(_msg: Any, topic: str = topic) -> None:
                counts[topic] += 1

            subs.append(rospy.Subscriber(topic, cls, count))
    time.sleep(0.2)  # let the subscribers connect before counting
    counts.clear()
    t0, wall0 = clock.now(), time.monotonic()
    while clock.now() - t0 < window_s and time.monotonic() - wall0 < 4 * window_s + CLOCK_LOST_S:
        time.sleep(0.02)
    elapsed = max(clock.now() - t0, 1e-9)
    for s in subs:
        s.unregister()
    nominal = {
        "pose": float(scenario.mocap.rate_hz),
        "navdata": DRIVER_RATE_HZ,
        "imu": DRIVER_RATE_HZ,
        "odometry": DRIVER_RATE_HZ,
    }
    for t in topics:
        for key in classes:
            topic = t.topic(key)
            rate = counts[topic] / elapsed
            want = nominal[key]
            checks.append(
                TopicCheck(
                    topic,
                    f"{TOPIC_TYPES[key]} at about {want:g} Hz (at least {RATE_TOLERANCE * want:g})",
                    f"{rate:.1f} Hz over {elapsed:.1f} s",
                    rate >= RATE_TOLERANCE * want,
                )
            )
    return checks


def measure_latency(
    scenario: Scenario,
    topics: Sequence[DriverTopics],
    seconds: float,
    *,
    master_uri: str | None = None,
) -> dict[str, float]:
    """Mocap-to-command latency of the trial's control loop against a running lab.

    The lab (e.g. ``testbed serve``) runs, its drones landed: the trial's flight loop
    (filters, PD) runs on every pose for ``seconds`` (plant s), holding, so only zero
    commands go out (a landed AR.Drone ignores cmd_vel); nothing is recorded.

    Returns:
        :func:`latency_figures` of every mocap message received meanwhile.
    """
    import tempfile

    from scenarios import with_overrides
    from testbed.recorder import open_recorder
    from testbed.trial.flight import FlightLoop

    quiet = with_overrides(scenario, {"recording.enabled": False}, "latency measurement")
    plant = connect(quiet, topics, master_uri=master_uri)
    with (
        tempfile.TemporaryDirectory() as tmp,
        open_recorder(Path(tmp), quiet) as rec,
        FlightLoop.around(quiet, plant, rec) as loop,
    ):
        loop.run_for(seconds)
        return latency_figures(plant.latency_ms, plant.latency_plant_s, plant.period_s)
