"""Motion-capture frames: one pose of one rigid body, and a batch of them as arrays.

Conventions (:mod:`scenarios.conventions`): ENU world frame, metres, seconds of simulation
time, quaternions in ``(x, y, z, w)`` order (ROS ``geometry_msgs/Quaternion`` order), yaw about +z in radians.
Times are whole nanoseconds expressed in seconds (``ns / 1e9``), as a mocap driver stamps
them, so that a frame survives a round trip through a ROS stamp bit for bit.

A lost frame is absent: a batch never holds NaN (real drivers drop a message, they never
send NaN; vrpn_client_ros publishes only the poses it receives).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# The shared conventions' helpers, re-exported: mocap's callers find them beside the frames.
from scenarios.conventions import quaternion_from_yaw as quaternion_from_yaw
from scenarios.conventions import wrap_angle as wrap_angle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

NS_PER_S = 1_000_000_000


def to_ns(t_s: float | FloatArray) -> IntArray:
    """Seconds to whole nanoseconds (rounded), as int64 (array or 0-d)."""
    return np.rint(np.asarray(t_s, dtype=np.float64) * NS_PER_S).astype(np.int64)


def from_ns(t_ns: int | IntArray) -> FloatArray:
    """Whole nanoseconds to seconds, float64 (array or 0-d)."""
    return np.asarray(t_ns, dtype=np.int64) / NS_PER_S


def quantize_time(t_s: float | FloatArray) -> FloatArray:
    """Times snapped to whole nanoseconds, so ``from_ns(to_ns(t)) == t`` exactly afterwards."""
    return from_ns(to_ns(t_s))


def _frozen(a: object, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.array(a, dtype=np.float64)  # a copy: the caller's array may change later
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Frame:
    """One mocap pose of one rigid body.

    Attributes:
        body: the rigid body's name (the scenario's UAV name).
        capture_time_s: when the cameras saw the pose (the ROS header stamp).
        arrival_time_s: when the frame reached the ground station (>= capture time;
            the bag's log time).
        position_m: (3,) position in the ENU world frame, metres (read-only).
        quaternion_xyzw: (4,) unit quaternion, body to world, ``(x, y, z, w)`` (read-only).
    """

    body: str
    capture_time_s: float
    arrival_time_s: float
    position_m: FloatArray
    quaternion_xyzw: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "capture_time_s", float(self.capture_time_s))
        object.__setattr__(self, "arrival_time_s", float(self.arrival_time_s))
        object.__setattr__(self, "position_m", _frozen(self.position_m, (3,), "position_m"))
        object.__setattr__(
            self, "quaternion_xyzw", _frozen(self.quaternion_xyzw, (4,), "quaternion_xyzw")
        )
        if self.arrival_time_s < self.capture_time_s:
            raise ValueError(
                f"frame of {self.body!r}: arrival {self.arrival_time_s} s is before "
                f"capture {self.capture_time_s} s"
            )

    @property
    def yaw_rad(self) -> float:
        """Yaw about +z in (-pi, pi], radians."""
        return float(yaw_from_quaternion(self.quaternion_xyzw[None, :])[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        return (
            self.body == other.body
            and self.capture_time_s == other.capture_time_s
            and self.arrival_time_s == other.arrival_time_s
            and np.array_equal(self.position_m, other.position_m)
            and np.array_equal(self.quaternion_xyzw, other.quaternion_xyzw)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable-looking arrays: not hashable


@dataclass(frozen=True, eq=False)
class FrameBatch:
    """Frames as arrays (m frames), in the order they arrived (or were captured).

    Attributes:
        bodies: the names that ``body_index`` points into (all bodies of the stream).
        body_index: (m,) int64 index into ``bodies``.
        capture_time_s: (m,) capture times, seconds.
        arrival_time_s: (m,) arrival times, seconds.
        position_m: (m, 3) ENU positions, metres.
        quaternion_xyzw: (m, 4) unit quaternions ``(x, y, z, w)``.
    """

    bodies: tuple[str, ...]
    body_index: IntArray
    capture_time_s: FloatArray
    arrival_time_s: FloatArray
    position_m: FloatArray
    quaternion_xyzw: FloatArray
    _frames: list[Frame] | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return int(self.body_index.shape[0])

    @staticmethod
    def of_arrays(
        bodies: tuple[str, ...],
        body_index: IntArray,
        capture_time_s: FloatArray,
        arrival_time_s: FloatArray,
        position_m: FloatArray,
        quaternion_xyzw: FloatArray,
    ) -> FrameBatch:
        """The batch of these arrays as they are (no copy, no check), for per-tick callers.

        Same fields as the constructor (``bodies`` already a tuple). The frozen dataclass's
        ``__init__`` sets each field through ``object.__setattr__``, about 1.5 us a batch;
        filling the instance dictionary directly costs a third of that, which counts at
        every mocap tick.
        """
        batch = object.__new__(FrameBatch)
        batch.__dict__.update(
            bodies=bodies,
            body_index=body_index,
            capture_time_s=capture_time_s,
            arrival_time_s=arrival_time_s,
            position_m=position_m,
            quaternion_xyzw=quaternion_xyzw,
            _frames=None,
        )
        return batch

    @staticmethod
    def empty(bodies: Sequence[str]) -> FrameBatch:
        """A batch with no frame."""
        return FrameBatch.of_arrays(
            tuple(bodies),
            np.zeros(0, np.int64),
            np.zeros(0),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros((0, 4)),
        )

    @staticmethod
    def concatenate(bodies: Sequence[str], batches: Sequence[FrameBatch]) -> FrameBatch:
        """The batches one after the other (same ``bodies``)."""
        batches = [b for b in batches if len(b)]
        if not batches:
            return FrameBatch.empty(bodies)
        if len(batches) == 1:
            return batches[0]
        return FrameBatch.of_arrays(
            tuple(bodies),
            np.concatenate([b.body_index for b in batches]),
            np.concatenate([b.capture_time_s for b in batches]),
            np.concatenate([b.arrival_time_s for b in batches]),
            np.concatenate([b.position_m for b in batches]),
            np.concatenate([b.quaternion_xyzw for b in batches]),
        )

    def select(self, mask: NDArray[np.bool_] | IntArray) -> FrameBatch:
        """The frames where ``mask`` is true (or at the given indices), same order."""
        return FrameBatch.of_arrays(
            self.bodies,
            self.body_index[mask],
            self.capture_time_s[mask],
            self.arrival_time_s[mask],
            self.position_m[mask],
            self.quaternion_xyzw[mask],
        )

    def of_body(self, body: str) -> FrameBatch:
        """Only the frames of one body."""
        return self.select(self.body_index == self.bodies.index(body))

    def frames(self) -> list[Frame]:
        """The batch as :class:`Frame` objects (built once, then cached)."""
        if self._frames is None:
            out = [
                Frame(
                    self.bodies[int(i)],
                    float(tc),
                    float(ta),
                    p,
                    q,
                )
                for i, tc, ta, p, q in zip(
                    self.body_index,
                    self.capture_time_s,
                    self.arrival_time_s,
                    self.position_m,
                    self.quaternion_xyzw,
                    strict=True,
                )
            ]
            object.__setattr__(self, "_frames", out)
        return list(self._frames or [])

    @staticmethod
    def from_frames(bodies: Sequence[str], frames: Iterable[Frame]) -> FrameBatch:
        """Frames (of bodies named in ``bodies``) as a batch; an unknown body is a ValueError."""
        frames = list(frames)
        names = tuple(bodies)
        lookup = {b: i for i, b in enumerate(names)}
        try:
            idx = np.array([lookup[f.body] for f in frames], dtype=np.int64)
        except KeyError as exc:
            raise ValueError(
                f"frame of unknown body {exc.args[0]!r}; expected one of {names}"
            ) from None
        if not frames:
            return FrameBatch.empty(names)
        return FrameBatch(
            names,
            idx,
            np.array([f.capture_time_s for f in frames]),
            np.array([f.arrival_time_s for f in frames]),
            np.stack([f.position_m for f in frames]),
            np.stack([f.quaternion_xyzw for f in frames]),
        )


# --- quaternion helpers, vectorised over the leading axis -------------------------------


def yaw_from_quaternion(q_xyzw: FloatArray) -> FloatArray:
    """(m, 4) quaternions ``(x, y, z, w)`` to (m,) yaw about +z (ZYX Euler), radians in (-pi, pi]."""
    x, y, z, w = q_xyzw[:, 0], q_xyzw[:, 1], q_xyzw[:, 2], q_xyzw[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _product_tensor() -> FloatArray:
    """T with ``(a * b)_i = sum_jk T_ijk a_j b_k`` for ``(x, y, z, w)`` quaternions."""
    t = np.zeros((4, 4, 4))
    x, y, z, w = range(4)
    for i, j, k, sign in (
        (x, w, x, 1), (x, x, w, 1), (x, y, z, 1), (x, z, y, -1),
        (y, w, y, 1), (y, x, z, -1), (y, y, w, 1), (y, z, x, 1),
        (z, w, z, 1), (z, x, y, 1), (z, y, x, -1), (z, z, w, 1),
        (w, w, w, 1), (w, x, x, -1), (w, y, y, -1), (w, z, z, -1),
    ):  # fmt: skip
        t[i, j, k] = sign
    return t


_PRODUCT = _product_tensor()
_add_reduce = np.add.reduce
_max_reduce = np.maximum.reduce


def quaternion_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a * b`` of (m, 4) ``(x, y, z, w)`` quaternions (rotate by b, then a)."""
    # One contraction instead of sixteen array expressions: the arrays are short (m bodies).
    return np.einsum("ijk,...j,...k->...i", _PRODUCT, a, b)


def quaternion_from_rotvec(v: FloatArray) -> FloatArray:
    """(m, 3) rotation vectors (axis times angle, radians) to (m, 4) ``(x, y, z, w)``."""
    # ufunc reductions directly: np.sum / ndarray.max add microseconds of Python per call.
    a2 = _add_reduce(v * v, axis=-1)
    angle = np.sqrt(a2)
    out = np.empty((*v.shape[:-1], 4))
    if _max_reduce(a2, axis=None, initial=0.0) < 1e-4:
        # sin(a/2)/a by its series: exact to 1e-18 below 0.01 rad (mocap noise), no 0/0.
        scale = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    else:
        scale = np.sin(0.5 * angle) / np.where(angle > 0.0, angle, 1.0)
        scale = np.where(angle > 0.0, scale, 0.5)
    out[..., :3] = v * scale[..., None]
    out[..., 3] = np.cos(0.5 * angle)
    return out
