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
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mocap.bags import rosmsg, wire
from mocap.bags.groups import MARKER_ARRAY as MARKER_ARRAY
from mocap.bags.groups import MARKER_CUBE as MARKER_CUBE
from mocap.bags.groups import MARKER_CUBE_LIST as MARKER_CUBE_LIST
from mocap.bags.groups import MARKER_LINE_LIST as MARKER_LINE_LIST
from mocap.bags.groups import MARKER_LINE_STRIP as MARKER_LINE_STRIP
from mocap.bags.groups import MARKER_TEXT as MARKER_TEXT
from mocap.bags.groups import MARKER_TRIANGLE_LIST as MARKER_TRIANGLE_LIST
from mocap.bags.groups import NS_PER_S as NS_PER_S
from mocap.bags.groups import ROS1_PRESERIALISED as ROS1_PRESERIALISED
from mocap.bags.groups import SCENE_TOPIC as SCENE_TOPIC
from mocap.bags.groups import TF_MESSAGE as TF_MESSAGE
from mocap.bags.groups import TF_TOPIC as TF_TOPIC
from mocap.bags.groups import WORLD_FRAME as WORLD_FRAME
from mocap.bags.groups import GroupMessages as GroupMessages
from mocap.bags.groups import MarkerSpec as MarkerSpec
from mocap.bags.groups import expand_group as expand_group
from mocap.bags.groups import marker_array_packed as marker_array_packed
from mocap.bags.groups import pose_group_payload as pose_group_payload
from mocap.bags.groups import tf_packed as tf_packed
from mocap.frames import FrameBatch

FloatArray = NDArray[np.float64]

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


# -- the 3-D scene and /tf (RViz's and Foxglove's types; MarkerSpec in mocap.bags.groups) ------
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
