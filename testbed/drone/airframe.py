"""The AR.Drone 2.0 airframe: rotor layout, mixer, motor lag, thrust limits and body drag.

Vectorised over drones: every function takes arrays with a leading drone axis ``n`` and
uses no Python loop over drones. Units SI; body frame FLU (x forward, y left, z up).

Rotor layout (X configuration, as the AR.Drone 2.0; paparazzi ``simple_ardrone2.xml``):
rotor i sits at ``arm_length_m * (cos a_i, sin a_i, 0)`` with a_i = 45, 135, 225, 315 deg
(front left, rear left, rear right, front right). Front left and rear right spin clockwise
seen from above, so their drag torque on the body is counter-clockwise (+z).

Yaw is the one place where the model is not rotor by rotor. Each rotor's drag torque
(``yaw_torque_per_thrust_m`` x its lagged thrust) acts on the body, but the firmware's yaw-rate
loop drives the body through a direct yaw torque (``FirmwareEmulator.yaw_torque_n_m``, limited
to ``drone.yaw_torque_max_n_m``), and the mixer allocates zero net rotor drag torque. Why: the
identified response (tum_ardrone c5 = 25 1/s, 0.04 s to 90-100 deg/s) needs about
0.6 N m at the start of a full yaw step (Izz 0.01356 kg m^2 x 1.75 rad/s / 0.04 s), while four
rotors with paparazzi's 1.557 N limit and OpenMAS's 0.108 s motor lag give at most about
0.03 N m of drag torque (0.2 N m even with 0.1 m per N), reached only after ~0.1 s: a rotor-only
yaw would be 5 to 10 times slower than the real drone that the ground station sees.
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
_ONES_3 = np.ones((3, 1))


def euler_zyx(r: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """ZYX (roll, pitch, yaw) in radians, (n, 3), from rotation matrices (n, 3, 3) (into ``out``)."""
    if out is None:
        out = np.empty((len(r), 3))
    np.arctan2(r[:, 2, 1], r[:, 2, 2], out=out[:, 0])
    np.arctan2(r[:, 1, 0], r[:, 0, 0], out=out[:, 2])
    sin_pitch = np.negative(r[:, 2, 0], out=out[:, 1])
    np.minimum(sin_pitch, 1.0, out=sin_pitch)
    np.maximum(sin_pitch, -1.0, out=sin_pitch)
    np.arcsin(sin_pitch, out=sin_pitch)
    return out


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
    linear_drag_vector: FloatArray  # (3,) -mass * c1 on x and y, 0 on z (N s/m, negated)

    @classmethod
    def from_section(cls, d: Drone) -> Airframe:
        """The airframe of the scenario's ``[drone]`` section."""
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
            linear_drag_vector=-d.mass_kg * d.linear_drag_per_s * np.array([1.0, 1.0, 0.0]),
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
        """World-frame body drag (n, 3).

        Linear on the horizontal velocity (tum_ardrone's c1) plus quadratic on the whole
        velocity (paparazzi's Cd*A).
        """
        speed = np.sqrt((velocity_m_s * velocity_m_s) @ _ONES_3)
        return velocity_m_s * (self.linear_drag_vector - self.quadratic_drag_kg_m * speed)
