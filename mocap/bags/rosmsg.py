"""THE conversion between :class:`~mocap.frames.Frame` and ROS ``geometry_msgs/PoseStamped``.

As vrpn_client_ros publishes it (``src/vrpn_client_ros.cpp``): topic
``/vrpn_client_node/<body>/pose``, ``header.frame_id = "world"``, ``header.stamp`` = the
capture time in whole nanoseconds. The arrival time is not in the message: it is the bag's
log time (``log_time_ns``), as when a lab bag records the stream. Both directions are
lossless for frames whose times are whole nanoseconds (as the emulator makes them):
``record_to_frame(*frame_to_record(f)) == f``.

Message classes come from a rosbags typestore (``rosbags.typesys.get_typestore``): ROS 2
Humble by default, ROS 1 Noetic for ``.bag`` files (its Header has a ``seq``, written 0 here).
"""

from __future__ import annotations

import re
from functools import cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from mocap.frames import NS_PER_S, Frame, FrameBatch, from_ns, to_ns

POSE_MSGTYPE = "geometry_msgs/msg/PoseStamped"
FRAME_ID = "world"
TOPIC_PREFIX = "/vrpn_client_node/"
_TOPIC_RE = re.compile(r"^/vrpn_client_node/([^/]+)/pose$")

DEFAULT_STORE = Stores.ROS2_HUMBLE


@cache
def typestore(store: Stores = DEFAULT_STORE) -> Any:
    """The rosbags typestore (cached): ``Stores.ROS2_HUMBLE`` or ``Stores.ROS1_NOETIC``."""
    return get_typestore(store)


def pose_topic(body: str) -> str:
    """``/vrpn_client_node/<body>/pose``."""
    return f"{TOPIC_PREFIX}{body}/pose"


def body_from_topic(topic: str) -> str:
    """The body name in ``/vrpn_client_node/<body>/pose``; ValueError for any other topic."""
    m = _TOPIC_RE.match(topic)
    if m is None:
        raise ValueError(f"topic {topic!r}: expected /vrpn_client_node/<body>/pose")
    return m.group(1)


def is_pose_topic(topic: str) -> bool:
    """Whether ``topic`` is a mocap pose topic (``/vrpn_client_node/<body>/pose``)."""
    return _TOPIC_RE.match(topic) is not None


def frame_to_message(frame: Frame, store: Stores = DEFAULT_STORE) -> Any:
    """A ``geometry_msgs/msg/PoseStamped`` of the store's type, stamped with the capture time."""
    ts = typestore(store)
    types = ts.types
    ns = int(to_ns(frame.capture_time_s))
    sec, nanosec = divmod(ns, NS_PER_S)
    stamp = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    header_cls = types["std_msgs/msg/Header"]
    if "seq" in header_cls.__dataclass_fields__:
        header = header_cls(seq=0, stamp=stamp, frame_id=FRAME_ID)
    else:
        header = header_cls(stamp=stamp, frame_id=FRAME_ID)
    p = frame.position_m
    q = frame.quaternion_xyzw
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=types["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )
    return types[POSE_MSGTYPE](header=header, pose=pose)


def message_to_frame(msg: Any, body: str, arrival_time_ns: int) -> Frame:
    """A PoseStamped (of either store) back to a frame; ``arrival_time_ns`` is the log time.

    A ``frame_id`` other than ``world`` is a ValueError: the pose would be in another frame.
    """
    if msg.header.frame_id != FRAME_ID:
        raise ValueError(
            f"pose of {body!r}: frame_id {msg.header.frame_id!r}; expected {FRAME_ID!r}"
        )
    stamp_ns = int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)
    p = msg.pose.position
    q = msg.pose.orientation
    return Frame(
        body,
        float(from_ns(stamp_ns)),
        float(from_ns(int(arrival_time_ns))),
        np.array([p.x, p.y, p.z]),
        np.array([q.x, q.y, q.z, q.w]),
    )


def frame_to_record(frame: Frame, store: Stores = DEFAULT_STORE) -> tuple[str, int, Any]:
    """``(topic, log_time_ns, message)`` of a frame, as a bag writer takes them."""
    return (
        pose_topic(frame.body),
        int(to_ns(frame.arrival_time_s)),
        frame_to_message(frame, store),
    )


def record_to_frame(topic: str, log_time_ns: int, msg: Any) -> Frame:
    """The inverse of :func:`frame_to_record`."""
    return message_to_frame(msg, body_from_topic(topic), log_time_ns)


def batch_to_records(
    batch: FrameBatch, store: Stores = DEFAULT_STORE
) -> list[tuple[str, int, Any]]:
    """Every frame of a batch as ``(topic, log_time_ns, message)``, in the batch's order."""
    return [frame_to_record(f, store) for f in batch.frames()]


def serialize(msg: Any, store: Stores = DEFAULT_STORE) -> bytes:
    """Raw bytes of a message: CDR for ROS 2 stores, ROS 1 wire format for ``ROS1_NOETIC``."""
    ts = typestore(store)
    if store == Stores.ROS1_NOETIC:
        return bytes(ts.serialize_ros1(msg, POSE_MSGTYPE))
    return bytes(ts.serialize_cdr(msg, POSE_MSGTYPE))


def deserialize(raw: bytes, store: Stores = DEFAULT_STORE) -> Any:
    """The inverse of :func:`serialize`."""
    ts = typestore(store)
    if store == Stores.ROS1_NOETIC:
        return ts.deserialize_ros1(raw, POSE_MSGTYPE)
    return ts.deserialize_cdr(raw, POSE_MSGTYPE)
