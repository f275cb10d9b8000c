"""What an AR.Drone 2.0's driver reports, computed from the simulated world.

Navdata values, IMU and odometry, and an emulated battery.

Conventions are ardrone_autonomy's (``src/ardrone_driver.cpp``, ``PublishNavdata`` and
``PublishOdometry``; see :mod:`testbed.ros.navdata` for the units): angles in degrees,
counter-clockwise positive about the body's FLU axes (rotX = roll, rotY = pitch, positive
lowering the right side and the nose, as :class:`testbed.drone.WorldState`'s Euler angles);
velocities in mm/s in the body frame; accelerations the accelerometer's specific force in g
(+1 g on z standing still); ``altd`` the height of the hull's underside above the floor in mm
(the ultrasound altimeter's reading); motors 0 to 255 in proportion to each motor's thrust.

The odometry is what the driver integrates from the drone's velocities, here without drift:
positions relative to the drone's start, in its ``odom`` frame (world-aligned), z the altitude.

The battery: the 1000 mAh AR.Drone 2.0 battery gives about 12 minutes of flight (Parrot's
AR.Drone 2.0 specification), so it drains 100 % in :data:`FLIGHT_ENDURANCE_S` of hover
thrust, in proportion to the total thrust, and not at all with the motors off.

:meth:`TelemetryModel.update` runs at 50 Hz in ``testbed serve``: as numpy calls on (2, 3)
arrays it cost more than the arithmetic by far, so it is one compiled call
(:func:`_telemetry_kernel`); :meth:`TelemetryModel.update_reference` is the readable numpy
form, which ``tests/testbed/ros/test_telemetry_kernel.py`` checks the kernel against, bit for
bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from mocap.bags.messages import rotation_matrices
from testbed.drone.state import NAVDATA_STATE, Mode, WorldState

FloatArray = NDArray[np.float64]

FLIGHT_ENDURANCE_S = 12 * 60.0
# The driver converts g to m/s^2 with this factor (imu_msg.linear_acceleration = a * 9.8).
DRIVER_G = 9.8
_STATE_OF_MODE = np.array([NAVDATA_STATE[Mode(m)] for m in range(len(Mode))], dtype=np.int64)
# The kernel's output columns: floats (n, _F) and integers (n, _I), Telemetry's fields as views.
_F_BATTERY, _F_ROT, _F_VEL_MM, _F_ACC_G, _F_QUAT, _F_RATES, _F_ODOM, _F_V_BODY, _F = (
    0, 1, 4, 7, 10, 14, 17, 20, 23,
)  # fmt: skip
_I_STATE, _I_ALTD, _I_MOTORS, _I = 0, 1, 2, 6
# The model's constants for the kernel (a flat float array).
_C_HOVER_TOTAL, _C_MAX_THRUST, _C_G, _C_LANDED_Z, _C = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Telemetry:
    """One navdata sample of every drone (row i = drone i of the world).

    Attributes:
        t_s: simulation time, seconds.
        state: (n,) navdata state codes (2 landed, 6 taking off, 3 flying, 4 hovering,
            8 landing, 0 emergency).
        battery_percent: (n,) 0 to 100.
        rot_deg: (n, 3) rotX, rotY, rotZ in degrees.
        altd_mm: (n,) int, height above the floor, mm.
        velocity_mm_s: (n, 3) body-frame (FLU) velocity, mm/s.
        acceleration_g: (n, 3) body-frame specific force, g.
        motors: (n, 4) int, 0 to 255.
        quaternion_xyzw: (n, 4) body to world.
        body_rates_rad_s: (n, 3) p, q, r.
        odom_position_m: (n, 3) in each drone's odom frame.
        velocity_body_m_s: (n, 3) body-frame velocity, m/s.
    """

    t_s: float
    state: NDArray[np.int64]
    battery_percent: FloatArray
    rot_deg: FloatArray
    altd_mm: NDArray[np.int64]
    velocity_mm_s: FloatArray
    acceleration_g: FloatArray
    motors: NDArray[np.int64]
    quaternion_xyzw: FloatArray
    body_rates_rad_s: FloatArray
    odom_position_m: FloatArray
    velocity_body_m_s: FloatArray


class TelemetryModel:
    """Turns world states into :class:`Telemetry`, keeping the battery and the last velocity.

    Args:
        start_position_m: (n, 3) the drones' positions at start (odom origins).
        landed_z_m: the body's z standing on the floor (``Airframe.hull_half_height_m``).
        hover_thrust_n: one motor's hover thrust, N.
        max_thrust_n: one motor's thrust limit, N (255 on the motor scale).
        gravity_m_s2: gravity.
        battery_percent: the charge at start, percent (one value for every drone).
    """

    def __init__(
        self,
        start_position_m: FloatArray,
        landed_z_m: float,
        hover_thrust_n: float,
        max_thrust_n: float,
        gravity_m_s2: float,
        battery_percent: float = 100.0,
    ) -> None:
        start = np.asarray(start_position_m, dtype=float)
        self.origin_m = start.copy()
        self.landed_z_m = landed_z_m
        self.hover_total_n = 4.0 * hover_thrust_n
        self.max_thrust_n = max_thrust_n
        self.gravity_m_s2 = gravity_m_s2
        n = start.shape[0]
        self.battery = np.full(n, float(battery_percent))
        self._t_prev: float | None = None
        self._v_prev = np.zeros((n, 3))
        consts = np.zeros(_C)
        consts[_C_HOVER_TOTAL] = self.hover_total_n
        consts[_C_MAX_THRUST] = max_thrust_n
        consts[_C_G] = gravity_m_s2
        consts[_C_LANDED_Z] = landed_z_m
        self._consts = consts

    def update(self, state: WorldState, motor_thrust_n: FloatArray) -> Telemetry:
        """The telemetry at ``state.t_s``; drains the battery since the previous call.

        Args:
            state: the world's state.
            motor_thrust_n: (n, 4) each motor's thrust now, N.
        """
        t = state.t_s
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        self._t_prev = t
        n = self.battery.shape[0]
        f = np.empty((n, _F))
        i = np.empty((n, _I), dtype=np.int64)
        _telemetry_kernel(
            state.position_m,
            state.quaternion_xyzw,
            state.velocity_m_s,
            state.euler_rad,
            state.body_rates_rad_s,
            np.asarray(state.mode, dtype=np.int64),
            np.asarray(motor_thrust_n, dtype=float),
            dt,
            self._consts,
            self.origin_m,
            _STATE_OF_MODE,
            self.battery,
            self._v_prev,
            f,
            i,
        )
        return _telemetry_of(t, f, i)

    def update_reference(self, state: WorldState, motor_thrust_n: FloatArray) -> Telemetry:
        """:meth:`update` as numpy formulas: the readable reference the kernel is pinned to."""
        t = state.t_s
        thrust = np.asarray(motor_thrust_n, dtype=float)
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        if dt > 0:
            share = thrust.sum(axis=1) / self.hover_total_n
            self.battery = np.maximum(self.battery - 100.0 * share * dt / FLIGHT_ENDURANCE_S, 0.0)
            accel_world = (state.velocity_m_s - self._v_prev) / dt
        else:
            accel_world = np.zeros_like(state.velocity_m_s)
        self._t_prev = t
        self._v_prev = np.array(state.velocity_m_s)
        rot = rotation_matrices(np.asarray(state.quaternion_xyzw))
        # Body frame = R^T world; the accelerometer reads acceleration minus gravity.
        v_body = np.einsum("nji,nj->ni", rot, state.velocity_m_s)
        specific = accel_world + np.array([0.0, 0.0, self.gravity_m_s2])
        acc_body = np.einsum("nji,nj->ni", rot, specific) / self.gravity_m_s2
        height = np.maximum(state.position_m[:, 2] - self.landed_z_m, 0.0)
        odom = state.position_m - self.origin_m
        odom[:, 2] = height
        motors = np.clip(np.rint(255.0 * thrust / self.max_thrust_n), 0, 255).astype(np.int64)
        return Telemetry(
            t_s=t,
            state=_STATE_OF_MODE[np.asarray(state.mode, dtype=np.int64)],
            battery_percent=self.battery.copy(),
            rot_deg=np.degrees(state.euler_rad),
            altd_mm=np.rint(height * 1000.0).astype(np.int64),
            velocity_mm_s=v_body * 1000.0,
            acceleration_g=acc_body,
            motors=motors,
            quaternion_xyzw=np.array(state.quaternion_xyzw),
            body_rates_rad_s=np.array(state.body_rates_rad_s),
            odom_position_m=odom,
            velocity_body_m_s=v_body,
        )


def _telemetry_of(t_s: float, f: FloatArray, i: NDArray[np.int64]) -> Telemetry:
    """The kernel's outputs as :class:`Telemetry` (its fields are views of ``f`` and ``i``)."""
    return Telemetry(
        t_s=t_s,
        state=i[:, _I_STATE],
        battery_percent=f[:, _F_BATTERY],
        rot_deg=f[:, _F_ROT:_F_VEL_MM],
        altd_mm=i[:, _I_ALTD],
        velocity_mm_s=f[:, _F_VEL_MM:_F_ACC_G],
        acceleration_g=f[:, _F_ACC_G:_F_QUAT],
        motors=i[:, _I_MOTORS:_I],
        quaternion_xyzw=f[:, _F_QUAT:_F_RATES],
        body_rates_rad_s=f[:, _F_RATES:_F_ODOM],
        odom_position_m=f[:, _F_ODOM:_F_V_BODY],
        velocity_body_m_s=f[:, _F_V_BODY:_F],
    )


@njit(cache=True)
def _telemetry_kernel(
    pos: FloatArray,
    quat: FloatArray,
    vel: FloatArray,
    euler: FloatArray,
    rates: FloatArray,
    mode: NDArray[np.int64],
    thrust: FloatArray,
    dt: float,
    consts: FloatArray,
    origin: FloatArray,
    state_of_mode: NDArray[np.int64],
    battery: FloatArray,
    v_prev: FloatArray,
    f: FloatArray,
    i: NDArray[np.int64],
) -> None:  # pragma: no cover - compiled
    """:meth:`TelemetryModel.update_reference` in one call, in the same operation order.

    Updates ``battery`` (n,) and ``v_prev`` (n, 3) in place; writes the float columns into
    ``f`` (n, 23) and the integer ones (state, altd, 4 motors) into ``i`` (n, 6).
    Rotations as :func:`mocap.bags.messages.rotation_matrices`; the sums over three terms
    in index order, as numpy's ``einsum`` adds them.
    """
    hover_total = consts[_C_HOVER_TOTAL]
    max_thrust = consts[_C_MAX_THRUST]
    g = consts[_C_G]
    landed_z = consts[_C_LANDED_Z]
    to_deg = 180.0 / np.pi  # np.degrees
    for n in range(pos.shape[0]):
        v0, v1, v2 = vel[n, 0], vel[n, 1], vel[n, 2]
        if dt > 0:
            share = (thrust[n, 0] + thrust[n, 1] + thrust[n, 2] + thrust[n, 3]) / hover_total
            battery[n] = max(battery[n] - 100.0 * share * dt / FLIGHT_ENDURANCE_S, 0.0)
            a0 = (v0 - v_prev[n, 0]) / dt
            a1 = (v1 - v_prev[n, 1]) / dt
            a2 = (v2 - v_prev[n, 2]) / dt
        else:
            a0 = a1 = a2 = 0.0
        # + [0, 0, g], as the reference adds the vector (x + 0.0 is not always x: -0.0).
        a0 += 0.0
        a1 += 0.0
        a2 += g
        v_prev[n, 0], v_prev[n, 1], v_prev[n, 2] = v0, v1, v2
        x, y, z, w = quat[n, 0], quat[n, 1], quat[n, 2], quat[n, 3]
        r00 = 1 - 2 * (y * y + z * z)
        r01 = 2 * (x * y - z * w)
        r02 = 2 * (x * z + y * w)
        r10 = 2 * (x * y + z * w)
        r11 = 1 - 2 * (x * x + z * z)
        r12 = 2 * (y * z - x * w)
        r20 = 2 * (x * z - y * w)
        r21 = 2 * (y * z + x * w)
        r22 = 1 - 2 * (x * x + y * y)
        # Body frame = R^T world; the accelerometer reads acceleration minus gravity.
        b0 = r00 * v0 + r10 * v1 + r20 * v2
        b1 = r01 * v0 + r11 * v1 + r21 * v2
        b2 = r02 * v0 + r12 * v1 + r22 * v2
        height = max(pos[n, 2] - landed_z, 0.0)
        f[n, _F_BATTERY] = battery[n]
        for k in range(3):
            f[n, _F_ROT + k] = euler[n, k] * to_deg
            f[n, _F_RATES + k] = rates[n, k]
        f[n, _F_VEL_MM] = b0 * 1000.0
        f[n, _F_VEL_MM + 1] = b1 * 1000.0
        f[n, _F_VEL_MM + 2] = b2 * 1000.0
        f[n, _F_ACC_G] = (r00 * a0 + r10 * a1 + r20 * a2) / g
        f[n, _F_ACC_G + 1] = (r01 * a0 + r11 * a1 + r21 * a2) / g
        f[n, _F_ACC_G + 2] = (r02 * a0 + r12 * a1 + r22 * a2) / g
        f[n, _F_QUAT] = x
        f[n, _F_QUAT + 1] = y
        f[n, _F_QUAT + 2] = z
        f[n, _F_QUAT + 3] = w
        f[n, _F_ODOM] = pos[n, 0] - origin[n, 0]
        f[n, _F_ODOM + 1] = pos[n, 1] - origin[n, 1]
        f[n, _F_ODOM + 2] = height
        f[n, _F_V_BODY] = b0
        f[n, _F_V_BODY + 1] = b1
        f[n, _F_V_BODY + 2] = b2
        i[n, _I_STATE] = state_of_mode[mode[n]]
        i[n, _I_ALTD] = np.int64(np.rint(height * 1000.0))
        for k in range(4):
            i[n, _I_MOTORS + k] = np.int64(
                min(max(np.rint(255.0 * thrust[n, k] / max_thrust), 0.0), 255.0)
            )
