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
motor lag is inverted (the command to each motor leads its thrust), within the thrust limits,
collective thrust first. The yaw-rate and vertical-speed loops follow their reference models
within about 1 %. The tilt cannot: the lagged, thrust-limited rotors give a bounded angular
jerk, which shows up as a dead time of 70 to 90 ms plus a first-order lag; the tilt reference's
time constant is therefore taken from a calibration table measured with ``testbed identify``
(:func:`calibrated_reference`), so that the first-order-plus-dead-time fit of the whole closed
loop gives back the scenario's ``tilt_tau_s`` (within 3 % from 0.1 to 0.3 s, measured at
240 Hz; 120 Hz firmware gives the same within 4 %).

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
from testbed.drone.kernels import (
    FIRMWARE_GAINS,
    M_ACTIVE,
    M_FLYING,
    M_HOVERING,
    M_MANEUVER,
    M_TAKING_OFF,
    M_VZ_CONST,
    MODE_COLUMNS,
    accept_commands,
    firmware_step,
)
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

# Inner loops, chosen for the AR.Drone's inertia and thrust margin; the calibration in
# :func:`calibrated_reference` absorbs their residual lag.
TILT_WN_RAD_S = 13.0
TILT_ZETA = 1.0
YAW_RATE_K_PER_S = 60.0
VZ_K_PER_S = 6.0
# Hover (all-zero command): horizontal velocity brake and altitude hold.
HOVER_BRAKE_PER_S = 1.5
HOVER_ALTITUDE_K_PER_S = 0.5  # through the vz reference (1.25 s): damping about 0.6
# Take-off: climb at up to 0.6 m/s, slowing within about 0.4 m of the take-off altitude;
# the firmware's own manoeuvre, so its vertical speed bypasses the command's reference model.
TAKEOFF_SPEED_M_S = 0.6
TAKEOFF_K_PER_S = 1.5
TAKEOFF_MIN_SPEED_M_S = 0.1
TAKEOFF_ALTITUDE_TOL_M = 0.03
LANDED_TOL_M = 0.02

# Tilt calibration, measured with ``testbed identify`` on the default airframe (first-order
# plus dead-time fit of full-command doublets): reference-model tau -> fitted closed-loop tau.
# The jerk the lagged, thrust-limited rotors can give shows up as a dead time of 70 to 90 ms
# (tum_ardrone models 100 ms of control latency) and bends the fitted tau towards ~0.13 s.
TILT_CALIBRATION_REF_S = (0.1, 0.143, 0.2, 0.3)
TILT_CALIBRATION_FIT_S = (0.1267, 0.1537, 0.1865, 0.2642)
MIN_REFERENCE_TAU_S = 0.04


def _interp_linear(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    """Piecewise-linear interpolation, extrapolating with the end segments' slopes."""
    k = int(np.clip(np.searchsorted(xs, x) - 1, 0, len(xs) - 2))
    return ys[k] + (ys[k + 1] - ys[k]) * (x - xs[k]) / (xs[k + 1] - xs[k])


# Mode codes as plain ints for the hot path (IntEnum attribute access is slow).
LANDED, TAKING_OFF, HOVERING, FLYING, LANDING, EMERGENCY = (int(m) for m in Mode)
# Reference-model channels, in the command's column order.
ROLL, PITCH, VZ, YAW_RATE = 0, 1, 2, 3


@dataclass(frozen=True)
class ReferenceModel:
    """First-order reference models per channel (roll, pitch, vz, yaw rate: the command's order).

    Attributes:
        tau_s: (4,) time constants the firmware's reference filters use (calibrated).
        scale: (4,) reference target per unit command: roll -tilt_max (a +1 command tilts
            left, i.e. negative roll), pitch +tilt_max, vz, yaw rate (rad, rad, m/s, rad/s).
    """

    tau_s: NDArray[np.float64]
    scale: NDArray[np.float64]

    @property
    def tilt_max_rad(self) -> float:
        """The largest tilt set-point, rad."""
        return float(self.scale[PITCH])


def calibrated_reference(d: Drone) -> ReferenceModel:
    """Reference time constants that make the closed loop's fitted time constants equal ``d``'s.

    Yaw rate and vertical speed follow their reference models closely (fitted within 1 % of
    the reference on the default airframe), so those are used as given. The tilt reference
    is found from the calibration table; a request faster than the rotors allow is floored
    at ``MIN_REFERENCE_TAU_S`` (then the drone is slower than asked: ``testbed identify`` says).
    """
    tilt = max(
        _interp_linear(d.tilt_tau_s, TILT_CALIBRATION_FIT_S, TILT_CALIBRATION_REF_S),
        MIN_REFERENCE_TAU_S,
    )
    yaw = d.yaw_rate_tau_s
    vz = d.vz_tau_s
    tilt_max = math.radians(d.euler_angle_max_deg)
    return ReferenceModel(
        tau_s=np.array([tilt, tilt, vz, yaw]),
        scale=np.array(
            [-tilt_max, tilt_max, d.control_vz_max_m_s, math.radians(d.control_yaw_deg_s)]
        ),
    )


class FirmwareEmulator:
    """The firmware of ``n`` drones: modes, reference models, inner loops, motor commands.

    Outputs of :meth:`update`: ``motor_command`` (n, 4) N, the thrust each motor is driven
    towards, and ``yaw_torque_n_m`` (n,), the body yaw torque of the yaw-rate loop (see
    :mod:`testbed.drone.airframe` for why yaw is a direct torque).
    """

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
        self.ref_model = calibrated_reference(drone)
        self.landed_z_m = landed_z_m
        self.mode = np.full(n, LANDED, dtype=np.int8)
        self.locked = np.zeros(n, dtype=bool)  # crashed: stays in emergency
        self.command = np.zeros((n, 4))
        self.last_rx_s = np.zeros(n)
        self.ref = np.zeros((n, 4))  # roll, pitch (rad), vz (m/s), yaw rate (rad/s)
        self.hold_z = np.zeros(n)
        self.motor_command = np.zeros((n, 4))
        self.yaw_torque_n_m = np.zeros(n)
        tau = self.ref_model.tau_s
        self._k_ref = 1.0 - np.exp(-dt_s / tau)
        # The reference's mean slope over one tick (exact for the discrete first-order step).
        self._slope = self._k_ref / dt_s
        kp = TILT_WN_RAD_S**2
        kd = 2.0 * TILT_ZETA * TILT_WN_RAD_S
        # acc = rate * ff + k_err * (ref - meas) + k_rate * rate - kd * (p, q): the tilt
        # channels' feed-forward is the reference's second derivative (-rate / tau).
        self._ff = np.array([-1.0 / tau[0] + kd, -1.0 / tau[1] + kd, 1.0, 1.0])
        self._k_err = np.array([kp, kp, VZ_K_PER_S, YAW_RATE_K_PER_S])
        self._kd = kd
        self._yaw_max = drone.yaw_torque_max_n_m
        ixx, iyy, izz = airframe.inertia_kg_m2
        # Rows of the allocation that take (tau_x, tau_y, collective, -) to rotor thrusts
        # with zero net rotor drag torque: the yaw loop uses the direct yaw torque.
        self._alloc = np.zeros((4, 4))
        self._alloc[0] = ixx * airframe.unmix[:, 1]
        self._alloc[1] = iyy * airframe.unmix[:, 2]
        self._alloc[2] = airframe.unmix[:, 0]
        self._izz = izz
        decay = airframe.motor_decay(dt_s)
        self._lead = decay / (1.0 - decay)
        self._alloc_lead = self._alloc * (1.0 + self._lead)
        self._ff_slope = self._ff * self._slope
        self._scale = self.ref_model.scale
        self._hover_n = airframe.hover_thrust_n(gravity_m_s2)
        brake = HOVER_BRAKE_PER_S / gravity_m_s2
        self._hover_map = np.zeros((3, 4))
        self._hover_map[1, ROLL] = brake  # drifting left (+y body): roll right (+roll)
        self._hover_map[0, PITCH] = -brake  # drifting forward: pitch nose up (-pitch)
        self._hover_map[2, VZ] = HOVER_ALTITUDE_K_PER_S
        tilt_max = self.ref_model.tilt_max_rad
        self._hover_limit = np.array(
            [tilt_max, tilt_max, max(self.ref_model.scale[VZ], firmware.landing_speed_m_s), 0.0]
        )
        self._target = np.zeros((n, 4))  # the kernel's scratch: this tick's targets
        # The kernels read the gains record as flat floats (testbed.drone.kernels).
        self._gains = self.kernel_gains().view(np.float64)
        self._refresh_masks()

    def _refresh_masks(self) -> None:
        """Per-mode masks and constants, recomputed only when a mode changes."""
        mode = self.mode
        s = self.section
        self._active = ((mode != LANDED) & (mode != EMERGENCY)).astype(float)[:, None]
        self._active_1d = np.ascontiguousarray(self._active[:, 0])
        self._flying = mode == FLYING
        self._not_flying = ~self._flying
        self._airborne = (mode == HOVERING) | self._flying
        self._all_flying = bool(self._flying.all())
        self._any_flying = bool(self._flying.any())
        self._any_airborne = bool(self._airborne.any())
        self._any_takeoff = bool((mode == TAKING_OFF).any())
        self._any_landing = bool((mode == LANDING).any())
        self._all_airborne = bool(self._airborne.all())
        self._hovering_f = (mode == HOVERING).astype(float)
        self._cmd_target = self.command * self.ref_model.scale * self._active
        self._update_deadline()
        self._taking_off = mode == TAKING_OFF
        self._maneuver = self._taking_off | (mode == LANDING)
        self._vz_const = np.where(mode == LANDING, -s.landing_speed_m_s, 0.0)
        modes = np.zeros((self.n, MODE_COLUMNS))
        modes[:, M_FLYING] = self._flying
        modes[:, M_HOVERING] = self._hovering_f
        modes[:, M_VZ_CONST] = self._vz_const
        modes[:, M_TAKING_OFF] = self._taking_off
        modes[:, M_MANEUVER] = self._maneuver
        modes[:, M_ACTIVE] = self._active_1d
        self._modes = modes
        self._dirty = False

    def _update_deadline(self) -> None:
        """The earliest time the watchdog can fire (a plain float: no array work per tick)."""
        if self._airborne.any():
            self._watchdog_at = (
                float(self.last_rx_s[self._airborne].min()) + self.section.watchdog_s
            )
        else:
            self._watchdog_at = math.inf

    # -- commands and requests -------------------------------------------------------------
    def start_airborne(self, mask: BoolArray, z_m: FloatArray, t_s: float) -> None:
        """Put the drones in ``mask`` in hover at altitude ``z_m`` (n,), motors at hover thrust."""
        self.mode[mask] = HOVERING
        self.hold_z[mask] = z_m[mask]
        self.last_rx_s[mask] = t_s
        self.motor_command[mask] = self._hover_n
        self._dirty = True

    def receive(self, delivery: Delivery, t_s: float) -> None:
        """Apply what the link delivered: AT*REF requests first, then fresh commands."""
        if self._dirty:
            self._refresh_masks()
        if self._all_airborne and delivery.all_fresh and not delivery.any_request:
            self._receive_all_airborne(delivery.command, t_s)
            return
        req = delivery.request
        mode = self.mode
        fresh = delivery.fresh
        before = mode.copy()
        if req.any():
            airborne = (mode == TAKING_OFF) | (mode == HOVERING) | (mode == FLYING)
            takeoff = (req == REQUEST_TAKEOFF) & (mode == LANDED)
            mode[takeoff] = TAKING_OFF
            mode[(req == REQUEST_LAND) & airborne] = LANDING
            mode[req == REQUEST_EMERGENCY] = EMERGENCY
            mode[(req == REQUEST_RESET) & (before == EMERGENCY) & ~self.locked] = LANDED
            self.last_rx_s[takeoff] = t_s
            self.ref[takeoff] = 0.0
        if fresh.any():
            self.command[fresh] = np.minimum(np.maximum(delivery.command[fresh], -1.0), 1.0)
            self.last_rx_s[fresh] = t_s
            self._cmd_target = self.command * self.ref_model.scale * self._active
            flying = fresh & ((mode == HOVERING) | (mode == FLYING))
            zero = ~self.command.any(axis=1)
            mode[flying & zero] = HOVERING
            mode[flying & ~zero] = FLYING
        if not np.array_equal(before, mode):
            self._dirty = True
        self._update_deadline()

    def _receive_all_airborne(self, command: FloatArray, t_s: float) -> None:
        """Fast path of :meth:`receive`: every drone airborne, every one got a command."""
        self.last_rx_s[:] = t_s
        self._watchdog_at = t_s + self.section.watchdog_s
        # Every drone airborne: its motors run, so the target is the command times the scale.
        flying = self._flying
        if accept_commands(command, self._scale, self.command, self._cmd_target, flying):
            self.mode[:] = np.where(flying, FLYING, HOVERING)
            self._dirty = True

    def lock_emergency(self, mask: BoolArray) -> None:
        """A crashed drone: motors off for good (reset does not bring it back)."""
        self.locked |= mask
        self.mode[mask] = EMERGENCY
        self._dirty = True

    # -- one firmware tick -----------------------------------------------------------------
    def kernel_gains(self) -> NDArray[np.void]:
        """The constants of :func:`testbed.drone.kernels.firmware_inner_loops`.

        Returns:
            A (1,) structured array of dtype :data:`testbed.drone.kernels.FIRMWARE_GAINS`.
        """
        gains = np.zeros(1, dtype=FIRMWARE_GAINS)
        k = gains[0]
        k["ff_slope"] = self._ff_slope
        k["k_err"] = self._k_err
        k["k_ref"] = self._k_ref
        k["kd"] = self._kd
        k["gravity_m_s2"] = self.g
        k["mass_kg"] = self.airframe.mass_kg
        k["lead"] = self._lead
        k["max_thrust_n"] = self.airframe.max_thrust_n
        k["yaw_torque_max_n_m"] = self._yaw_max
        k["izz_kg_m2"] = self._izz
        k["hover_map"] = self._hover_map
        k["hover_limit"] = self._hover_limit
        k["takeoff_altitude_m"] = self.section.takeoff_altitude_m
        k["takeoff_k_per_s"] = TAKEOFF_K_PER_S
        k["takeoff_min_speed_m_s"] = TAKEOFF_MIN_SPEED_M_S
        k["takeoff_max_speed_m_s"] = TAKEOFF_SPEED_M_S
        k["altitude_max_m"] = self.section.altitude_max_m
        k["altitude_min_m"] = self.section.altitude_min_m
        return gains

    def update(
        self,
        t_s: float,
        rows: FloatArray,
        rot: FloatArray,
        derived: FloatArray,
        motor_thrust_n: FloatArray,
    ) -> FloatArray:
        """Advance the firmware by one of its ticks; returns the motor commands (n, 4) in N.

        Args:
            t_s: simulation time, seconds.
            rows: (n, 13) true state rows ``[position, quaternion xyzw, velocity, angular
                velocity]`` (world frame), as :class:`testbed.drone.world.LabWorld` reads them.
            rot: (n, 3, 3) out: the body-to-world rotations of those rows.
            derived: (n, 6) out: their ZYX Euler angles and body rates (rad, rad/s).
            motor_thrust_n: (n, 4) current rotor thrusts, N.
        """
        if t_s > self._watchdog_at or self._any_takeoff or self._any_landing:
            self._transitions(t_s, rows[:, 2])
        if self._dirty:
            self._refresh_masks()
        # Rotations, Euler angles and body rates; the targets (commands, hover, take-off,
        # landing, altitude limits); the reference models (exact first-order step; its mean
        # slope over the tick is the inner loops' feed-forward), inner loops, motor-lag
        # inversion, thrust limits: one compiled call (testbed.drone.kernels.firmware_step).
        firmware_step(
            rows,
            rot,
            derived,
            motor_thrust_n,
            self.hold_z,
            self._cmd_target,
            self._modes,
            self.ref,
            self._gains,
            self._alloc_lead,
            self._target,
            self.motor_command,
            self.yaw_torque_n_m,
        )
        return self.motor_command

    def _transitions(self, t_s: float, z: FloatArray) -> None:
        mode = self.mode
        s = self.section
        if self._any_airborne:
            silent = self._airborne & (t_s - self.last_rx_s > s.watchdog_s)
            if silent.any():
                log.info(
                    "watchdog: no command for %.1f s, landing drones %s",
                    s.watchdog_s,
                    np.flatnonzero(silent).tolist(),
                )
                mode[silent] = LANDING
                self._dirty = True
            else:
                self._update_deadline()
        if self._any_takeoff:
            up = (mode == TAKING_OFF) & (z >= s.takeoff_altitude_m - TAKEOFF_ALTITUDE_TOL_M)
            if up.any():
                mode[up] = HOVERING
                self.hold_z[up] = s.takeoff_altitude_m
                self.last_rx_s[up] = t_s
                self.command[up] = 0.0
                self._dirty = True
        if self._any_landing:
            down = (mode == LANDING) & (z <= self.landed_z_m + LANDED_TOL_M)
            if down.any():
                mode[down] = LANDED
                self._dirty = True
