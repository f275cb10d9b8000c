"""The AR.Drone 2.0 airframe: rotor layout, mixer, motor lag, thrust limits and body drag.

Vectorised over drones: every function takes arrays with a leading drone axis ``n`` and
uses no Python loop over drones. Units SI; body frame FLU (x forward, y left, z up).

Rotor layout (X configuration, as the AR.Drone 2.0; paparazzi ``simple_ardrone2.xml``):
rotor i sits at ``arm_length_m * (cos a_i, sin a_i, 0)`` with a_i = 45, 135, 225, 315 deg
(front left, rear left, rear right, front right). Front left and rear right spin clockwise
seen from above, so their drag torque on the body is counter-clockwise (+z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from scenarios.vehicle import Drone

FloatArray = NDArray[np.float64]

ROTOR_ANGLES_RAD = np.deg2rad([45.0, 135.0, 225.0, 315.0])
# +1: the rotor's drag torque on the body is +z (rotor spins clockwise seen from above).
ROTOR_YAW_SIGN = np.array([1.0, -1.0, 1.0, -1.0])
AIR_DENSITY_KG_M3 = 1.204  # dry air at 20 C, sea level


def rotation_matrices(q_xyzw: FloatArray) -> FloatArray:
    """Body-to-world rotation matrices (n, 3, 3) from unit quaternions (n, 4) in xyzw order."""
    x, y, z, w = q_xyzw[:, 0], q_xyzw[:, 1], q_xyzw[:, 2], q_xyzw[:, 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    r = np.empty((len(q_xyzw), 3, 3))
    r[:, 0, 0] = 1.0 - 2.0 * (yy + zz)
    r[:, 0, 1] = 2.0 * (xy - wz)
    r[:, 0, 2] = 2.0 * (xz + wy)
    r[:, 1, 0] = 2.0 * (xy + wz)
    r[:, 1, 1] = 1.0 - 2.0 * (xx + zz)
    r[:, 1, 2] = 2.0 * (yz - wx)
    r[:, 2, 0] = 2.0 * (xz - wy)
    r[:, 2, 1] = 2.0 * (yz + wx)
    r[:, 2, 2] = 1.0 - 2.0 * (xx + yy)
    return r


def euler_zyx(r: FloatArray) -> FloatArray:
    """ZYX (roll, pitch, yaw) in radians, (n, 3), from rotation matrices (n, 3, 3)."""
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    pitch = np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    return np.stack((roll, pitch, yaw), axis=1)


def quaternion_from_yaw(yaw_rad: FloatArray) -> FloatArray:
    """Unit quaternions (n, 4) xyzw of a level attitude with heading ``yaw_rad`` (n,)."""
    half = 0.5 * np.asarray(yaw_rad, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack((zeros, zeros, np.sin(half), np.cos(half)), axis=1)


@dataclass(frozen=True)
class Airframe:
    """Constant airframe quantities derived from the scenario's ``[drone]`` section.

    Attributes:
        mass_kg, inertia_kg_m2 (3,): rigid body.
        max_thrust_n: per-motor thrust limit (the lower limit is 0 N).
        motor_tau_s: first-order lag from commanded to actual rotor thrust.
        mix (4, 4): [collective thrust, torque x, torque y, torque z] = mix @ rotor thrusts.
        unmix (4, 4): its inverse (rotor thrusts from wrench).
        linear_drag_per_s: horizontal drag force = -mass * this * horizontal velocity.
        quadratic_drag_kg_m: 0.5 * air density * Cd*A, force = -this * |v| * v.
    """

    mass_kg: float
    inertia_kg_m2: FloatArray
    max_thrust_n: float
    motor_tau_s: float
    mix: FloatArray
    unmix: FloatArray
    linear_drag_per_s: float
    quadratic_drag_kg_m: float
    hull_half_size_m: float
    hull_half_height_m: float

    @classmethod
    def from_section(cls, d: Drone) -> Airframe:
        xy = d.arm_length_m * np.stack((np.cos(ROTOR_ANGLES_RAD), np.sin(ROTOR_ANGLES_RAD)))
        mix = np.vstack(
            (
                np.ones(4),
                xy[1],  # torque x = y_i * f_i
                -xy[0],  # torque y = -x_i * f_i
                ROTOR_YAW_SIGN * d.yaw_torque_per_thrust_m,
            )
        )
        return cls(
            mass_kg=d.mass_kg,
            inertia_kg_m2=np.asarray(d.inertia_kg_m2, dtype=float),
            max_thrust_n=d.max_thrust_per_motor_n,
            motor_tau_s=d.motor_tau_s,
            mix=mix,
            unmix=np.linalg.inv(mix),
            linear_drag_per_s=d.linear_drag_per_s,
            quadratic_drag_kg_m=0.5 * AIR_DENSITY_KG_M3 * d.drag_area_m2,
            hull_half_size_m=0.5 * d.hull_size_m,
            hull_half_height_m=0.5 * d.hull_height_m,
        )

    def hover_thrust_n(self, gravity_m_s2: float) -> float:
        """Per-motor thrust that holds a level hover."""
        return self.mass_kg * gravity_m_s2 / 4.0

    def motor_decay(self, dt_s: float) -> float:
        """exp(-dt / tau): the exact zero-order-hold discretisation of the motor lag."""
        return math.exp(-dt_s / self.motor_tau_s)

    def body_wrench(self, thrust_n: FloatArray) -> FloatArray:
        """[collective thrust, torque x, y, z] in the body frame, (n, 4), from rotor thrusts (n, 4)."""
        return thrust_n @ self.mix.T

    def drag_force(self, velocity_m_s: FloatArray) -> FloatArray:
        """World-frame body drag (n, 3): linear on the horizontal velocity (tum_ardrone's c1)
        plus quadratic on the whole velocity (paparazzi's Cd*A)."""
        speed = np.sqrt(np.einsum("ij,ij->i", velocity_m_s, velocity_m_s))
        force = (-self.quadratic_drag_kg_m * speed)[:, None] * velocity_m_s
        force[:, :2] -= self.mass_kg * self.linear_drag_per_s * velocity_m_s[:, :2]
        return force
