"""The recorder: everything a flying run sees, streamed into one bag in its run folder.

Usage (a trial, a tuning run, a replay's re-simulation)::

    with open_recorder(run.path, scenario, fmt=args.bag_format) as rec:   # closed on any exit
        rec.record_frames(batch)                           # mocap frames as they arrive
        rec.record_commands(t_s, names, cmd)               # (n, 4) commands sent
        rec.record_estimates(t_s, bank.estimate(t_s))      # filter estimates
        rec.record_ground_truth(t_s, world.state())        # true state (decimated)
        rec.record_decision(t_s, step, s, a, s1, gr, cov, ovl) # one learner step
        rec.record_request(t_s, names, "takeoff")          # ardrone_autonomy take-off/land/reset
    rec.path, rec.counts

Topics (``mocap.bags.messages``): ``/vrpn_client_node/<body>/pose``, ``/<body>/cmd_vel``,
``/<body>/estimate``, ``/<body>/ground_truth``, ``/<body>/ardrone/{takeoff,land,reset}``
(``std_msgs/Empty``, as ardrone_autonomy receives them), ``/testbed/decision``, the 3-D scene on
``/testbed/scene`` (``visualization_msgs/MarkerArray``) and ``/tf`` (``tf2_msgs/TFMessage``:
``world`` to each body, true, and to ``<body>/estimate``; :mod:`testbed.live.markers`), and the
resolved scenario on ``/testbed/scenario`` at the run's start. Stamps are integer nanoseconds on an epoch
clock: the run's time plus its start (``recording.start_time``, else the wall clock when the
bag opens, :func:`epoch_ns_of`); a mocap frame is logged at its arrival time with its capture
time in the header.

Who writes the bag: by default a writer process (``[recording] writer = "process"``,
:class:`mocap.bags.writer_process.ProcessBagWriter`), as a lab records with ``rosbag record``; each
call here packs its arrays into one message group (:func:`mocap.bags.messages.expand_group`) and
hands it over. ``writer = "inline"`` writes the same bag in this process
(:class:`mocap.bags.bagfile.BagWriter`).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import functools
import logging
import math
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mocap.bags import BAG_FORMATS, BagFormat, BagWriter, ProcessBagWriter, bag_path, check_format
from mocap.bags import messages as msgs
from mocap.bags.rosmsg import POSE_MSGTYPE
from mocap.bags.wire_kernels import estimate_values, odometry_values
from mocap.filters import Estimate
from mocap.frames import FrameBatch
from scenarios import Scenario, to_toml
from scenarios.run import Recording
from testbed.drone.state import WorldState
from testbed.live.markers import SCENE_PERIOD_S, BagScene
from testbed.live.scene import WORLD_FRAME, yaw_quaternions
from testbed.live.server import LiveView

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BAG_STEM = "trial"
# Either writer: the same calls, the same bag (mocap.bags.writer_process).
AnyBagWriter = BagWriter | ProcessBagWriter


def add_bag_format(parser: argparse.ArgumentParser) -> None:
    """``--bag-format {mcap,sqlite3,ros1}`` (default: the scenario's ``recording.bag_format``)."""
    parser.add_argument(
        "--bag-format",
        choices=BAG_FORMATS,
        default=None,
        help="bag storage: ROS 2 mcap (default), ROS 2 sqlite3, or ROS 1 .bag",
    )


def resolve_format(recording: Recording, fmt: str | None) -> BagFormat:
    """The bag format: ``fmt`` when given (``--bag-format``), else the scenario's."""
    return check_format(fmt if fmt is not None else recording.bag_format)


def _to_ns(t_s: float) -> int:
    return round(float(t_s) * msgs.NS_PER_S)


def epoch_ns_of(recording: Recording) -> int:
    """The bag's clock at the run's t = 0: ``recording.start_time``, else now (epoch ns)."""
    if recording.start_time is None:
        return time.time_ns()
    d = recording.start_time - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (d.days * 86_400 + d.seconds) * msgs.NS_PER_S + d.microseconds * 1000


@functools.cache
def _rows(n: int) -> list[int]:
    """``[0, 1, ..., n - 1]``: every row of a group (shared, never changed)."""
    return list(range(n))


class Recorder:
    """Writes a run's messages into an open bag writer (or nothing when None).

    Args:
        writer: the open :class:`mocap.bags.bagfile.BagWriter` or
            :class:`mocap.bags.writer_process.ProcessBagWriter`, or None when recording is disabled
            (every call is then a no-op).
        recording: the scenario's ``[recording]`` section (ground truth on/off and its rate).
        live: the live view (``--live``) every call is also handed to, or None.
        epoch_ns: the bag's clock at the run's t = 0 (integer epoch nanoseconds): every stamp
            is this plus the run's time.
        scenario: the run's scenario, for the scene and ``/tf`` in the bag (None: neither).
    """

    def __init__(
        self,
        writer: AnyBagWriter | None,
        recording: Recording,
        live: LiveView | None = None,
        epoch_ns: int = 0,
        scenario: Scenario | None = None,
    ) -> None:
        self.writer = writer
        self.recording = recording
        self.live = live
        self.epoch_ns = int(epoch_ns)
        # The 3-D scene and /tf in the bag (testbed.live.markers), built from what is recorded.
        self._scene = None if writer is None or scenario is None else BagScene(scenario)
        self._est_tf_next_s = -math.inf
        self._gt_period_ns = msgs.NS_PER_S // recording.ground_truth_hz
        self._gt_next_ns: int | None = None
        # Below this time (seconds) a ground-truth call certainly falls in the period of
        # the last state written (the exact test in nanoseconds decides near it).
        self._gt_skip_below_s = -math.inf
        self._topics: dict[tuple[str, str], str] = {}
        self._groups: dict[tuple[str, tuple[str, ...]], tuple[str, ...]] = {}

    def _ns(self, t_s: float) -> int:
        """The stamp of the run's time ``t_s`` (seconds): epoch integer nanoseconds."""
        return self.epoch_ns + round(float(t_s) * msgs.NS_PER_S)

    @property
    def enabled(self) -> bool:
        """Whether anything is recorded: a bag being written, or a live view streamed."""
        return self.writer is not None or self.live is not None

    @property
    def path(self) -> Path | None:
        """The bag's path (None when not recording)."""
        return None if self.writer is None else self.writer.path

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return {} if self.writer is None else dict(self.writer.counts)

    def _topic(self, kind: str, body: str) -> str:
        key = (kind, body)
        topic = self._topics.get(key)
        if topic is None:
            topic = {
                "cmd": msgs.cmd_topic,
                "est": msgs.estimate_topic,
                "gt": msgs.ground_truth_topic,
            }[kind](body)
            self._topics[key] = topic
        return topic

    def _group_topics(self, kind: str, bodies: Sequence[str]) -> tuple[str, ...]:
        """The topics of ``kind`` (cmd, est, gt) of ``bodies``, in their order (cached)."""
        key = (kind, tuple(bodies))
        topics = self._groups.get(key)
        if topics is None:
            topics = self._groups[key] = tuple(self._topic(kind, b) for b in key[1])
        return topics

    def record_scenario(self, scenario: Scenario, t_s: float = 0.0) -> None:
        """The resolved scenario as TOML text on ``/testbed/scenario``."""
        if self.writer is not None:
            self.writer.write(
                msgs.SCENARIO_TOPIC,
                msgs.STRING,
                self._ns(t_s),
                msgs.string_msg(to_toml(scenario)),
            )

    def record_frames(self, frames: FrameBatch) -> None:
        """Mocap frames as emitted (lost frames are simply absent), logged at their arrival time."""
        if self.live is not None and len(frames):
            self.live.frames(frames)
        w = self.writer
        if w is None or not len(frames):
            return
        payload = msgs.pose_group_payload(frames, self.epoch_ns)
        w.write_group("pose", POSE_MSGTYPE, msgs.pose_topics(frames.bodies), payload[0], payload)

    def record_commands(self, t_s: float, names: Sequence[str], cmd: FloatArray) -> None:
        """Commands sent at ``t_s``: ``cmd`` (n, 4) rows in the drone's order, each in [-1, 1].

        The order is ardrone_autonomy's ``(linear.y, linear.x, linear.z, angular.z)``
        (``testbed.drone.firmware``); one ``/<name>/cmd_vel`` Twist per drone.
        """
        if self.live is not None:
            self.live.commands(t_s, names, cmd)
        w = self.writer
        if w is None:
            return
        n = len(names)
        raw = np.asarray(cmd, dtype=np.float64).reshape(n, 4).tobytes()
        topics = self._group_topics("cmd", names)
        w.write_group("twist", msgs.TWIST, topics, _rows(n), (self._ns(t_s), raw))

    def record_request(self, t_s: float, names: Sequence[str], kind: str) -> None:
        """Requests sent at ``t_s`` to the drones ``names``.

        ``kind`` ``takeoff``, ``land`` or ``reset`` (ardrone_autonomy's emergency toggle); one
        ``std_msgs/Empty`` on ``/<name>/ardrone/<kind>`` per drone (ardrone_autonomy's topics).
        """
        if kind not in msgs.REQUEST_KINDS:
            raise ValueError(
                f"request kind {kind!r}; expected one of {', '.join(msgs.REQUEST_KINDS)}"
            )
        w = self.writer
        if w is None:
            return
        stamp = self._ns(t_s)
        data = msgs.empty_bytes(w.encoding)
        for name in names:
            w.write_raw(msgs.request_topic(name, kind), msgs.EMPTY, stamp, data)

    def warm_up(self, estimate: Estimate) -> None:
        """Load (or compile) the compiled packers before the run's clock runs.

        ``estimate``: one as the flight's filter bank gives (its shapes): the first
        estimates and ground truth of a flight then do not wait for numba (seconds with a
        cold cache, at a real-time plant's first control tick).
        """
        if self.writer is None:
            return
        c = np.ascontiguousarray  # as record_estimates passes them
        e = estimate
        estimate_values(
            c(e.position_m), c(e.yaw_rad), c(e.velocity_m_s), c(e.yaw_rate_rad_s), c(e.covariance)
        )
        # Ground truth as the simulated world gives it (read-only views of its state) and as
        # contiguous arrays: both specialisations loaded.
        n = len(e.bodies)
        rows = np.zeros((n, 13))
        rows[:, 6] = 1.0
        views = [rows[:, 0:3], rows[:, 3:7], rows[:, 7:10], rows[:, 10:13]]
        odometry_values(*(np.ascontiguousarray(v) for v in views))
        for v in views:
            v.setflags(write=False)
        odometry_values(*views)

    def record_estimates(self, t_s: float, estimate: Estimate) -> None:
        """The filter bank's estimates at ``t_s`` (bodies without an accepted frame skipped)."""
        if self.live is not None:
            self.live.estimates(t_s, estimate)
        w = self.writer
        if w is None:
            return
        valid = estimate.valid.tolist()
        if not valid:
            return
        if all(valid):
            rows = _rows(len(valid))
        else:
            rows = [i for i, ok in enumerate(valid) if ok]
            if not rows:
                return
        # All bodies in one compiled call (the values of msgs.estimate_row, bit for bit).
        c = np.ascontiguousarray  # one compiled specialisation, the one warm_up loaded
        raw = estimate_values(
            c(estimate.position_m),
            c(estimate.yaw_rad),
            c(estimate.velocity_m_s),
            c(estimate.yaw_rate_rad_s),
            c(estimate.covariance),
        ).tobytes()
        bodies = estimate.bodies
        payload = (self._ns(t_s), bodies, rows, raw)
        w.write_group("odometry", msgs.ODOMETRY, self._group_topics("est", bodies), rows, payload)
        if self._scene is not None:
            tf_due = t_s >= self._est_tf_next_s  # the estimated frames at the scene's rate
            # The estimates place the scene only until a true pose is known.
            if tf_due or not self._scene.follows_truth:
                names = [bodies[i] for i in rows]
                pos = np.asarray(estimate.position_m)[rows]
                if tf_due:
                    self._est_tf_next_s = t_s + SCENE_PERIOD_S
                    q = yaw_quaternions(np.asarray(estimate.yaw_rad)[rows])
                    self._write_tf(t_s, [f"{n}/estimate" for n in names], pos, q)
                self._scene.estimate(names, pos)
            self._write_scene(t_s)

    def record_ground_truth(self, t_s: float, state: WorldState) -> None:
        """The simulator's true state; written at ``recording.ground_truth_hz`` at most.

        Call it every tick: the recorder keeps one state per ground-truth period.
        """
        if self.live is not None:
            self.live.ground_truth(t_s, state.names, state.position_m, state.quaternion_xyzw)
        w = self.writer
        if w is None or t_s < self._gt_skip_below_s or not self.recording.ground_truth:
            return
        stamp = _to_ns(t_s)
        # 2 ms of slack: ticks at 240 Hz are not whole nanoseconds.
        if self._gt_next_ns is not None and stamp < self._gt_next_ns - 2_000_000:
            return
        self._gt_next_ns = stamp + self._gt_period_ns
        # 1 us short of the threshold, far beyond the rounding of seconds to nanoseconds.
        self._gt_skip_below_s = (self._gt_next_ns - 2_000_000) / msgs.NS_PER_S - 1e-6
        # All bodies in one compiled call (the values of msgs.odometry_row, bit for bit).
        raw = odometry_values(
            state.position_m, state.quaternion_xyzw, state.velocity_m_s, state.body_rates_rad_s
        ).tobytes()
        bodies = state.names
        rows = _rows(len(bodies))
        topics = self._group_topics("gt", bodies)
        payload = (stamp + self.epoch_ns, bodies, rows, raw)
        w.write_group("odometry", msgs.ODOMETRY, topics, rows, payload)
        if self._scene is not None:
            self._write_tf(t_s, bodies, state.position_m, state.quaternion_xyzw)
            self._scene.truth(bodies, state.position_m)
            self._write_scene(t_s)

    def _write_tf(
        self, t_s: float, children: Sequence[str], position_m: FloatArray, q_xyzw: FloatArray
    ) -> None:
        """``world`` to each of ``children`` on ``/tf`` (one TFMessage)."""
        w = self.writer
        if w is None:
            return
        values = np.concatenate(
            (np.asarray(position_m).reshape(-1, 3), np.asarray(q_xyzw).reshape(-1, 4)), axis=1
        )
        stamp = self._ns(t_s)
        # Serialised by whoever writes the bag (the writer process, by default).
        payload = (stamp, WORLD_FRAME, tuple(children), values.tobytes())
        w.write_group("tf", msgs.TF_MESSAGE, (msgs.TF_TOPIC,), (0,), payload)

    def _write_scene(self, t_s: float) -> None:
        """The scene's markers on ``/testbed/scene`` when due (testbed.live.markers)."""
        w = self.writer
        markers = None if self._scene is None else self._scene.due(t_s)
        if w is None or not markers:
            return
        stamp = self._ns(t_s)
        payload = (stamp, tuple(markers))
        w.write_group("markers", msgs.MARKER_ARRAY, (msgs.SCENE_TOPIC,), (0,), payload)

    def record_decision(
        self,
        t_s: float,
        step: int,
        joint_state: NDArray[np.int64],
        joint_action: NDArray[np.int64],
        next_state: NDArray[np.int64],
        reward: float,
        coverage: int,
        overlap: int,
        *,
        episode: int = 0,
        uavs: Sequence[str] = (),
    ) -> None:
        """One learner step on ``/testbed/decision``.

        Args:
            t_s: simulation time of the decision, seconds.
            step: which step of the episode.
            joint_state: (m, 3) cells (x, y, level) the UAVs were in, S_k.
            joint_action: (m,) action indices taken, A_k.
            next_state: (m, 3) cells reached, S_{k+1}.
            reward: GR of S_{k+1}.
            coverage: sum_i f_i of S_{k+1}.
            overlap: sum_i o_i of S_{k+1}.
            episode: which episode.
            uavs: UAV names in the order of the rows (default: none recorded).
        """
        if self.live is not None:
            self.live.decision(
                t_s, episode, step, next_state, reward, coverage, overlap, tuple(uavs)
            )
        w = self.writer
        if w is None:
            return
        if self._scene is not None:
            self._scene.decision(next_state, tuple(uavs))
        d = msgs.Decision(
            stamp_ns=self._ns(t_s),
            episode=int(episode),
            step=int(step),
            uavs=tuple(uavs),
            joint_state=np.asarray(joint_state, dtype=np.int64).reshape(-1, 3),
            joint_action=np.asarray(joint_action, dtype=np.int64).ravel(),
            next_state=np.asarray(next_state, dtype=np.int64).reshape(-1, 3),
            reward=float(reward),
            coverage=int(coverage),
            overlap=int(overlap),
        )
        w.write(msgs.DECISION_TOPIC, msgs.DECISION, d.stamp_ns, msgs.decision_msg(d))


@contextlib.contextmanager
def open_recorder(
    folder: Path,
    scenario: Scenario,
    fmt: str | None = None,
    stem: str = BAG_STEM,
    live: LiveView | None = None,
) -> Iterator[Recorder]:
    """A recorder writing ``folder/<stem>[.bag]``; the bag is closed readable on every exit.

    With ``recording.enabled = false`` the recorder writes nothing (``rec.path`` is None).
    ``recording.writer`` chooses who writes the bag: a writer process (``process``, the
    default) or this process (``inline``). The resolved scenario is written first, at the run's
    start (:func:`epoch_ns_of`).
    ``live`` (``--live``): every call is also streamed to it (with or without a bag).
    """
    recording = scenario.recording
    epoch_ns = epoch_ns_of(recording)
    if live is not None:
        live.epoch_ns = epoch_ns  # the live view on the bag's clock
    if not recording.enabled:
        yield Recorder(None, recording, live, epoch_ns, scenario)
        return
    bag_format = resolve_format(recording, fmt)
    path = bag_path(Path(folder), bag_format, stem)
    writer: AnyBagWriter = (
        ProcessBagWriter(path, bag_format, msgs.typestore())
        if recording.writer == "process"
        else BagWriter(path, bag_format, msgs.typestore())
    )
    writer.open()
    try:
        rec = Recorder(writer, recording, live, epoch_ns, scenario)
        rec.record_scenario(scenario)
        yield rec
    finally:
        writer.close()
