"""The testbed's ROS messages other than mocap poses, on the typestore of :mod:`mocap.bags.rosmsg`.

Topics (the ROS conventions a lab bag follows: vrpn_client_ros for mocap, ardrone_autonomy for
the drones, REP 103 frames and units):

=============================== ============================== =====================================
topic                           type                           content
=============================== ============================== =====================================
``/vrpn_client_node/<b>/pose``  ``geometry_msgs/PoseStamped``  mocap frames (:mod:`mocap.bags.rosmsg`)
``/<b>/cmd_vel``                ``geometry_msgs/Twist``        the AR.Drone command, each in [-1, 1]
``/<b>/estimate``               ``nav_msgs/Odometry``          the Kalman filter's estimate
``/<b>/ground_truth``           ``nav_msgs/Odometry``          the simulator's true state
``/<b>/ardrone/takeoff``        ``std_msgs/Empty``             take-off request (ardrone_autonomy)
``/<b>/ardrone/land``           ``std_msgs/Empty``             land request (ardrone_autonomy)
``/<b>/ardrone/reset``          ``std_msgs/Empty``             emergency toggle (ardrone_autonomy)
``/testbed/decision``           ``covertestbed_msgs/Decision`` one discrete step of the learner
``/testbed/scenario``           ``std_msgs/String``            the resolved scenario (TOML), once
=============================== ============================== =====================================

Odometry follows REP 105 / nav_msgs: pose in ``world`` (ENU), twist in the body frame
(``child_frame_id`` = the body), linear m/s and angular rad/s. The command's Twist follows
ardrone_autonomy: ``linear.x`` pitch (forward), ``linear.y`` roll (left), ``linear.z`` vertical
speed, ``angular.z`` yaw rate, each a fraction of the firmware's limit; a command row (n, 4)
is in the drone's order ``(linear.y, linear.x, linear.z, angular.z)``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache, lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mocap.bags import rosmsg, wire
from mocap.frames import FrameBatch

FloatArray = NDArray[np.float64]

NS_PER_S = 1_000_000_000
WORLD_FRAME = "world"

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
STRING = "std_msgs/msg/String"
EMPTY = "std_msgs/msg/Empty"
DECISION = "covertestbed_msgs/msg/Decision"

SCENARIO_TOPIC = "/testbed/scenario"
# ardrone_autonomy's request topics (its README): std_msgs/Empty on
# /<ns>/ardrone/takeoff, /<ns>/ardrone/land and /<ns>/ardrone/reset (emergency toggle).
REQUEST_KINDS = ("takeoff", "land", "reset")
DECISION_TOPIC = "/testbed/decision"

# The project's own message: registered in every bag with this definition, so that any
# reader (rosbags, ros2 bag, rosbag) decodes it without this package.
DECISION_MSGDEF = """\
# One discrete step of the CE-Q learner: the joint state it saw, the joint action it took,
# the joint state reached, and the global reward and the coverage and overlap counts of
# the state reached.
std_msgs/Header header
uint32 episode
uint32 step
string[] uavs           # UAV names, the order of the arrays below
int32[] joint_state     # per UAV (x, y, level) cell indices, flattened row-major (m * 3)
int32[] joint_action    # per UAV action index (m)
int32[] next_state      # per UAV (x, y, level) cells reached, flattened row-major (m * 3)
float64 reward          # global reward GR of the state reached
int32 coverage          # sum over UAVs of field points covered (f_i, paper eq. 6)
int32 overlap           # sum over UAVs of overlap points shared with another UAV (o_i)
"""

# The same (cached) typestore as mocap.bags.rosmsg's PoseStamped, with Decision added to it.
TYPESTORE: Typestore = rosmsg.typestore()
TYPESTORE.register(get_types_from_msg(DECISION_MSGDEF, DECISION))


def typestore() -> Typestore:
    """The one typestore of the testbed's messages (standard ROS 2 types plus Decision)."""
    return TYPESTORE


_T = TYPESTORE.types
_Time = _T["builtin_interfaces/msg/Time"]
_Header = _T["std_msgs/msg/Header"]
_Vector3 = _T["geometry_msgs/msg/Vector3"]
_Twist = _T[TWIST]
_Point = _T["geometry_msgs/msg/Point"]
_Quaternion = _T["geometry_msgs/msg/Quaternion"]
_Pose = _T["geometry_msgs/msg/Pose"]
_PoseCov = _T["geometry_msgs/msg/PoseWithCovariance"]
_TwistCov = _T["geometry_msgs/msg/TwistWithCovariance"]
_Odometry = _T[ODOMETRY]
_String = _T[STRING]
_Decision = _T[DECISION]


def pose_records_bytes(encoding: str, batch: FrameBatch) -> list[tuple[str, int, bytes]]:
    """Every frame as ``(topic, log_time_ns, bytes)``, serialised.

    ``(topic, log_time_ns, bytes)`` of every frame, as :func:`mocap.bags.rosmsg.batch_to_records`
    gives them but already serialised (``cdr`` or ``ros1``): capture time in the header,
    frame ``world``, arrival time as the log time.
    """
    topics = pose_topics(batch.bodies)
    return [
        (topics[i], stamp, data)
        for i, stamp, data in expand_group(encoding, "pose", pose_group_payload(batch))
    ]


@cache
def pose_topics(bodies: tuple[str, ...]) -> tuple[str, ...]:
    """The pose topic of each body."""
    return tuple(rosmsg.pose_topic(b) for b in bodies)


# -- message groups ---------------------------------------------------------------------------
# A group is the messages of one recorder call (a tick's frames, estimates, states or
# commands) as plain data, ``payload``; :func:`expand_group` turns it into the messages'
# bytes. The recording process hands groups to a writer process (mocap.bags.writer_process), which
# expands them: the per-message work leaves the recording process, and both writers write
# the bytes of the same function.
GroupMessages = list[tuple[int, int, bytes]]
_ROW_BYTES = 8 * 85  # one Odometry row of 85 doubles (ODOM_VALUES)


def pose_group_payload(batch: FrameBatch, offset_ns: int = 0) -> tuple[Any, ...]:
    """The ``pose`` group of ``batch``.

    (body index list, capture and arrival times in seconds, (m, 3) positions and (m, 4)
    quaternions as float64 bytes, and ``offset_ns``: integer nanoseconds added to every
    stamp, the bag's epoch clock at the run's t = 0).
    """
    return (
        batch.body_index.tolist(),
        batch.capture_time_s.tolist(),
        batch.arrival_time_s.tolist(),
        np.asarray(batch.position_m, dtype=np.float64).tobytes(),
        np.asarray(batch.quaternion_xyzw, dtype=np.float64).tobytes(),
        int(offset_ns),
    )


def _pose_group(
    encoding: str, index: list[int], capture_s: list[float], arrival_s: list[float],
    position: bytes, quaternion: bytes, offset_ns: int = 0,
) -> GroupMessages:  # fmt: skip
    stamp, before, between = wire.pose_stamped_parts(encoding, rosmsg.FRAME_ID)
    pack = stamp.pack
    out = []
    for k, (i, c, a) in enumerate(zip(index, capture_s, arrival_s, strict=True)):
        # round() on the same doubles is np.rint (half to even): mocap.frames.to_ns,
        # without numpy's per-call cost on a handful of frames.
        sec_nsec = divmod(round(c * NS_PER_S) + offset_ns, NS_PER_S)
        p, q = position[24 * k : 24 * k + 24], quaternion[32 * k : 32 * k + 32]
        stamp_ns = round(a * NS_PER_S) + offset_ns
        out.append((i, stamp_ns, b"".join((before, pack(*sec_nsec), between, p, q))))
    return out


def _odometry_group(
    encoding: str, stamp_ns: int, bodies: tuple[str, ...], rows: list[int], values: bytes
) -> GroupMessages:
    """Odometry of ``bodies[i]`` (child frame) for ``i`` in ``rows``.

    ``values`` (n, 85) float64 bytes (:func:`odometry_values` / :func:`estimate_values` rows,
    all bodies).
    """
    stamp, before, _ = wire.odometry_parts(encoding, WORLD_FRAME, "")
    head = before + stamp.pack(*divmod(stamp_ns, NS_PER_S))
    return [
        (
            i,
            stamp_ns,
            b"".join(
                (
                    head,
                    wire.odometry_parts(encoding, WORLD_FRAME, bodies[i])[2],
                    values[_ROW_BYTES * i : _ROW_BYTES * (i + 1)],
                )
            ),
        )
        for i in rows
    ]


def _twist_group(encoding: str, stamp_ns: int, commands: bytes) -> GroupMessages:
    """One Twist per row of ``commands``, (n, 4) float64 bytes in the drone's order."""
    c: list[float] = np.frombuffer(commands, dtype=np.float64).tolist()
    return [(i, stamp_ns, twist_bytes(encoding, c[4 * i : 4 * i + 4])) for i in range(len(c) // 4)]


_GROUPS: dict[str, Callable[..., GroupMessages]] = {
    "pose": _pose_group,
    "odometry": _odometry_group,
    "twist": _twist_group,
}


def expand_group(encoding: str, kind: str, payload: tuple[Any, ...]) -> GroupMessages:
    """The messages of a group: ``(topic index, log time ns, bytes)`` in order.

    ``kind`` ``pose`` (:func:`pose_group_payload`; topic index = body index, log time =
    arrival), ``odometry`` ``(stamp_ns, bodies, rows, values)`` (index = row) or ``twist``
    ``(stamp_ns, commands)`` (index = row); bytes in ``encoding`` ``cdr`` or ``ros1``.
    """
    try:
        fn = _GROUPS[kind]
    except KeyError:
        raise ValueError(f"message group {kind!r}; expected one of {', '.join(_GROUPS)}") from None
    return fn(encoding, *payload)


def cmd_topic(body: str) -> str:
    """``/<body>/cmd_vel``."""
    return f"/{body}/cmd_vel"


def request_topic(body: str, kind: str) -> str:
    """``/<body>/ardrone/<kind>``, ``kind`` one of :data:`REQUEST_KINDS`."""
    if kind not in REQUEST_KINDS:
        raise ValueError(f"request kind {kind!r}; expected one of {', '.join(REQUEST_KINDS)}")
    return f"/{body}/ardrone/{kind}"


def empty_bytes(encoding: str) -> bytes:
    """``std_msgs/Empty`` bytes (``cdr`` or ``ros1``), as rosbags writes them."""
    return wire.empty(encoding)


def estimate_topic(body: str) -> str:
    """``/<body>/estimate``."""
    return f"/{body}/estimate"


def ground_truth_topic(body: str) -> str:
    """``/<body>/ground_truth``."""
    return f"/{body}/ground_truth"


def header(stamp_ns: int, frame_id: str = WORLD_FRAME) -> Any:
    """A ``std_msgs/Header`` at ``stamp_ns`` (integer nanoseconds)."""
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    return _Header(stamp=_Time(sec=sec, nanosec=nsec), frame_id=frame_id)


def stamp_ns_of(msg_header: Any) -> int:
    """The stamp of a ROS 1 or ROS 2 header as integer nanoseconds."""
    stamp = msg_header.stamp
    nsec = getattr(stamp, "nanosec", None)
    if nsec is None:  # ROS 1 time: (sec, nsec)
        nsec = stamp.nsec
    return int(stamp.sec) * NS_PER_S + int(nsec)


# -- commands ---------------------------------------------------------------------------------
def twist_from_command(cmd: FloatArray) -> object:
    """A ``geometry_msgs/Twist`` from one command row.

    The row is in the drone's command order, ardrone_autonomy's ``cmd_vel`` components
    (``testbed.drone.firmware``): ``(linear.y, linear.x, linear.z, angular.z)``, i.e. fly
    left, fly forward, climb, turn counter-clockwise, each in [-1, 1].
    """
    left, forward, climb, turn = (float(v) for v in cmd)
    return _Twist(
        linear=_Vector3(x=forward, y=left, z=climb), angular=_Vector3(x=0.0, y=0.0, z=turn)
    )


def twist_bytes(encoding: str, cmd: FloatArray | list[float]) -> bytes:
    """The wire bytes (``cdr`` or ``ros1``) of :func:`twist_from_command`."""
    left, forward, climb, turn = cmd
    return wire.twist(encoding, (forward, left, climb), (0.0, 0.0, turn))


def command_from_twist(msg: Any) -> FloatArray:
    """(4,) command row ``(linear.y, linear.x, linear.z, angular.z)`` of a Twist (ROS 1 or 2)."""
    lin, ang = msg.linear, msg.angular
    return np.array([lin.y, lin.x, lin.z, ang.z], dtype=np.float64)


# -- odometry ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Odom:
    """A state as in ``nav_msgs/Odometry``, with the velocity given in the world frame.

    Attributes:
        stamp_ns: time of the state, integer nanoseconds.
        position_m: (3,) ENU position, metres.
        quaternion_xyzw: (4,) body-to-world unit quaternion.
        velocity_world_m_s: (3,) ENU velocity, m/s.
        angular_velocity_body_rad_s: (3,) body rates, rad/s.
        pose_covariance: (6, 6) over (x, y, z, roll, pitch, yaw), world frame.
        twist_covariance: (6, 6) over body (vx, vy, vz, wx, wy, wz).
    """

    stamp_ns: int
    position_m: FloatArray
    quaternion_xyzw: FloatArray
    velocity_world_m_s: FloatArray
    angular_velocity_body_rad_s: FloatArray
    pose_covariance: FloatArray
    twist_covariance: FloatArray


def rotation_matrix(q_xyzw: FloatArray) -> FloatArray:
    """(3, 3) body-to-world rotation of a unit quaternion ``(x, y, z, w)``."""
    return rotation_matrices(np.asarray(q_xyzw, dtype=np.float64)[None, :])[0]


def rotation_matrices(q: FloatArray) -> FloatArray:
    """(n, 3, 3) body-to-world rotations of (n, 4) unit quaternions ``(x, y, z, w)``."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


# Odometry as 85 doubles in message order: pose position (3) and orientation (4), pose
# covariance (36), twist linear (3) and angular (3), twist covariance (36).
ODOM_VALUES = 85


_ZEROS36 = [0.0] * 36


def odometry_row(
    p: list[float], q: list[float], v_world: list[float], w_body: list[float]
) -> list[float]:
    """The 85 Odometry values of one state, covariances zero.

    The 85 Odometry values of one state, covariances zero (plain floats: the recorder's
    hot path, where numpy's per-call cost on 3-vectors would dominate).

    The one definition of the mapping: pose in ``world``, the twist's linear velocity rotated
    into the body frame (nav_msgs: twist in ``child_frame_id``), angular velocity as given.
    """
    x, y, z, w = q
    vx, vy, vz = v_world
    # v_body = R(q)^T v_world, R as in rotation_matrices.
    bx = (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + z * w) * vy + 2 * (x * z - y * w) * vz
    by = 2 * (x * y - z * w) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + x * w) * vz
    bz = 2 * (x * z + y * w) * vx + 2 * (y * z - x * w) * vy + (1 - 2 * (x * x + y * y)) * vz
    return [*p, *q, *_ZEROS36, bx, by, bz, *w_body, *_ZEROS36]


def odometry_values(
    position_m: FloatArray,
    quaternion_xyzw: FloatArray,
    velocity_world_m_s: FloatArray,
    angular_velocity_body_rad_s: FloatArray,
    pose_covariance: FloatArray | None = None,
    twist_covariance: FloatArray | None = None,
) -> FloatArray:
    """(n, 85) Odometry values of n states.

    (n, 85) Odometry values of n states (arrays (n, 3), (n, 4), (n, 3), (n, 3), (n, 6, 6)),
    by :func:`odometry_row`, with the covariances when given.
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    rows = [
        odometry_row(pi, qi, vi, wi)
        for pi, qi, vi, wi in zip(
            p.tolist(),
            np.asarray(quaternion_xyzw, dtype=np.float64).reshape(n, 4).tolist(),
            np.asarray(velocity_world_m_s, dtype=np.float64).reshape(n, 3).tolist(),
            np.asarray(angular_velocity_body_rad_s, dtype=np.float64).reshape(n, 3).tolist(),
            strict=True,
        )
    ]
    out = np.array(rows, dtype=np.float64).reshape(n, ODOM_VALUES)
    if pose_covariance is not None:
        out[:, 7:43] = np.asarray(pose_covariance, dtype=np.float64).reshape(n, 36)
    if twist_covariance is not None:
        out[:, 49:85] = np.asarray(twist_covariance, dtype=np.float64).reshape(n, 36)
    return out


def odometry_from_values(body: str, stamp_ns: int, values: FloatArray) -> object:
    """The ``nav_msgs/Odometry`` object of one row of :func:`odometry_values`."""
    v = [float(x) for x in values]
    return _Odometry(
        header=header(stamp_ns),
        child_frame_id=body,
        pose=_PoseCov(
            pose=_Pose(
                position=_Point(x=v[0], y=v[1], z=v[2]),
                orientation=_Quaternion(x=v[3], y=v[4], z=v[5], w=v[6]),
            ),
            covariance=np.array(v[7:43]),
        ),
        twist=_TwistCov(
            twist=_Twist(
                linear=_Vector3(x=v[43], y=v[44], z=v[45]),
                angular=_Vector3(x=v[46], y=v[47], z=v[48]),
            ),
            covariance=np.array(v[49:85]),
        ),
    )


def odometry_bytes(
    encoding: str, body: str, stamp_ns: int, values: FloatArray | list[float]
) -> bytes:
    """The wire bytes (``cdr`` or ``ros1``) of one row of :func:`odometry_values`."""
    row = values.tolist() if isinstance(values, np.ndarray) else values
    return wire.odometry(encoding, int(stamp_ns), WORLD_FRAME, body, row)


def odometry_msg(
    body: str,
    stamp_ns: int,
    position_m: FloatArray,
    quaternion_xyzw: FloatArray,
    velocity_world_m_s: FloatArray,
    angular_velocity_body_rad_s: FloatArray,
    pose_covariance: FloatArray | None = None,
    twist_covariance: FloatArray | None = None,
) -> object:
    """A ``nav_msgs/Odometry``: pose in ``world``, twist rotated into the body frame ``body``."""
    vals = odometry_values(
        position_m,
        quaternion_xyzw,
        velocity_world_m_s,
        angular_velocity_body_rad_s,
        None if pose_covariance is None else np.asarray(pose_covariance)[None],
        None if twist_covariance is None else np.asarray(twist_covariance)[None],
    )
    return odometry_from_values(body, stamp_ns, vals[0])


# The filter's state [x, y, z, yaw, vx, vy, vz, yaw_rate] maps onto Odometry's 6-vectors
# (x, y, z, roll, pitch, yaw) and (vx, vy, vz, wx, wy, wz) at these indices; roll and pitch
# are not estimated (their covariance rows stay zero).
_POSE_IDX_L = (0, 1, 2, 5)


def estimate_row(
    p: list[float],
    yaw: float,
    v_world: list[float],
    yaw_rate: float,
    cov: list[list[float]],
) -> list[float]:
    """The 85 Odometry values of one filter estimate (plain floats, the recorder's hot path).

    ``cov`` (8 x 8 nested lists) over ``[x, y, z, yaw, vx, vy, vz, yaw_rate]`` with the
    velocity in the world: its position block goes to the pose covariance at (x, y, z, yaw),
    its velocity block, rotated into the body frame of a level attitude at ``yaw``, to the
    twist covariance at (vx, vy, vz, wz).
    """
    half = 0.5 * yaw
    row = odometry_row(p, [0.0, 0.0, math.sin(half), math.cos(half)], v_world, [0.0, 0.0, yaw_rate])
    cy, sy = math.cos(yaw), math.sin(yaw)
    for i, ri in enumerate(_POSE_IDX_L):  # position block [x, y, z, yaw], unrotated
        ci = cov[i]
        for j, rj in enumerate(_POSE_IDX_L):
            row[7 + 6 * ri + rj] = ci[j]
    # Velocity block [vx, vy, vz, wz] rotated to the body: M = R C R^T with R the rotation
    # by -yaw on (vx, vy) and identity on (vz, wz), written out (this runs per estimate).
    c = [cv[4:8] for cv in cov[4:8]]
    r0, r1 = (cy, sy), (-sy, cy)
    ra = [
        [r0[0] * c[0][j] + r0[1] * c[1][j] for j in range(4)],
        [r1[0] * c[0][j] + r1[1] * c[1][j] for j in range(4)],
        c[2],
        c[3],
    ]  # R C
    m = [
        [
            ra[i][0] * r0[0] + ra[i][1] * r0[1],
            ra[i][0] * r1[0] + ra[i][1] * r1[1],
            ra[i][2],
            ra[i][3],
        ]
        for i in range(4)
    ]  # (R C) R^T
    for i, ri in enumerate(_POSE_IDX_L):
        mi = m[i]
        for j, rj in enumerate(_POSE_IDX_L):
            row[49 + 6 * ri + rj] = mi[j]
    return row


def estimate_values(
    position_m: FloatArray,
    yaw_rad: FloatArray,
    velocity_world_m_s: FloatArray,
    yaw_rate_rad_s: FloatArray,
    covariance: FloatArray,
) -> FloatArray:
    """(n, 85) Odometry values of n filter estimates (:func:`estimate_row` per estimate)."""
    yaw = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    n = len(yaw)
    rows = [
        estimate_row(p, y, v, w, c)
        for p, y, v, w, c in zip(
            np.asarray(position_m, dtype=np.float64).reshape(n, 3).tolist(),
            yaw.tolist(),
            np.asarray(velocity_world_m_s, dtype=np.float64).reshape(n, 3).tolist(),
            np.asarray(yaw_rate_rad_s, dtype=np.float64).reshape(n).tolist(),
            np.asarray(covariance, dtype=np.float64).reshape(n, 8, 8).tolist(),
            strict=True,
        )
    ]
    return np.array(rows, dtype=np.float64).reshape(n, ODOM_VALUES)


def estimate_odometry(
    body: str,
    stamp_ns: int,
    position_m: FloatArray,
    yaw_rad: float,
    velocity_world_m_s: FloatArray,
    yaw_rate_rad_s: float,
    covariance: FloatArray,
) -> object:
    """One filter estimate as a ``nav_msgs/Odometry`` object (see :func:`estimate_values`)."""
    vals = estimate_values(
        np.asarray(position_m)[None],
        np.array([yaw_rad]),
        np.asarray(velocity_world_m_s)[None],
        np.array([yaw_rate_rad_s]),
        np.asarray(covariance)[None],
    )
    return odometry_from_values(body, stamp_ns, vals[0])


def odom_from_msg(msg: Any) -> Odom:
    """An :class:`Odom` (world-frame velocity) from a ROS 1 or ROS 2 ``nav_msgs/Odometry``."""
    pose = msg.pose.pose
    tw = msg.twist.twist
    p, o = pose.position, pose.orientation
    q = np.array([o.x, o.y, o.z, o.w], dtype=np.float64)
    v_body = np.array([tw.linear.x, tw.linear.y, tw.linear.z], dtype=np.float64)
    return Odom(
        stamp_ns=stamp_ns_of(msg.header),
        position_m=np.array([p.x, p.y, p.z], dtype=np.float64),
        quaternion_xyzw=q,
        velocity_world_m_s=rotation_matrix(q) @ v_body,
        angular_velocity_body_rad_s=np.array(
            [tw.angular.x, tw.angular.y, tw.angular.z], dtype=np.float64
        ),
        pose_covariance=np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6),
        twist_covariance=np.asarray(msg.twist.covariance, dtype=np.float64).reshape(6, 6),
    )


# -- decisions and the scenario ---------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """One recorded learner step (see :data:`DECISION_MSGDEF`).

    Attributes:
        stamp_ns: simulation time of the decision, integer nanoseconds.
        episode, step: which episode and step of it.
        uavs: UAV names, the order of the arrays.
        joint_state: (m, 3) int cell indices (x, y, level) per UAV.
        joint_action: (m,) int action index per UAV.
        next_state: (m, 3) int cells reached.
        reward: the global reward of ``next_state``.
        coverage, overlap: sums over UAVs of f_i and o_i (paper eq. 6) of ``next_state``.
    """

    stamp_ns: int
    episode: int
    step: int
    uavs: tuple[str, ...]
    joint_state: NDArray[np.int64]
    joint_action: NDArray[np.int64]
    next_state: NDArray[np.int64]
    reward: float
    coverage: int
    overlap: int


def decision_msg(d: Decision) -> object:
    """The ``covertestbed_msgs/Decision`` message of ``d``."""
    return _Decision(
        header=header(d.stamp_ns),
        episode=int(d.episode),
        step=int(d.step),
        uavs=list(d.uavs),
        joint_state=np.asarray(d.joint_state, dtype=np.int32).ravel(),
        joint_action=np.asarray(d.joint_action, dtype=np.int32).ravel(),
        next_state=np.asarray(d.next_state, dtype=np.int32).ravel(),
        reward=float(d.reward),
        coverage=int(d.coverage),
        overlap=int(d.overlap),
    )


def decision_from_msg(msg: object) -> Decision:
    """A :class:`Decision` from a decoded message (whoever decoded it, from its msgdef)."""
    m: Any = msg
    uavs = tuple(str(u) for u in m.uavs)
    return Decision(
        stamp_ns=stamp_ns_of(m.header),
        episode=int(m.episode),
        step=int(m.step),
        uavs=uavs,
        joint_state=np.asarray(m.joint_state, dtype=np.int64).reshape(len(uavs), 3),
        joint_action=np.asarray(m.joint_action, dtype=np.int64).reshape(len(uavs)),
        next_state=np.asarray(m.next_state, dtype=np.int64).reshape(len(uavs), 3),
        reward=float(m.reward),
        coverage=int(m.coverage),
        overlap=int(m.overlap),
    )


def string_msg(text: str) -> object:
    """A ``std_msgs/String``."""
    return _String(data=text)


# -- the 3-D scene and /tf (RViz's and Foxglove's types) ---------------------------------------
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
SCENE_TOPIC = "/testbed/scene"
TF_TOPIC = "/tf"
# Types whose ROS 1 bytes are built here with ROS 1's own definitions (a Header in every
# Marker and TransformStamped, with its seq): written pre-serialised, never by ``write``.
ROS1_PRESERIALISED = frozenset({MARKER_ARRAY, TF_MESSAGE})
# visualization_msgs/Marker types and actions.
MARKER_CUBE, MARKER_LINE_STRIP, MARKER_LINE_LIST, MARKER_CUBE_LIST = 1, 4, 5, 6
MARKER_TEXT, MARKER_TRIANGLE_LIST = 9, 11


@dataclass(frozen=True)
class MarkerSpec:
    """One ``visualization_msgs/Marker`` as plain data (ADD, lifetime 0: it stays until replaced).

    Attributes:
        ns, id: the marker's name space and id (one marker per pair in a viewer).
        type: a Marker type (``MARKER_*``).
        frame_id: the frame of its coordinates.
        position_m: (3,) the marker's pose position (orientation identity).
        scale: (3,) Marker scale (a line's width in x; a cube's or list cube's size).
        rgba: colour in [0, 1].
        points: (k, 3) points, metres (lines, cube lists, triangle lists), or empty.
        text: the text of a TEXT_VIEW_FACING marker.
    """

    ns: str
    id: int
    type: int
    frame_id: str
    position_m: tuple[float, float, float]
    scale: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    points: tuple[tuple[float, float, float], ...] = ()
    text: str = ""


@cache
def ros1_typestore() -> Typestore:
    """ROS 1 Noetic's types, with tf2_msgs/TFMessage (of Noetic's TransformStamped) added."""
    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MESSAGE not in store.fielddefs:
        store.register({TF_MESSAGE: TYPESTORE.fielddefs[TF_MESSAGE]})
    return store


def _store_of(encoding: str) -> Typestore:
    return ros1_typestore() if encoding == "ros1" else TYPESTORE


def _header_of(store: Typestore, encoding: str, stamp_ns: int, frame_id: str) -> Any:
    t = store.types
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    if encoding == "ros1":
        return t["std_msgs/msg/Header"](
            seq=0, stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
        )
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
    )


def _serialize(store: Typestore, encoding: str, msg: object, msgtype: str) -> bytes:
    if encoding == "ros1":
        return bytes(store.serialize_ros1(msg, msgtype))
    return bytes(store.serialize_cdr(msg, msgtype))


def tf_bytes(
    encoding: str, stamp_ns: int, parent: str, children: Sequence[str], values: FloatArray
) -> bytes:
    """One ``tf2_msgs/TFMessage``: ``parent`` to each child, ``values`` (n, 7) ``x y z qx qy qz qw``."""
    store = _store_of(encoding)
    t = store.types
    rows = np.asarray(values, dtype=np.float64).reshape(-1, 7).tolist()
    transforms = [
        t["geometry_msgs/msg/TransformStamped"](
            header=_header_of(store, encoding, stamp_ns, parent),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=r[0], y=r[1], z=r[2]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=r[3], y=r[4], z=r[5], w=r[6]),
            ),
        )
        for child, r in zip(children, rows, strict=True)
    ]
    return _serialize(store, encoding, t[TF_MESSAGE](transforms=transforms), TF_MESSAGE)


def marker_array_bytes(encoding: str, stamp_ns: int, markers: Sequence[MarkerSpec]) -> bytes:
    """One ``visualization_msgs/MarkerArray`` of ``markers`` stamped ``stamp_ns``."""
    store = _store_of(encoding)
    t = store.types
    point, colour = t["geometry_msgs/msg/Point"], t["std_msgs/msg/ColorRGBA"]
    fields = {name for name, _ in store.fielddefs["visualization_msgs/msg/Marker"][1]}
    out = []
    for m in markers:
        kw: dict[str, Any] = {
            "header": _header_of(store, encoding, stamp_ns, m.frame_id),
            "ns": m.ns,
            "id": int(m.id),
            "type": int(m.type),
            "action": 0,
            "pose": t["geometry_msgs/msg/Pose"](
                position=point(x=m.position_m[0], y=m.position_m[1], z=m.position_m[2]),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            "scale": t["geometry_msgs/msg/Vector3"](x=m.scale[0], y=m.scale[1], z=m.scale[2]),
            "color": colour(r=m.rgba[0], g=m.rgba[1], b=m.rgba[2], a=m.rgba[3]),
            "lifetime": t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            "frame_locked": m.frame_id != "world",
            "points": [point(x=p[0], y=p[1], z=p[2]) for p in m.points],
            "colors": [],
            "text": m.text,
            "mesh_resource": "",
            "mesh_use_embedded_materials": False,
        }
        if "texture" in fields:  # ROS 2's Marker (Humble on) has textures and mesh files
            kw.update(
                texture_resource="",
                texture=t["sensor_msgs/msg/CompressedImage"](
                    header=_header_of(store, encoding, 0, ""), format="", data=np.zeros(0, np.uint8)
                ),
                uv_coordinates=[],
                mesh_file=t["visualization_msgs/msg/MeshFile"](
                    filename="", data=np.zeros(0, np.uint8)
                ),
            )
        out.append(t["visualization_msgs/msg/Marker"](**kw))
    return _serialize(store, encoding, t[MARKER_ARRAY](markers=out), MARKER_ARRAY)


def _cdr_string(text: str, offset: int) -> bytes:
    """A CDR string at ``offset`` (from the encapsulation's end): length, bytes, NUL."""
    raw = text.encode() + b"\0"
    return struct.pack("<I", len(raw)) + raw


def tf_packed(
    encoding: str, stamp_ns: int, parent: str, children: Sequence[str], values: bytes
) -> bytes:
    """The bytes of :func:`tf_bytes`, packed directly (the fast path; pinned by a test).

    ``values``: (n, 7) float64 bytes ``x y z qx qy qz qw``, one row per child.
    """
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    rows = [values[56 * i : 56 * i + 56] for i in range(len(children))]
    if encoding == "ros1":
        p = parent.encode()
        head = struct.pack("<III", 0, sec, nsec) + struct.pack("<I", len(p)) + p
        parts = [struct.pack("<I", len(children))]
        for child, row in zip(children, rows, strict=True):
            c = child.encode()
            parts += [head, struct.pack("<I", len(c)), c, row]
        return b"".join(parts)
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<I", len(children))
    for child, row in zip(children, rows, strict=True):
        # CDR aligns each field to its size, counted from after the 4-byte encapsulation.
        out += b"\0" * (-(len(out) - 4) % 4)
        out += struct.pack("<iI", sec, nsec)
        out += _cdr_string(parent, len(out) - 4)
        out += b"\0" * (-(len(out) - 4) % 4)
        out += _cdr_string(child, len(out) - 4)
        out += b"\0" * (-(len(out) - 4) % 8)
        out += row
    return bytes(out)


def _tf_group(
    encoding: str, stamp_ns: int, parent: str, children: tuple[str, ...], values: bytes
) -> GroupMessages:
    """One TFMessage (topic index 0): ``values`` (n, 7) float64 bytes, one row per child."""
    return [(0, stamp_ns, tf_packed(encoding, stamp_ns, parent, children, values))]


def _ros1_string(text: str) -> bytes:
    """A ROS 1 string: length, bytes (no NUL)."""
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


_ZERO_STAMP = bytes(8)  # (sec, nanosec) 0: a marker's stamp before it is spliced in
# ROS 2 (Humble on) Marker's fields after the text-less tail: texture_resource "", texture
# (CompressedImage: header stamp 0 frame "", format "", data []), uv_coordinates [].
_CDR_EMPTY = struct.pack("<II", 1, 0)  # "" as CDR: length 1, NUL (+ 3 bytes of padding)


def _cdr_align(out: bytearray, n: int) -> None:
    """Pad ``out`` to a multiple of ``n`` counted from after the 4-byte encapsulation."""
    out += b"\0" * (-(len(out) - 4) % n)


def _cdr_put_string(out: bytearray, text: str) -> None:
    _cdr_align(out, 4)
    out += _cdr_string(text, 0)


@lru_cache(maxsize=1024)
def _marker_body(encoding: str, m: MarkerSpec, offset8: int) -> bytes:
    """One Marker's bytes with a zero stamp (cached: the scene repeats its markers).

    ROS 1: from the header's ``seq``; the stamp is bytes 4 to 12. CDR: the marker starting
    at a 4-aligned offset ``offset8`` (0 or 4) modulo 8 from the encapsulation's end (the
    doubles' padding depends on it); the stamp is bytes 0 to 8.
    """
    points = np.asarray(m.points, dtype=np.float64).reshape(-1, 3)
    pose = (*m.position_m, 0.0, 0.0, 0.0, 1.0)  # orientation identity
    locked = m.frame_id != WORLD_FRAME
    if encoding == "ros1":
        return b"".join(
            (
                struct.pack("<I", 0),
                _ZERO_STAMP,
                _ros1_string(m.frame_id),
                _ros1_string(m.ns),
                struct.pack("<iii7d3d4f", m.id, m.type, 0, *pose, *m.scale, *m.rgba),
                struct.pack("<iiBI", 0, 0, locked, len(points)),
                points.tobytes(),
                struct.pack("<I", 0),  # colors
                _ros1_string(m.text),
                _ros1_string(""),  # mesh_resource
                b"\0",  # mesh_use_embedded_materials
            )
        )
    # Built after ``offset8`` bytes of filler so that the alignment is the bag's; cut after.
    out = bytearray(b"\x00\x01\x00\x00" + bytes(offset8))
    start = len(out)
    out += _ZERO_STAMP
    _cdr_put_string(out, m.frame_id)
    _cdr_put_string(out, m.ns)
    _cdr_align(out, 4)
    out += struct.pack("<iii", m.id, m.type, 0)
    _cdr_align(out, 8)
    out += struct.pack("<7d3d4f", *pose, *m.scale, *m.rgba)
    out += struct.pack("<iiB", 0, 0, locked)  # lifetime 0, frame_locked
    _cdr_align(out, 4)
    out += struct.pack("<I", len(points))
    if len(points):
        _cdr_align(out, 8)
        out += points.tobytes()
    _cdr_align(out, 4)
    out += struct.pack("<I", 0)  # colors
    _cdr_put_string(out, "")  # texture_resource
    out += _ZERO_STAMP  # texture.header.stamp (4-aligned after a string's padding)
    _cdr_put_string(out, "")  # texture.header.frame_id
    _cdr_put_string(out, "")  # texture.format
    _cdr_align(out, 4)
    out += struct.pack("<II", 0, 0)  # texture.data, uv_coordinates
    _cdr_put_string(out, m.text)
    _cdr_put_string(out, "")  # mesh_resource
    _cdr_put_string(out, "")  # mesh_file.filename
    _cdr_align(out, 4)
    out += struct.pack("<IB", 0, 0)  # mesh_file.data, mesh_use_embedded_materials
    return bytes(out[start:])


def marker_array_packed(encoding: str, stamp_ns: int, markers: Sequence[MarkerSpec]) -> bytes:
    """The bytes of :func:`marker_array_bytes`, packed directly (the fast path; pinned by a test).

    Each marker's bytes are cached (:func:`_marker_body`) and only the stamp is spliced in:
    the scene sends the same static and hull markers again and again.
    """
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    count = struct.pack("<I", len(markers))
    if encoding == "ros1":
        sec_nsec = struct.pack("<II", sec, nsec)
        parts = [count]
        for m in markers:
            body = _marker_body(encoding, m, 0)
            parts += (body[:4], sec_nsec, body[12:])
        return b"".join(parts)
    sec_nsec = struct.pack("<iI", sec, nsec)
    parts = [b"\x00\x01\x00\x00", count]
    offset = 4  # from the encapsulation's end
    for m in markers:
        pad = -offset % 4
        offset += pad
        body = _marker_body(encoding, m, offset % 8)
        parts += (b"\0" * pad, sec_nsec, body[8:])
        offset += len(body)
    return b"".join(parts)


def _markers_group(encoding: str, stamp_ns: int, markers: tuple[MarkerSpec, ...]) -> GroupMessages:
    """One MarkerArray (topic index 0) of ``markers``."""
    return [(0, stamp_ns, marker_array_packed(encoding, stamp_ns, markers))]


# The scene's groups: built in the writer process too, off the recording process's core.
_GROUPS["tf"] = _tf_group
_GROUPS["markers"] = _markers_group
