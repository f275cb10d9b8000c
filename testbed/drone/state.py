"""What the world reports: firmware modes, crash events and the frozen per-tick state.

Frames: ENU world (x east, y north, z up); the body frame is FLU (x forward, y left, z up);
Euler angles are ZYX (yaw about world +z, then pitch, then roll). All arrays have one row
per drone, in the order of :attr:`WorldState.names`, and are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Mode(IntEnum):
    """Firmware states, as ardrone_autonomy's navdata ``state`` names them."""

    LANDED = 0
    TAKING_OFF = 1
    HOVERING = 2
    FLYING = 3
    LANDING = 4
    EMERGENCY = 5


# ardrone_autonomy's Navdata ``state`` codes (0 unknown, 2 landed, 3 flying, 4 hovering,
# 6 taking off, 8 landing); it has no emergency state (that is a flag), so emergency is 0.
NAVDATA_STATE: dict[Mode, int] = {
    Mode.LANDED: 2,
    Mode.TAKING_OFF: 6,
    Mode.HOVERING: 4,
    Mode.FLYING: 3,
    Mode.LANDING: 8,
    Mode.EMERGENCY: 0,
}


@dataclass(frozen=True)
class CrashEvent:
    """A drone marked crashed at ``t_s``; ``reason`` is one human-readable line."""

    t_s: float
    drone: int
    name: str
    reason: str


@dataclass(frozen=True)
class WorldState:
    """The true state of every drone after the last physics tick.

    Attributes:
        t_s: simulation time, seconds.
        tick: physics ticks since t = 0.
        names: drone names (mocap bodies, ROS namespaces), shape (n,).
        position_m: body origin (centre of mass) in the world, (n, 3).
        quaternion_xyzw: body to world rotation, (n, 4), PyBullet order.
        velocity_m_s: linear velocity in the world frame, (n, 3).
        angular_velocity_rad_s: angular velocity in the world frame, (n, 3).
        body_rates_rad_s: angular velocity in the body frame (p, q, r), (n, 3).
        euler_rad: ZYX roll, pitch, yaw, (n, 3); positive roll lowers the right side,
            positive pitch lowers the nose.
        yaw_rad: heading about +z from east, (n,), in (-pi, pi].
        mode: firmware state per drone as :class:`Mode` values, (n,) int.
        command: the command the firmware is applying (after link latency and loss), (n, 4).
        crashed: (n,) bool; a crashed drone stays crashed (its firmware in emergency).
        crash_reason: per drone, "" while not crashed.
        external_force_n: the world-frame force set by ``set_external_force``, (n, 3).
    """

    t_s: float
    tick: int
    names: tuple[str, ...]
    position_m: FloatArray
    quaternion_xyzw: FloatArray
    velocity_m_s: FloatArray
    angular_velocity_rad_s: FloatArray
    body_rates_rad_s: FloatArray
    euler_rad: FloatArray
    yaw_rad: FloatArray
    mode: NDArray[np.int8]
    command: FloatArray
    crashed: NDArray[np.bool_]
    crash_reason: tuple[str, ...]
    external_force_n: FloatArray

    @property
    def n(self) -> int:
        return len(self.names)

    def modes(self) -> tuple[Mode, ...]:
        """The firmware states as :class:`Mode` members."""
        return tuple(Mode(int(m)) for m in self.mode)
