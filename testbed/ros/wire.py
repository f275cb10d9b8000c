"""The messages ``testbed serve`` publishes, serialised straight to ROS 1 wire bytes.

``testbed serve`` publishes about 700 messages a second for two drones; building each as a
genpy object and serialising it field by field cost more than the world's physics. Here each
message is one :class:`struct.Struct` pack of the values serve has at hand, and
:func:`publish_raw` writes those bytes to the subscribers of a normal rospy publisher (of
the real message class, so the topic's type, md5 and connection header are the driver's).
The bytes are exactly what genpy writes for the same message:
``tests/testbed/ros/test_serve_wire.py`` pins every packer to genpy's ``serialize`` and
:func:`publish_raw` to rospy's own publish.

ROS 1 serialisation (little-endian, no padding): ``time`` = uint32 secs, uint32 nsecs;
``string`` = uint32 length + UTF-8 bytes; ``Header`` = uint32 seq, time stamp, string
frame_id; fixed arrays back to back, variable arrays prefixed by a uint32 count.
Covariances (Imu, Odometry) are zeros, as serve filled them before: "unknown".
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
from collections.abc import Sequence
from typing import Any

log = logging.getLogger(__name__)

_TIME = struct.Struct("<II")
_SEQ_STAMP = struct.Struct("<III")
_TRANSFORM = struct.Struct("<7d")
_U32 = struct.Struct("<I")
# Navdata after its header: batteryPercent f, state I, magX..temp 5i, wind 3f, rotX..Z 3f,
# altd i, vx..vz 3f, ax..az 3f, motor1..4 4B, tags_count I, seven empty tag arrays 7I, tm f.
_NAVDATA_BODY = struct.Struct("<fI5i3f3fi3f3f4BI7If")
_ZEROS_9 = b"\0" * (9 * 8)
_ZEROS_36 = b"\0" * (36 * 8)


def _string(text: str) -> bytes:
    raw = text.encode()
    return _U32.pack(len(raw)) + raw


def stamp_of(t_s: float) -> tuple[int, int]:
    """``t_s`` seconds (clamped at 0) as ROS ``(secs, nsecs)``, nsecs in [0, 1e9)."""
    t = max(t_s, 0.0)
    secs = math.floor(t)
    nsecs = round((t - secs) * 1e9)
    if nsecs >= 1_000_000_000:  # rounding up to the next second
        secs, nsecs = secs + 1, nsecs - 1_000_000_000
    return int(secs), int(nsecs)


def publish_raw(impl: Any, data: bytes) -> None:
    """Send one serialised message to every subscriber of a rospy publisher.

    ``impl`` is the publisher's ``rospy.topics._PublisherImpl`` (``Publisher.impl``). Each
    connection gets the TCPROS frame rospy's ``publish`` writes (uint32 length + the bytes),
    through the connection's own ``write_data`` (its statistics count it), without the rest
    of rospy's per-message work (argument checks, a lock, a ``BytesIO``, the header hook): at
    serve's rate that was a third of its publishing cost. The packers number the headers'
    seq themselves, as rospy would. A connection that fails is closed, as rospy closes it
    (which removes it from the topic); the others still get the message.
    """
    conns = impl.connections
    if not conns or impl.closed:
        return
    frame = _U32.pack(len(data)) + data
    impl.message_data_sent += len(frame)
    for c in conns:
        try:
            c.write_data(frame)
        except Exception as exc:  # rospy's own rule: any failure ends that connection
            log.debug("%s: connection %s ended: %s", impl.resolved_name, c.endpoint_id, exc)
            with contextlib.suppress(Exception):  # closing a broken connection may fail too
                c.close()


class _Header:
    """One header layout: a fixed frame_id after seq and stamp."""

    def __init__(self, frame_id: str) -> None:
        self.tail = _string(frame_id)

    def pack(self, seq: int, stamp: tuple[int, int]) -> bytes:
        return _SEQ_STAMP.pack(seq, stamp[0], stamp[1]) + self.tail


class PosePacker:
    """``geometry_msgs/PoseStamped`` in frame ``frame_id``."""

    def __init__(self, frame_id: str) -> None:
        self.header = _Header(frame_id)

    def pack(
        self,
        seq: int,
        stamp: tuple[int, int],
        position: Sequence[float],
        quaternion_xyzw: Sequence[float],
    ) -> bytes:
        """The message: position (3,) m and orientation (4,) x, y, z, w."""
        return self.header.pack(seq, stamp) + _TRANSFORM.pack(*position, *quaternion_xyzw)


class TfPacker:
    """``tf2_msgs/TFMessage``: transforms ``parent -> child`` (one per child, in order)."""

    def __init__(self, parent: str, children: Sequence[str]) -> None:
        self.parent = _Header(parent)
        self.children = [_string(c) for c in children]

    def pack(
        self,
        transforms: Sequence[tuple[int, tuple[int, int], Sequence[float], Sequence[float]]],
    ) -> bytes:
        """The message of ``(child index, stamp, translation (3,), rotation xyzw (4,))`` rows.

        The nested headers' seq is 0, as genpy leaves it (rospy numbers top-level headers
        only; TFMessage has none).
        """
        parts = [_U32.pack(len(transforms))]
        for child, stamp, p, q in transforms:
            parts.append(self.parent.pack(0, stamp))
            parts.append(self.children[child])
            parts.append(_TRANSFORM.pack(*p, *q))
        return b"".join(parts)


class NavdataPacker:
    """``ardrone_autonomy/Navdata`` (:mod:`testbed.ros.navdata`) in frame ``frame_id``.

    The fields serve does not emulate (magnetometer, pressure, temperature, wind, tags) are
    zero, as a genpy message leaves them.
    """

    def __init__(self, frame_id: str) -> None:
        self.header = _Header(frame_id)

    def pack(
        self,
        seq: int,
        stamp: tuple[int, int],
        battery_percent: float,
        state: int,
        rot_deg: Sequence[float],
        altd_mm: int,
        velocity_mm_s: Sequence[float],
        acceleration_g: Sequence[float],
        motors: Sequence[int],
        tm_us: float,
    ) -> bytes:
        """The message; units as :class:`testbed.ros.telemetry.Telemetry` documents them."""
        return self.header.pack(seq, stamp) + _NAVDATA_BODY.pack(
            battery_percent,
            state,
            0,
            0,
            0,
            0,
            0,
            0.0,
            0.0,
            0.0,
            *rot_deg,
            altd_mm,
            *velocity_mm_s,
            *acceleration_g,
            *motors,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            tm_us,
        )


class ImuPacker:
    """``sensor_msgs/Imu`` in frame ``frame_id``, covariances zero."""

    _VEC3 = struct.Struct("<3d")
    _QUAT = struct.Struct("<4d")

    def __init__(self, frame_id: str) -> None:
        self.header = _Header(frame_id)

    def pack(
        self,
        seq: int,
        stamp: tuple[int, int],
        quaternion_xyzw: Sequence[float],
        angular_velocity: Sequence[float],
        linear_acceleration: Sequence[float],
    ) -> bytes:
        """The message: orientation (4,), body rates (3,) rad/s, acceleration (3,) m/s^2."""
        return b"".join(
            (
                self.header.pack(seq, stamp),
                self._QUAT.pack(*quaternion_xyzw),
                _ZEROS_9,
                self._VEC3.pack(*angular_velocity),
                _ZEROS_9,
                self._VEC3.pack(*linear_acceleration),
                _ZEROS_9,
            )
        )


class OdometryPacker:
    """``nav_msgs/Odometry`` in frame ``frame_id`` of ``child_frame_id``, covariances zero."""

    _POSE = struct.Struct("<7d")
    _TWIST = struct.Struct("<6d")

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        self.header = _Header(frame_id)
        self.child = _string(child_frame_id)

    def pack(
        self,
        seq: int,
        stamp: tuple[int, int],
        position: Sequence[float],
        quaternion_xyzw: Sequence[float],
        linear: Sequence[float],
        angular: Sequence[float],
    ) -> bytes:
        """The message: pose (3,) m + (4,), twist linear (3,) m/s and angular (3,) rad/s."""
        return b"".join(
            (
                self.header.pack(seq, stamp),
                self.child,
                self._POSE.pack(*position, *quaternion_xyzw),
                _ZEROS_36,
                self._TWIST.pack(*linear, *angular),
                _ZEROS_36,
            )
        )


def pack_clock(stamp: tuple[int, int]) -> bytes:
    """``rosgraph_msgs/Clock``."""
    return _TIME.pack(*stamp)
