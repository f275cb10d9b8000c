"""Fast encoders of the recorder's fixed-layout messages straight to wire bytes.

Building rosbags message objects and serialising them costs about 10 to 20 us per message;
a trial records some 500 messages per simulated second, so the recorder writes
PoseStamped, Twist and Odometry with precompiled :mod:`struct` layouts instead. The bytes
are exactly those rosbags writes for the message objects of :mod:`mocap.bags.rosmsg` and
:mod:`mocap.bags.messages` (tested byte for byte), in both encodings:

- ``cdr`` (ROS 2): a 4-byte encapsulation header (little endian), then fields aligned to
  their size relative to the end of that header; strings as uint32 length (with the NUL)
  and the bytes with their NUL;
- ``ros1``: packed little endian, no alignment; ``std_msgs/Header`` is ``uint32 seq``
  (written 0), ``time`` (uint32 sec, uint32 nsec), string as uint32 length and bytes.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import cache

NS_PER_S = 1_000_000_000
_CDR_LE = b"\x00\x01\x00\x00"


def _pad(offset: int, align: int) -> int:
    return (-offset) % align


@cache
def pose_stamped_layout(encoding: str, frame_id: str) -> struct.Struct:
    """Layout of ``geometry_msgs/PoseStamped``: stamp, frame_id, position (3), orientation (4)."""
    fid = frame_id.encode()
    if encoding == "cdr":
        n = len(fid) + 1
        return struct.Struct(f"<4siII{n}s{_pad(12 + n, 8)}x7d")
    return struct.Struct(f"<IIII{len(fid)}s7d")


@cache
def _pose_packer(
    encoding: str, frame_id: str
) -> tuple[Callable[..., bytes], tuple[object, ...], tuple[object, ...]]:
    """(pack, fields before the stamp, fields between stamp and pose) of one layout."""
    fid = frame_id.encode()
    lay = pose_stamped_layout(encoding, frame_id)
    if encoding == "cdr":
        return lay.pack, (_CDR_LE,), (len(fid) + 1, fid)
    return lay.pack, (0,), (len(fid), fid)


def pose_stamped(
    encoding: str, stamp_ns: int, frame_id: str, p: list[float], q: list[float]
) -> bytes:
    """PoseStamped bytes: ``p`` (x, y, z) metres, ``q`` (x, y, z, w)."""
    pack, head, mid = _pose_packer(encoding, frame_id)
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    return pack(*head, sec, nsec, *mid, *p, *q)


_TWIST = {"cdr": struct.Struct("<4s6d"), "ros1": struct.Struct("<6d")}


def twist(encoding: str, linear: tuple[float, ...], angular: tuple[float, ...]) -> bytes:
    """``geometry_msgs/Twist`` bytes."""
    if encoding == "cdr":
        return _TWIST["cdr"].pack(_CDR_LE, *linear, *angular)
    return _TWIST["ros1"].pack(*linear, *angular)


def empty(encoding: str) -> bytes:
    """``std_msgs/Empty`` bytes: ROS 2's one ``uint8`` placeholder member, ROS 1's nothing."""
    return _CDR_LE + b"\x00" if encoding == "cdr" else b""


@cache
def odometry_layout(encoding: str, frame_id: str, child_frame_id: str) -> struct.Struct:
    """Layout of ``nav_msgs/Odometry``: header, child frame, pose (7), cov (36), twist (6), cov (36)."""
    a, b = frame_id.encode(), child_frame_id.encode()
    if encoding == "cdr":
        na, nb = len(a) + 1, len(b) + 1
        off = 12 + na
        pad1 = _pad(off, 4)
        off += pad1 + 4 + nb
        return struct.Struct(f"<4siII{na}s{pad1}xI{nb}s{_pad(off, 8)}x85d")
    return struct.Struct(f"<IIII{len(a)}sI{len(b)}s85d")


def odometry(
    encoding: str,
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    values: list[float],
) -> bytes:
    """Odometry bytes; ``values`` the 85 doubles.

    Pose (7), pose covariance (36), twist (6), twist covariance (36), in message order.
    """
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    lay = odometry_layout(encoding, frame_id, child_frame_id)
    a, b = frame_id.encode(), child_frame_id.encode()
    if encoding == "cdr":
        return lay.pack(_CDR_LE, sec, nsec, len(a) + 1, a, len(b) + 1, b, *values)
    return lay.pack(0, sec, nsec, len(a), a, len(b), b, *values)


def _parts(encoding: str, message: bytes, values: int) -> tuple[struct.Struct, bytes, bytes]:
    """Where the stamp sits in a packed message.

    ``(stamp, before, between)`` of a message packed with a zero stamp and ``values``
    zero doubles at its end: in both encodings the stamp (sec, nsec) is bytes 4 to 12, after
    the CDR header or ROS 1's Header.seq.
    """
    stamp = struct.Struct("<iI" if encoding == "cdr" else "<II")
    return stamp, message[:4], message[12 : len(message) - 8 * values]


@cache
def odometry_parts(
    encoding: str, frame_id: str, child_frame_id: str
) -> tuple[struct.Struct, bytes, bytes]:
    """``(stamp, before, between)``.

    Odometry bytes are ``before + stamp.pack(sec, nsec) + between`` followed by the 85 values as
    little-endian doubles (``row.tobytes()``).

    Cut from :func:`odometry`'s own bytes, where they vary: the stamp and values.
    """
    return _parts(encoding, odometry(encoding, 0, frame_id, child_frame_id, [0.0] * 85), 85)


@cache
def pose_stamped_parts(encoding: str, frame_id: str) -> tuple[struct.Struct, bytes, bytes]:
    """``(stamp, before, between)``.

    PoseStamped bytes are ``before + stamp.pack(sec, nsec) + between`` followed by position (3)
    and orientation (4) as little-endian doubles.

    Cut from :func:`pose_stamped`'s own bytes, where they vary.
    """
    return _parts(encoding, pose_stamped(encoding, 0, frame_id, [0.0] * 3, [0.0] * 4), 7)
