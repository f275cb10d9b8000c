"""Message groups: the messages of one recorder call as plain data, and their bytes.

A group is the messages of one recorder call (a tick's frames, estimates, states or
commands, a TFMessage, the scene's MarkerArray) as plain data, ``payload``;
:func:`expand_group` turns it into the messages' bytes (``cdr`` or ``ros1``) with packers
that need no typestore (:mod:`mocap.bags.wire` and the ones below, each pinned by a test to
rosbags' serialiser: :func:`mocap.bags.messages.tf_bytes`, ``marker_array_bytes``, ...).

The recording process hands groups to a writer process (:mod:`mocap.bags.writer_process`),
which expands them: the per-message work leaves the recording process, and both writers
write the bytes of the same function. This module imports no typestore (rosbags' ROS 2
stores take a third of the writer process's start-up), so that process imports it alone;
:mod:`mocap.bags.messages` re-exports its public names.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from mocap.bags import rosmsg, wire

if TYPE_CHECKING:
    from mocap.frames import FrameBatch

NS_PER_S = 1_000_000_000
WORLD_FRAME = "world"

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


# -- groups -----------------------------------------------------------------------------------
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

    ``values`` (n, 85) float64 bytes, all bodies' rows
    (:func:`mocap.bags.messages.odometry_values` or :func:`mocap.bags.messages.estimate_values`).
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
    twist = wire.twist
    # A row (linear.y, linear.x, linear.z, angular.z) is the Twist linear (x, y, z) = (row[1],
    # row[0], row[2]), angular (0, 0, row[3]) (mocap.bags.messages.twist_from_command).
    return [
        (
            i,
            stamp_ns,
            twist(encoding, (c[4 * i + 1], c[4 * i], c[4 * i + 2]), (0.0, 0.0, c[4 * i + 3])),
        )
        for i in range(len(c) // 4)
    ]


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


# -- the scene's packers ----------------------------------------------------------------------
def _cdr_string(text: str) -> bytes:
    """A CDR string: length, bytes, NUL (aligned by the caller, :func:`_cdr_put_string`)."""
    raw = text.encode() + b"\0"
    return struct.pack("<I", len(raw)) + raw


def _ros1_string(text: str) -> bytes:
    """A ROS 1 string: length, bytes (no NUL)."""
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _cdr_align(out: bytearray, n: int) -> None:
    """Pad ``out`` to a multiple of ``n`` counted from after the 4-byte encapsulation."""
    out += b"\0" * (-(len(out) - 4) % n)


def _cdr_put_string(out: bytearray, text: str) -> None:
    _cdr_align(out, 4)
    out += _cdr_string(text)


def tf_packed(
    encoding: str, stamp_ns: int, parent: str, children: Sequence[str], values: bytes
) -> bytes:
    """The bytes of :func:`mocap.bags.messages.tf_bytes`, packed directly (pinned by a test).

    ``values``: (n, 7) float64 bytes ``x y z qx qy qz qw``, one row per child.
    """
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    rows = [values[56 * i : 56 * i + 56] for i in range(len(children))]
    if encoding == "ros1":
        head = struct.pack("<III", 0, sec, nsec) + _ros1_string(parent)
        parts = [struct.pack("<I", len(children))]
        for child, row in zip(children, rows, strict=True):
            parts += [head, _ros1_string(child), row]
        return b"".join(parts)
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<I", len(children))
    for child, row in zip(children, rows, strict=True):
        _cdr_align(out, 4)
        out += struct.pack("<iI", sec, nsec)
        _cdr_put_string(out, parent)
        _cdr_put_string(out, child)
        _cdr_align(out, 8)
        out += row
    return bytes(out)


def _tf_group(
    encoding: str, stamp_ns: int, parent: str, children: tuple[str, ...], values: bytes
) -> GroupMessages:
    """One TFMessage (topic index 0): ``values`` (n, 7) float64 bytes, one row per child."""
    return [(0, stamp_ns, tf_packed(encoding, stamp_ns, parent, children, values))]


_ZERO_STAMP = bytes(8)  # (sec, nanosec) 0: a marker's stamp before it is spliced in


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
    """The bytes of :func:`mocap.bags.messages.marker_array_bytes`, packed directly (pinned by a test).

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
