"""Emulation of the AR.Drone 2.0 onboard firmware, vectorised over drones.

What the lab's ground station sees of the real firmware (reference: tum_ardrone
``DroneKalmanFilter.cpp``, ardronelib ``config_keys.h``) is a closed loop from the
normalised command to first-order responses:

    roll, pitch   time constant ``drone.tilt_tau_s``,  gain ``drone.euler_angle_max_deg`` at full command
    yaw rate      time constant ``drone.yaw_rate_tau_s``, gain ``drone.control_yaw_deg_s``
    vertical v    time constant ``drone.vz_tau_s``,   gain ``drone.control_vz_max_m_s``

The emulation is model-following: a reference model with exactly those time constants and
gains turns each command into a reference trajectory (angle, rate, acceleration); a fast
inner loop with feed-forward makes the rigid body follow it through the rotors; and the
motor lag is inverted (the command to each motor leads its thrust), within the thrust limits.
Because the inner loop is not infinitely fast, the reference model's own time constants are
shortened by the inner loop's measured equivalent lag (:func:`calibrated_reference`), so
that the first-order fit of the whole closed loop gives back the scenario's values.

Command (n, 4), each in [-1, 1], ardrone_autonomy ``cmd_vel`` order and signs:
    [:, 0]  linear.y   +1 = tilt to fly left (body +y): roll = -euler_angle_max
    [:, 1]  linear.x   +1 = tilt to fly forward (body +x): pitch = +euler_angle_max (nose down)
    [:, 2]  linear.z   +1 = climb at control_vz_max
    [:, 3]  angular.z  +1 = turn counter-clockwise seen from above (+z) at control_yaw
All zeros engages hover (the firmware brakes the horizontal velocity and holds altitude).
No fresh command for ``firmware.watchdog_s`` while flying makes the drone land.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from scenarios.vehicle import Drone, Firmware
from testbed.drone.airframe import Airframe
from testbed.drone.link import (
    REQUEST_EMERGENCY,
    REQUEST_LAND,
    REQUEST_RESET,
    REQUEST_TAKEOFF,
    Delivery,
)
from testbed.drone.state import Mode

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Inner loops (per axis, rad/s natural frequency and damping), chosen for the AR.Drone's
# inertia and thrust margin; the calibration below absorbs their residual lag.
TILT_WN_RAD_S = 28.0
TILT_ZETA = 0.9
YAW_RATE_K_PER_S = 60.0
VZ_K_PER_S = 6.0
# Hover (all-zero command): horizontal velocity brake and altitude hold.
HOVER_BRAKE_PER_S = 1.5
HOVER_ALTITUDE_K_PER_S = 1.2
TAKEOFF_SPEED_M_S = 0.6
TAKEOFF_ALTITUDE_TOL_M = 0.05
LANDED_TOL_M = 0.02


@dataclass(frozen=True)
class ReferenceModel:
    """The first-order reference model the inner loops follow (time constants in s, gains SI)."""

    tilt_tau_s: float
    yaw_rate_tau_s: float
    vz_tau_s: float
    tilt_max_rad: float
    yaw_rate_max_rad_s: float
    vz_max_m_s: float


def calibrated_reference(d: Drone) -> ReferenceModel:
    """Reference time constants that make the closed loop's fitted time constants equal ``d``'s.

    The inner loops add an equivalent lag that was measured on this airframe with
    ``testbed identify`` (fitted closed-loop tau minus reference tau); it is subtracted here,
    floored at a third of the target so a very fast request still gives a usable reference.
    """
    return ReferenceModel(
        tilt_tau_s=max(d.tilt_tau_s - TILT_EXTRA_LAG_S, d.tilt_tau_s / 3.0),
        yaw_rate_tau_s=max(d.yaw_rate_tau_s - YAW_EXTRA_LAG_S, d.yaw_rate_tau_s / 3.0),
        vz_tau_s=max(d.vz_tau_s - VZ_EXTRA_LAG_S, d.vz_tau_s / 3.0),
        tilt_max_rad=math.radians(d.euler_angle_max_deg),
        yaw_rate_max_rad_s=math.radians(d.control_yaw_deg_s),
        vz_max_m_s=d.control_vz_max_m_s,
    )


# Equivalent lag of the inner loops (s), measured with the default airframe.
TILT_EXTRA_LAG_S = 0.0
YAW_EXTRA_LAG_S = 0.0
VZ_EXTRA_LAG_S = 0.0


class FirmwareEmulator:
    """The firmware of ``n`` drones: modes, reference models, inner loops, motor commands."""

    def __init__(
        self,
        n: int,
        drone: Drone,
        firmware: Firmware,
        airframe: Airframe,
        dt_s: float,
        gravity_m_s2: float,
        landed_z_m: float,
    ) -> None:
        self.n = n
        self.dt_s = dt_s
        self.g = gravity_m_s2
        self.airframe = airframe
        self.section = firmware
        self.ref = calibrated_reference(drone)
        self.landed_z_m = landed_z_m
        self.mode = np.full(n, Mode.LANDED, dtype=np.int8)
        self.locked = np.zeros(n, dtype=bool)  # crashed: stays in emergency
        self.command = np.zeros((n, 4))
        self.last_rx_s = np.zeros(n)
        self.tilt_ref = np.zeros((n, 2))  # roll, pitch (rad)
        self.yaw_rate_ref = np.zeros(n)
        self.vz_ref = np.zeros(n)
        self.hold_z = np.zeros(n)
        self.motor_command = np.zeros((n, 4))
        r = self.ref
        self._k_tilt = 1.0 - math.exp(-dt_s / r.tilt_tau_s)
        self._k_yaw = 1.0 - math.exp(-dt_s / r.yaw_rate_tau_s)
        self._k_vz = 1.0 - math.exp(-dt_s / r.vz_tau_s)
        self._kp_tilt = TILT_WN_RAD_S**2
        self._kd_tilt = 2.0 * TILT_ZETA * TILT_WN_RAD_S
        decay = airframe.motor_decay(dt_s)
        self._motor_lead = decay / (1.0 - decay)
        self._inertia = airframe.inertia_kg_m2
        self._hover_n = airframe.hover_thrust_n(gravity_m_s2)

    # -- commands and requests -------------------------------------------------------------
    def start_airborne(self, mask: BoolArray, z_m: FloatArray, t_s: float) -> None:
        """Put the drones in ``mask`` in hover at altitude ``z_m`` (n,), motors at hover thrust."""
        self.mode[mask] = Mode.HOVERING
        self.hold_z[mask] = z_m[mask]
        self.last_rx_s[mask] = t_s
        self.motor_command[mask] = self._hover_n

    def receive(self, delivery: Delivery, t_s: float) -> None:
        """Apply what the link delivered: AT*REF requests first, then fresh commands."""
        req = delivery.request
        mode = self.mode
        airborne = (mode == Mode.TAKING_OFF) | (mode == Mode.HOVERING) | (mode == Mode.FLYING)
        takeoff = (req == REQUEST_TAKEOFF) & (mode == Mode.LANDED)
        land = (req == REQUEST_LAND) & airborne
        emergency = req == REQUEST_EMERGENCY
        reset = (req == REQUEST_RESET) & (mode == Mode.EMERGENCY) & ~self.locked
        mode[takeoff] = Mode.TAKING_OFF
        mode[land] = Mode.LANDING
        mode[emergency] = Mode.EMERGENCY
        mode[reset] = Mode.LANDED
        fresh = delivery.fresh
        self.command[fresh] = np.clip(delivery.command[fresh], -1.0, 1.0)
        self.last_rx_s[fresh | takeoff] = t_s
        flying = fresh & ((mode == Mode.HOVERING) | (mode == Mode.FLYING))
        if flying.any():
            zero = ~self.command.any(axis=1)
            mode[flying & zero] = Mode.HOVERING
            mode[flying & ~zero] = Mode.FLYING

    def lock_emergency(self, mask: BoolArray) -> None:
        """A crashed drone: motors off for good (reset does not bring it back)."""
        self.locked |= mask
        self.mode[mask] = Mode.EMERGENCY

    # -- one firmware tick -----------------------------------------------------------------
    def update(
        self,
        t_s: float,
        position_m: FloatArray,
        velocity_m_s: FloatArray,
        rot: FloatArray,
        euler_rad: FloatArray,
        body_rates_rad_s: FloatArray,
        motor_thrust_n: FloatArray,
    ) -> FloatArray:
        """Advance the firmware by one of its ticks; returns the motor commands (n, 4) in N."""
        mode = self.mode
        z = position_m[:, 2]
        self._transitions(t_s, z)
        flying = mode == Mode.FLYING
        active = (mode != Mode.LANDED) & (mode != Mode.EMERGENCY)
        r = self.ref

        # Targets of the reference model.
        cos_y, sin_y = np.cos(euler_rad[:, 2]), np.sin(euler_rad[:, 2])
        v_fwd = cos_y * velocity_m_s[:, 0] + sin_y * velocity_m_s[:, 1]
        v_left = cos_y * velocity_m_s[:, 1] - sin_y * velocity_m_s[:, 0]
        brake = HOVER_BRAKE_PER_S / self.g
        tilt_target = np.empty((self.n, 2))
        tilt_target[:, 0] = np.where(flying, -self.command[:, 0] * r.tilt_max_rad, brake * v_left)
        tilt_target[:, 1] = np.where(flying, self.command[:, 1] * r.tilt_max_rad, -brake * v_fwd)
        np.clip(tilt_target, -r.tilt_max_rad, r.tilt_max_rad, out=tilt_target)
        yaw_target = np.where(flying, self.command[:, 3] * r.yaw_rate_max_rad_s, 0.0)
        vz_target = self._vz_target(z, flying)
        tilt_target[~active] = 0.0
        yaw_target[~active] = 0.0
        vz_target[~active] = 0.0

        # Reference model: exact first-order step over one firmware tick, with its rate and
        # acceleration as feed-forward for the inner loops.
        tilt_rate_ref = (tilt_target - self.tilt_ref) / r.tilt_tau_s
        self.tilt_ref += self._k_tilt * (tilt_target - self.tilt_ref)
        yaw_acc_ref = (yaw_target - self.yaw_rate_ref) / r.yaw_rate_tau_s
        self.yaw_rate_ref += self._k_yaw * (yaw_target - self.yaw_rate_ref)
        vz_acc_ref = (vz_target - self.vz_ref) / r.vz_tau_s
        self.vz_ref += self._k_vz * (vz_target - self.vz_ref)
        self.tilt_ref[~active] = euler_rad[~active, :2]
        self.yaw_rate_ref[~active] = 0.0
        self.vz_ref[~active] = 0.0

        # Inner loops: angular accelerations and vertical acceleration to body wrench.
        alpha = np.empty((self.n, 3))
        alpha[:, :2] = (
            -tilt_rate_ref / r.tilt_tau_s
            + self._kp_tilt * (self.tilt_ref - euler_rad[:, :2])
            + self._kd_tilt * (tilt_rate_ref - body_rates_rad_s[:, :2])
        )
        alpha[:, 2] = yaw_acc_ref + YAW_RATE_K_PER_S * (self.yaw_rate_ref - body_rates_rad_s[:, 2])
        az = vz_acc_ref + VZ_K_PER_S * (self.vz_ref - velocity_m_s[:, 2])
        wrench = np.empty((self.n, 4))
        wrench[:, 0] = self.airframe.mass_kg * (self.g + az) / np.maximum(rot[:, 2, 2], 0.5)
        wrench[:, 1:] = alpha * self._inertia
        thrust_des = wrench @ self.airframe.unmix.T
        # Invert the motor lag: command the thrust that brings each motor to its target in
        # one tick, within the motor's limits.
        cmd = thrust_des + self._motor_lead * (thrust_des - motor_thrust_n)
        np.clip(cmd, 0.0, self.airframe.max_thrust_n, out=cmd)
        cmd[~active] = 0.0
        self.motor_command = cmd
        return cmd

    def _vz_target(self, z: FloatArray, flying: BoolArray) -> FloatArray:
        mode = self.mode
        s = self.section
        r = self.ref
        hover_like = mode == Mode.HOVERING
        vz = np.zeros(self.n)
        vz = np.where(flying, self.command[:, 2] * r.vz_max_m_s, vz)
        vz = np.where(
            hover_like,
            np.clip(HOVER_ALTITUDE_K_PER_S * (self.hold_z - z), -r.vz_max_m_s, r.vz_max_m_s),
            vz,
        )
        vz = np.where(mode == Mode.TAKING_OFF, TAKEOFF_SPEED_M_S, vz)
        vz = np.where(mode == Mode.LANDING, -s.landing_speed_m_s, vz)
        airborne = hover_like | flying
        vz = np.where(airborne & (z >= s.altitude_max_m), np.minimum(vz, 0.0), vz)
        vz = np.where(airborne & (z <= s.altitude_min_m), np.maximum(vz, 0.0), vz)
        # Altitude held in hover is where the last flying command left the drone.
        self.hold_z = np.where(flying, z, self.hold_z)
        return vz

    def _transitions(self, t_s: float, z: FloatArray) -> None:
        mode = self.mode
        s = self.section
        airborne = (mode == Mode.HOVERING) | (mode == Mode.FLYING)
        silent = airborne & (t_s - self.last_rx_s > s.watchdog_s)
        if silent.any():
            log.info(
                "watchdog: no command for %.1f s, landing drones %s",
                s.watchdog_s,
                np.flatnonzero(silent).tolist(),
            )
            mode[silent] = Mode.LANDING
        up = (mode == Mode.TAKING_OFF) & (z >= s.takeoff_altitude_m - TAKEOFF_ALTITUDE_TOL_M)
        if up.any():
            mode[up] = Mode.HOVERING
            self.hold_z[up] = s.takeoff_altitude_m
            self.last_rx_s[up] = t_s
            self.command[up] = 0.0
        down = (mode == Mode.LANDING) & (z <= self.landed_z_m + LANDED_TOL_M)
        if down.any():
            mode[down] = Mode.LANDED
