"""What the world starts from and reports: initial states, firmware modes, crash events, state.

Frames: ENU world (x east, y north, z up); the body frame is FLU (x forward, y left, z up);
Euler angles are ZYX (yaw about world +z, then pitch, then roll). All arrays have one row
per drone, in the order of :attr:`WorldState.names`, and are read-only.
"""

from __future__ import annotations

import math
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
class DroneStart:
    """One drone's state when the world is built (``LabWorld.create(start=...)``).

    The drone starts level (no roll, no pitch) and not rotating.

    Attributes:
        position_m: body origin in the world (ENU), metres; z is raised to the hull's
            half height if lower (the drone stands on the floor).
        yaw_rad: heading about +z from east, radians.
        velocity_m_s: linear velocity in the world frame, m/s.
        airborne: True starts the firmware hovering at the start altitude with the motors
            at hover thrust; False starts it landed, motors off.
    """

    position_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    airborne: bool = False

    def __post_init__(self) -> None:
        for name in ("position_m", "velocity_m_s"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"DroneStart.{name}: {v}; expected three finite numbers")
            object.__setattr__(self, name, v)
        if not math.isfinite(self.yaw_rad):
            raise ValueError(f"DroneStart.yaw_rad: {self.yaw_rad}; expected a finite number")
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))
        object.__setattr__(self, "airborne", bool(self.airborne))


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
        """The number of drones."""
        return len(self.names)

    def modes(self) -> tuple[Mode, ...]:
        """The firmware states as :class:`Mode` members."""
        return tuple(Mode(int(m)) for m in self.mode)
