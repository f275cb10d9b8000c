"""The runtime PD position controller: estimates and waypoints to AR.Drone commands, all drones at once.

Per drone and control tick (the discrete loop :mod:`controllers.loop` designs for)::

    e      = waypoint - position                     (world ENU, m)
    vf     = a vf + (1 - a) velocity                 (derivative filter on the measurement)
    u_xy   = R(-yaw) (kp_xy e_xy - kd_xy vf_xy + ki_xy I_xy)     (body frame: forward, left)
    u_z    = kp_z e_z - kd_z vf_z + ki_z I_z
    u_yaw  = kp_yaw wrap(yaw_ref - yaw) - kd_yaw rf + ...
    cmd    = clip([u_left, u_forward, u_z, u_yaw], -1, 1)

``cmd`` columns follow the drone's command order used by ``testbed.drone.LabWorld``
``send_command`` and the bag messages: ardrone_autonomy ``cmd_vel`` as ``(linear.y,
linear.x, linear.z, angular.z)`` = (roll: +1 flies left, pitch: +1 flies forward, +1 climbs,
+1 turns counter-clockwise), each a fraction of the firmware's ``euler_angle_max``,
``control_vz_max`` and ``control_yaw``; :func:`to_cmd_vel` reorders to (x, y, z, yaw). The derivative acts
on the measured velocity, not on the error, so a waypoint step does not kick the command
(tum_ardrone ``cfg/AutopilotParams.cfg`` does the same).

The integral (world frame, so a steady wind stays put when the drone turns) has two
anti-windup guards: it stops integrating on an axis whose command is saturated in the
direction the error would push it, and ``|ki I|`` is clamped to ``integral_limit``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.kernels import pd_tick
from scenarios import Scenario
from scenarios.conventions import wrap_angle

Array = NDArray[np.float64]
COMMAND_LIMIT = 1.0
# Command columns (the drone's order: ardrone_autonomy linear.y, linear.x, linear.z, angular.z).
COL_LEFT, COL_FORWARD, COL_CLIMB, COL_YAW = 0, 1, 2, 3


@dataclass(frozen=True)
class PDGains:
    """Gains of the four command channels (x and y share the lateral gains).

    Units: ``kp`` command fraction per m (xy, z) or per rad (yaw); ``kd`` per m/s or rad/s;
    ``ki`` per m s or rad s. ``filter_tau_s`` is the derivative filter's time constant (0 =
    none); ``integral_limit`` the largest |integral command| per channel. ``anti_windup``
    False drops both guards (a plain integrator, for comparison).
    """

    kp_xy: float
    kd_xy: float
    kp_z: float
    kd_z: float
    kp_yaw: float
    kd_yaw: float
    ki_xy: float = 0.0
    ki_z: float = 0.0
    filter_tau_s: float = 0.0
    integral_limit: float = 0.3
    anti_windup: bool = True

    @classmethod
    def from_scenario(cls, s: Scenario) -> PDGains:
        """The gains of the scenario's ``[controller]`` section."""
        c = s.controller
        return cls(
            kp_xy=c.kp_xy,
            kd_xy=c.kd_xy,
            kp_z=c.kp_z,
            kd_z=c.kd_z,
            kp_yaw=c.kp_yaw,
            kd_yaw=c.kd_yaw,
            ki_xy=c.ki_xy,
            ki_z=c.ki_z,
            filter_tau_s=c.derivative_filter_tau_s,
            integral_limit=c.integral_limit,
        )


def to_cmd_vel(cmd: Array) -> Array:
    """Commands (n, 4) in the drone's order to ``cmd_vel`` order (linear.x, linear.y, linear.z, angular.z)."""
    return cmd[:, [COL_FORWARD, COL_LEFT, COL_CLIMB, COL_YAW]]


def world_to_body(vec_xy: Array, yaw: Array) -> Array:
    """Rotate world (east, north) vectors (n, 2) into the body (forward, left) frame by yaw (n,)."""
    return _rotate(vec_xy, np.cos(yaw), np.sin(yaw))


def _rotate(vec_xy: Array, c: Array, s: Array) -> Array:
    """:func:`world_to_body` with cos and sin of the yaw given (n,)."""
    return np.stack(
        [c * vec_xy[:, 0] + s * vec_xy[:, 1], -s * vec_xy[:, 0] + c * vec_xy[:, 1]], axis=1
    )


class PositionController:
    """Discrete PD(+I) position control of ``n`` AR.Drones, vectorised over drones.

    Call :meth:`command` once per control tick (``rate_hz``); between resets it keeps the
    derivative filter state and the integrals, one row per drone. ``gains`` is one
    :class:`PDGains` for every drone, or a sequence of ``n_drones`` (a gain sweep flies
    several candidates in one world); they must share ``filter_tau_s`` and ``anti_windup``.
    """

    def __init__(self, gains: PDGains | Sequence[PDGains], n_drones: int, rate_hz: float) -> None:
        if n_drones < 1 or rate_hz <= 0:
            raise ValueError(f"expected n_drones >= 1 and rate_hz > 0, got {n_drones}, {rate_hz}")
        rows = (gains,) * n_drones if isinstance(gains, PDGains) else tuple(gains)
        if len(rows) != n_drones:
            raise ValueError(f"expected {n_drones} PDGains, got {len(rows)}")
        if len({(g.filter_tau_s, g.anti_windup) for g in rows}) != 1:
            raise ValueError("expected one filter_tau_s and anti_windup for every drone")
        self.gains = rows[0]
        self.gains_per_drone = rows
        self.n = n_drones
        self.dt = 1.0 / rate_hz
        self._kp = np.array([[g.kp_xy, g.kp_xy, g.kp_z, g.kp_yaw] for g in rows])
        self._kd = np.array([[g.kd_xy, g.kd_xy, g.kd_z, g.kd_yaw] for g in rows])
        self._ki = np.array([[g.ki_xy, g.ki_xy, g.ki_z, 0.0] for g in rows])
        self._ilimit = np.array([[g.integral_limit] for g in rows])
        # Constants of the integral, once (command runs at every control tick).
        self._any_ki = bool(self._ki.any())
        self._int_limit = np.where(self._ki > 0, self._ilimit / np.maximum(self._ki, 1e-300), 0.0)
        self.reset()

    @classmethod
    def from_scenario(cls, s: Scenario, n_drones: int | None = None) -> PositionController:
        """The controller with the scenario's ``[controller]`` gains and rate; one row per UAV."""
        n = len(s.uavs) if n_drones is None else n_drones
        return cls(PDGains.from_scenario(s), n, s.controller.rate_hz)

    def reset(self, which: NDArray[np.bool_] | None = None) -> None:
        """Forget filter state and integrals of every drone, or of the drones in ``which`` (n,)."""
        if which is None:
            self._rate_f = np.zeros((self.n, 4))
            self._integral = np.zeros((self.n, 4))
            self._primed = np.zeros(self.n, dtype=bool)
            self._t_last: float | None = None
            return
        which = np.asarray(which, dtype=bool)
        self._rate_f[which] = 0.0
        self._integral[which] = 0.0
        self._primed[which] = False

    @property
    def integral(self) -> Array:
        """The integrated errors (n, 4): world x, y, z in m s, yaw unused. A copy."""
        return self._integral.copy()

    def command(
        self,
        t: float,
        position: Array,
        velocity: Array | None,
        yaw: Array,
        yaw_rate: Array | None,
        waypoint: Array,
        yaw_ref: Array | None = None,
    ) -> Array:
        """The commands (n, 4) in [-1, 1]: [left/roll, forward/pitch, climb, yaw rate].

        Ready for ``LabWorld.send_command``; see the module doc for signs.

        Args:
            t: time of the estimate (s); its spacing sets the integral's step.
            position: estimated positions (n, 3), world ENU, m.
            velocity: estimated velocities (n, 3), m/s; None to difference the positions.
            yaw: estimated yaw (n,), rad about +z.
            yaw_rate: estimated yaw rate (n,), rad/s; None to difference the yaw.
            waypoint: set-points (n, 3), world ENU, m.
            yaw_ref: yaw set-points (n,), rad; None holds yaw at 0.
        """
        position = self._rows(position, 3, "position")
        waypoint = self._rows(waypoint, 3, "waypoint")
        yaw = self._rows(yaw, None, "yaw")
        ref = np.zeros(self.n) if yaw_ref is None else self._rows(yaw_ref, None, "yaw_ref")
        dt = self.dt if self._t_last is None else max(t - self._t_last, 0.0) or self.dt
        vel = None if velocity is None else self._rows(velocity, 3, "velocity")
        rate = None if yaw_rate is None else self._rows(yaw_rate, None, "yaw_rate")
        if vel is None or rate is None:
            prev = getattr(self, "_prev_pose", None)
            pose = np.column_stack([position, yaw])
            diff = np.zeros_like(pose) if prev is None else (pose - prev) / dt
            diff[:, 3] = wrap_angle(diff[:, 3] * dt) / dt
            diff[~self._primed] = 0.0
            self._prev_pose = pose
            vel = diff[:, :3] if vel is None else vel
            rate = diff[:, 3] if rate is None else rate
        a = math.exp(-dt / self.gains.filter_tau_s) if self.gains.filter_tau_s > 0 else 0.0
        cmd = np.empty((self.n, 4))
        # The equations of the module doc, in one compiled call (a drone's first tick starts
        # its filter at the measured rate rather than at zero).
        pd_tick(
            position,
            vel,
            yaw,
            rate,
            waypoint,
            ref,
            dt,
            a,
            self._kp,
            self._kd,
            self._ki,
            self._int_limit,
            self._rate_f,
            self._integral,
            self._primed,
            self._any_ki,
            self.gains.anti_windup,
            COMMAND_LIMIT,
            cmd,
        )
        self._t_last = t
        return cmd

    def _rows(self, a: Array, cols: int | None, name: str) -> Array:
        # Contiguous always: the compiled tick has one specialisation per array layout, and a
        # layout first seen in flight would compile there (seconds, with a cold cache).
        arr = np.ascontiguousarray(a, dtype=float)
        shape = (self.n,) if cols is None else (self.n, cols)
        if arr.shape != shape:
            raise ValueError(
                f"PositionController.command: {name}: expected shape {shape}, got {arr.shape}"
            )
        return arr
