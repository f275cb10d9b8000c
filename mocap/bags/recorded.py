"""What a bag recorded, per body.

Mocap frames, commands, requests, estimates, ground truth, decisions.

The topic names are mapped by a :class:`TopicMap`: by default the lab's conventions
(vrpn_client_ros poses, ardrone_autonomy ``cmd_vel`` and ``ardrone/takeoff|land|reset``,
the testbed's own topics); another lab
gives its own patterns in a TOML file (``testbed replay BAG --topics MAP.toml``)::

    # MAP.toml: patterns with {body}; keys left out keep the defaults
    pose = "/mocap/{body}/pose"
    cmd_vel = "/{body}/cmd_vel"
    [bodies]                 # optional: bag body name -> scenario UAV name
    cf1 = "ardrone1"

Read with :func:`read_recorded` (one pass over the bag, arrays per body).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mocap.bags import messages as msgs
from mocap.bags.bagfile import BagError, BagReader, CorruptBagError
from mocap.bags.rosmsg import FRAME_ID, POSE_MSGTYPE
from mocap.frames import NS_PER_S, FrameBatch, from_ns
from scenarios import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

REQUESTS = msgs.REQUEST_KINDS  # ("takeoff", "land", "reset"): std_msgs/Empty topics
KINDS = ("pose", "cmd_vel", "estimate", "ground_truth", *REQUESTS)
# The driver's other outputs (``testbed serve`` publishes them, ``--plant ros`` reads them);
# a bag of a trial does not carry them, so a map file's entries are not checked against bags.
DRIVER_KINDS = ("navdata", "imu", "odometry")
SINGLE = ("decision", "scenario")
EXPECTED_TYPES = {
    "pose": POSE_MSGTYPE,
    "cmd_vel": msgs.TWIST,
    "estimate": msgs.ODOMETRY,
    "ground_truth": msgs.ODOMETRY,
    "decision": msgs.DECISION,
    "scenario": msgs.STRING,
    **dict.fromkeys(REQUESTS, msgs.EMPTY),
}


class TopicMapError(BagError):
    """A topic map that names topics the bag does not have, or a malformed map file."""


class NoPoseTopicsError(BagError):
    """A bag without any pose topic the map recognises."""


@dataclass(frozen=True)
class TopicMap:
    """Topic name patterns (``{body}`` stands for a body name) and body renames."""

    pose: str = "/vrpn_client_node/{body}/pose"
    cmd_vel: str = "/{body}/cmd_vel"
    estimate: str = "/{body}/estimate"
    ground_truth: str = "/{body}/ground_truth"
    takeoff: str = "/{body}/ardrone/takeoff"
    land: str = "/{body}/ardrone/land"
    reset: str = "/{body}/ardrone/reset"
    navdata: str = "/{body}/ardrone/navdata"
    imu: str = "/{body}/ardrone/imu"
    odometry: str = "/{body}/ardrone/odometry"
    decision: str = msgs.DECISION_TOPIC
    scenario: str = msgs.SCENARIO_TOPIC
    bodies: Mapping[str, str] = field(default_factory=dict)
    source: str = "default"
    given: tuple[str, ...] = ()  # keys the map file set (checked against the bag)

    def pattern(self, kind: str) -> re.Pattern[str]:
        """The topic pattern of ``kind`` as a regex capturing ``body``."""
        text: str = getattr(self, kind)
        parts = text.split("{body}")
        return re.compile("^" + "(?P<body>[^/]+)".join(re.escape(p) for p in parts) + "$")


def load_topic_map(path: Path | None) -> TopicMap:
    """The default map, or the one in a TOML file (unknown keys refused, one line)."""
    if path is None:
        return TopicMap()
    src = str(path)
    if not Path(path).is_file():
        raise TopicMapError(f"{src}: no such topic map file; expected a TOML file")
    try:
        data: dict[str, Any] = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise TopicMapError(f"{src}: not valid TOML ({exc})") from None
    allowed = {*KINDS, *DRIVER_KINDS, *SINGLE, "bodies"}
    for key, value in data.items():
        if key not in allowed:
            raise TopicMapError(f"{src}: {key}: unknown key; expected one of {sorted(allowed)}")
        if key == "bodies":
            if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
                raise TopicMapError(f"{src}: bodies: expected a table of bag name = UAV name")
        elif not isinstance(value, str) or not value.startswith("/"):
            raise TopicMapError(f"{src}: {key}: expected a topic name starting with '/'")
        elif key in (*KINDS, *DRIVER_KINDS) and "{body}" not in value:
            raise TopicMapError(f"{src}: {key}: {value!r}; expected a pattern with {{body}}")
    given = tuple(k for k in data if k != "bodies" and k not in DRIVER_KINDS)
    fields = {k: v for k, v in data.items() if k != "bodies"}
    return TopicMap(**fields, bodies=dict(data.get("bodies", {})), source=src, given=given)


@dataclass(frozen=True)
class BodyTopics:
    """The topics of one body (``None`` where the bag has none)."""

    body: str
    bag_name: str
    topics: Mapping[str, str | None]


def match_topics(bag: BagReader, tmap: TopicMap) -> tuple[list[BodyTopics], dict[str, str | None]]:
    """The bodies (those with a pose topic) and their topics; the single topics.

    Raises :class:`NoPoseTopicsError` (listing what the bag has) and :class:`TopicMapError`
    when a key set in the map file matches nothing.
    """
    found: dict[str, dict[str, str]] = {}
    for kind in KINDS:
        pat = tmap.pattern(kind)
        for topic in bag.topics:
            m = pat.match(topic)
            if m:
                found.setdefault(m.group("body"), {})[kind] = topic
    single = {k: (getattr(tmap, k) if getattr(tmap, k) in bag.topics else None) for k in SINGLE}
    listing = (
        ", ".join(f"{t.topic} ({t.msgtype}, {t.count})" for t in bag.topics.values()) or "no topics"
    )
    for key in tmap.given:
        hit = single.get(key) if key in SINGLE else any(key in v for v in found.values())
        if not hit:
            raise TopicMapError(
                f"{tmap.source}: {key} = {getattr(tmap, key)!r} names no topic of {bag.path}; "
                f"the bag has: {listing}"
            )
    for name in tmap.bodies:
        if name not in found or "pose" not in found[name]:
            raise TopicMapError(
                f"{tmap.source}: bodies.{name}: no pose topic for {name!r} in {bag.path}; "
                f"the bag has: {listing}"
            )
    bodies = [
        BodyTopics(tmap.bodies.get(b, b), b, {k: t.get(k) for k in KINDS})
        for b, t in sorted(found.items())
        if "pose" in t
    ]
    seen: dict[str, str] = {}
    for b in bodies:
        if b.body in seen:
            raise TopicMapError(
                f"{tmap.source}: bodies: the bag's bodies {seen[b.body]!r} and {b.bag_name!r} "
                f"both map to UAV {b.body!r}; expected one bag body per UAV"
            )
        seen[b.body] = b.bag_name
    if not bodies:
        raise NoPoseTopicsError(
            f"{bag.path}: no pose topics (expected {tmap.pose}); the bag has: {listing}"
        )
    for b in bodies:
        for kind, mapped in b.topics.items():
            _check_type(bag, mapped, EXPECTED_TYPES[kind])
    for kind, mapped in single.items():
        _check_type(bag, mapped, EXPECTED_TYPES[kind])
    return bodies, single


def _check_type(bag: BagReader, topic: str | None, expected: str) -> None:
    if topic is None:
        return
    have = bag.topics[topic].msgtype
    # ROS 1 and ROS 2 name the same type with and without "/msg/".
    if have.replace("/msg/", "/") != expected.replace("/msg/", "/"):
        raise InputError(f"{bag.path}: {topic} carries {have}; expected {expected}")


@dataclass(frozen=True)
class Series:
    """Stamped rows: ``t_ns`` (k,) int64 and ``values`` (k, d) float64."""

    t_ns: IntArray
    values: FloatArray

    @property
    def t_s(self) -> FloatArray:
        """The times in seconds."""
        return from_ns(self.t_ns)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True)
class Requests:
    """ardrone_autonomy requests of one body, by send time.

    ``t_ns`` (k,) int64 and ``kinds`` (k,) each ``takeoff``, ``land`` or ``reset``.
    """

    t_ns: IntArray
    kinds: tuple[str, ...]

    @classmethod
    def empty(cls) -> Requests:
        """No requests."""
        return cls(np.zeros(0, dtype=np.int64), ())

    @property
    def t_s(self) -> FloatArray:
        """The send times in seconds."""
        return from_ns(self.t_ns)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def _requests(rows: list[tuple[int, str]]) -> Requests:
    rows = sorted(rows, key=lambda r: r[0])  # stable: same-stamp requests keep bag order
    return Requests(np.array([r[0] for r in rows], dtype=np.int64), tuple(r[1] for r in rows))


@dataclass(frozen=True)
class BodyRecord:
    """One body's recorded streams.

    Attributes:
        frames: the mocap frames, arrival order (capture and arrival times, ENU pose).
        commands: (k, 4) commands in the drone's order (``mocap.bags.messages``), by send time.
        estimate, ground_truth: (k, 10) rows ``x, y, z, qx, qy, qz, qw, vx, vy, vz`` (world).
        requests: take-off, land and reset requests (empty when the bag has none).
    """

    body: str
    topics: Mapping[str, str | None]
    frames: FrameBatch
    commands: Series
    estimate: Series
    ground_truth: Series
    requests: Requests = field(default_factory=Requests.empty)


@dataclass(frozen=True)
class Recorded:
    """Everything :func:`read_recorded` found."""

    bodies: tuple[BodyRecord, ...]
    decisions: tuple[msgs.Decision, ...]
    scenario_text: str | None
    single_topics: Mapping[str, str | None]

    def body(self, name: str) -> BodyRecord:
        """The record of body ``name``."""
        return next(b for b in self.bodies if b.body == name)

    @property
    def names(self) -> tuple[str, ...]:
        """The bodies' names, in the bag's order."""
        return tuple(b.body for b in self.bodies)

    @property
    def start_s(self) -> float:
        """The earliest stamp read (frames' capture, commands, states, requests), seconds.

        The zero of the time axes of replay's and fit's plots: lab bags are stamped on the
        epoch clock (``rosbag record``), the testbed's on the run's start, older ones from 0.
        0.0 when nothing is stamped.
        """
        firsts = [
            int(arr[0])
            for b in self.bodies
            for arr in (
                b.commands.t_ns,
                b.estimate.t_ns,
                b.ground_truth.t_ns,
                b.requests.t_ns,
            )
            if len(arr)
        ]
        firsts += [
            round(float(b.frames.capture_time_s.min()) * NS_PER_S)
            for b in self.bodies
            if len(b.frames)
        ]
        return min(firsts) / NS_PER_S if firsts else 0.0


def _odom_row(m: Any) -> tuple[float, ...]:
    """Position, quaternion, body-frame linear velocity of an Odometry (rotated later, batched)."""
    pp = m.pose.pose
    p, o, v = pp.position, pp.orientation, m.twist.twist.linear
    return (p.x, p.y, p.z, o.x, o.y, o.z, o.w, v.x, v.y, v.z)


class _Acc:
    def __init__(self, width: int) -> None:
        self.t: list[int] = []
        self.v: list[Any] = []
        self.width = width

    def values(self) -> FloatArray:
        return np.array(self.v, dtype=np.float64).reshape(-1, self.width)

    def stamps(self) -> IntArray:
        return np.array(self.t, dtype=np.int64)


def _odom_series(acc: _Acc) -> Series:
    """Rows ``x, y, z, qx, qy, qz, qw, vx, vy, vz`` with the velocity rotated into the world."""
    vals = acc.values()
    if len(vals):
        r = msgs.rotation_matrices(vals[:, 3:7])
        vals[:, 7:10] = np.einsum("nij,nj->ni", r, vals[:, 7:10])
    return Series(acc.stamps(), vals)


def _pose_row(msg: Any, body: str) -> tuple[float, ...]:
    """The fields :func:`mocap.bags.rosmsg.message_to_frame` reads, without building a Frame.

    Same mapping (capture stamp, position, orientation; ``frame_id`` must be ``world``),
    batched into a :class:`FrameBatch` at the end: replay reads at bag speed.
    """
    h = msg.header
    if h.frame_id != FRAME_ID:
        raise ValueError(f"pose of {body!r}: frame_id {h.frame_id!r}; expected {FRAME_ID!r}")
    p, q = msg.pose.position, msg.pose.orientation
    return (h.stamp.sec * NS_PER_S + h.stamp.nanosec, p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def _frame_batch(
    names: tuple[str, ...], rows: list[tuple[float, ...]], meta: list[tuple[int, int]]
) -> FrameBatch:
    if not rows:
        return FrameBatch.empty(names)
    capture_ns = np.array([r[0] for r in rows], dtype=np.int64)
    vals = np.array([r[1:] for r in rows], dtype=np.float64)
    m = np.array(meta, dtype=np.int64)
    arrival_ns = np.maximum(m[:, 1], capture_ns)  # a Frame never arrives before its capture
    return FrameBatch(
        names, m[:, 0], from_ns(capture_ns), from_ns(arrival_ns), vals[:, 0:3], vals[:, 3:7]
    )


def read_recorded(bag: BagReader, tmap: TopicMap | None = None) -> Recorded:
    """One pass over the bag: every mapped body's streams, the decisions and the scenario text.

    Damage met on the way raises :class:`CorruptBagError` whose message says what was read.
    """
    tmap = tmap or TopicMap()
    bodies, single = match_topics(bag, tmap)
    wanted: dict[str, tuple[str, str]] = {}
    for b in bodies:
        for kind, topic in b.topics.items():
            if topic is not None:
                wanted[topic] = (kind, b.body)
    for kind, topic in single.items():
        if topic is not None:
            wanted[topic] = (kind, "")
    names = tuple(b.body for b in bodies)
    index = {n: i for i, n in enumerate(names)}
    pose_rows: list[tuple[float, ...]] = []
    pose_meta: list[tuple[int, int]] = []  # (body index, arrival ns)
    acc = {
        (kind, b.body): _Acc(4 if kind == "cmd_vel" else 10)
        for b in bodies
        for kind in ("cmd_vel", "estimate", "ground_truth")
    }
    requests: dict[str, list[tuple[int, str]]] = {b.body: [] for b in bodies}
    decisions: list[msgs.Decision] = []
    scenario_text: str | None = None
    try:
        for m in bag.messages(wanted):
            kind, body = wanted[m.topic]
            if kind == "pose":
                try:
                    pose_rows.append(_pose_row(m.message, body))
                except ValueError as exc:
                    raise InputError(f"{bag.path}: {m.topic}: {exc}") from None
                pose_meta.append((index[body], m.stamp_ns))
            elif kind == "cmd_vel":
                a = acc[(kind, body)]
                a.t.append(m.stamp_ns)
                lin, ang = m.message.linear, m.message.angular
                a.v.append((lin.y, lin.x, lin.z, ang.z))  # as msgs.command_from_twist
            elif kind in ("estimate", "ground_truth"):
                a = acc[(kind, body)]
                a.t.append(m.stamp_ns)
                a.v.append(_odom_row(m.message))
            elif kind in REQUESTS:
                requests[body].append((m.stamp_ns, kind))
            elif kind == "decision":
                decisions.append(msgs.decision_from_msg(m.message))
            elif kind == "scenario" and scenario_text is None:
                scenario_text = str(m.message.data)
    except CorruptBagError as exc:
        counts = ", ".join(f"{t}: {n}" for t, n in sorted(exc.read.items()))
        raise CorruptBagError(f"{exc} (read before the damage: {counts})", exc.read) from None
    batch = _frame_batch(names, pose_rows, pose_meta)
    records = tuple(
        BodyRecord(
            b.body,
            b.topics,
            batch.of_body(b.body),
            Series(acc[("cmd_vel", b.body)].stamps(), acc[("cmd_vel", b.body)].values()),
            _odom_series(acc[("estimate", b.body)]),
            _odom_series(acc[("ground_truth", b.body)]),
            _requests(requests[b.body]),
        )
        for b in bodies
    )
    return Recorded(records, tuple(decisions), scenario_text, single)
