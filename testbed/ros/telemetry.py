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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocap.bags.messages import rotation_matrices
from testbed.drone.state import NAVDATA_STATE, Mode, WorldState

FloatArray = NDArray[np.float64]

FLIGHT_ENDURANCE_S = 12 * 60.0
# The driver converts g to m/s^2 with this factor (imu_msg.linear_acceleration = a * 9.8).
DRIVER_G = 9.8
_STATE_OF_MODE = np.array([NAVDATA_STATE[Mode(m)] for m in range(len(Mode))], dtype=np.int64)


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

    def update(self, state: WorldState, motor_thrust_n: FloatArray) -> Telemetry:
        """The telemetry at ``state.t_s``; drains the battery since the previous call.

        Args:
            state: the world's state.
            motor_thrust_n: (n, 4) each motor's thrust now, N.
        """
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
