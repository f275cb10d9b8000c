"""Safety checks, vectorised over drones: geofence, flip, hard floor contact, drone collisions.

Every check returns one reason string per drone ("" when safe); the world marks a drone with
a reason crashed (its firmware goes to emergency for good) and tells the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from scenarios.vehicle import World

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class SafetyLimits:
    """The lab's limits from the ``[world]`` section, in SI units."""

    volume_min_m: FloatArray
    volume_max_m: FloatArray
    min_cos_tilt: float
    max_landing_speed_m_s: float
    min_separation_m: float
    geofence: bool

    @classmethod
    def from_section(cls, w: World, geofence: bool = True) -> SafetyLimits:
        """The limits of the scenario's ``[world]`` section."""
        return cls(
            volume_min_m=np.asarray(w.capture_volume.min_m, dtype=float),
            volume_max_m=np.asarray(w.capture_volume.max_m, dtype=float),
            min_cos_tilt=math.cos(math.radians(w.max_tilt_deg)),
            max_landing_speed_m_s=w.max_landing_speed_m_s,
            min_separation_m=w.min_separation_m,
            geofence=geofence,
        )


def check(
    limits: SafetyLimits,
    names: tuple[str, ...],
    position_m: FloatArray,
    rot: FloatArray,
    impact_velocity_m_s: FloatArray,
    floor_contact: BoolArray,
    drone_contact: NDArray[np.bool_],
    geometry: bool = True,
) -> list[str]:
    """Reasons (one per drone, "" if safe) for crashing now, worded for people.

    The world calls this only when something may be up: a contact, or a geometric check that
    :func:`testbed.drone.kernels.geometry_screen` did not pass.

    Args:
        limits: the scenario's safety limits.
        names: the drones' names, for the reasons' wording.
        position_m: (n, 3) positions after the tick.
        rot: (n, 3, 3) body-to-world rotations after the tick.
        impact_velocity_m_s: (n, 3) velocities before the tick (a contact has already
            absorbed the velocity after it).
        floor_contact: (n,) the drone touches the floor.
        drone_contact: (n, n) symmetric, drones touching each other (PyBullet contacts).
        geometry: also check the geofence, the tilt and the separation; the world does this
            every few ticks and the contact checks (floor impact, touching drones) every tick.
    """
    n = len(names)
    reasons = [""] * n
    lo, hi = limits.volume_min_m, limits.volume_max_m
    outside: BoolArray = np.zeros(n, dtype=bool)
    if limits.geofence and geometry:
        outside = np.asarray(((position_m < lo) | (position_m > hi)).any(axis=1))
    flipped: BoolArray = np.logical_and(rot[:, 2, 2] < limits.min_cos_tilt, geometry)
    speed = np.sqrt((impact_velocity_m_s * impact_velocity_m_s).sum(axis=1))
    hard: BoolArray = np.logical_and(floor_contact, speed > limits.max_landing_speed_m_s)
    if geometry:
        diff = position_m[:, None, :] - position_m[None, :, :]
        dist = np.sqrt((diff * diff).sum(axis=2))
    else:
        dist = np.full((n, n), np.inf)
    close: BoolArray = np.logical_or(dist < limits.min_separation_m, drone_contact)
    np.fill_diagonal(close, False)
    collided: BoolArray = np.asarray(close.any(axis=1))
    if not (outside.any() or flipped.any() or hard.any() or collided.any()):
        return reasons
    for i in range(n):  # only when something happened: reasons are text
        if collided[i]:
            others = ", ".join(names[j] for j in np.flatnonzero(close[i]))
            reasons[i] = f"collided with {others} (centres {dist[i][close[i]].min():.2f} m apart)"
        elif hard[i]:
            reasons[i] = (
                f"hit the floor at {speed[i]:.2f} m/s "
                f"(world.max_landing_speed_m_s {limits.max_landing_speed_m_s})"
            )
        elif flipped[i]:
            tilt = math.degrees(math.acos(float(np.clip(rot[i, 2, 2], -1.0, 1.0))))
            limit = math.degrees(math.acos(limits.min_cos_tilt))
            reasons[i] = f"flipped: tilt {tilt:.0f} deg beyond world.max_tilt_deg {limit:.0f}"
        elif outside[i]:
            p = ", ".join(f"{v:.2f}" for v in position_m[i])
            reasons[i] = (
                f"left the capture volume at ({p}) m "
                f"(world.capture_volume {lo.tolist()} to {hi.tolist()})"
            )
    return reasons
