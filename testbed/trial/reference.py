"""The moving reference of a leg and the PD controllers' feedforward onto it.

A leg flies every drone along the straight line from its start to its waypoint (the paths
the move order was planned on, :mod:`testbed.trial.paths`) with a trapezoidal speed profile:
accelerate at the ``[trial]`` reference acceleration, cruise at the reference speed, brake
to rest on the waypoint. Lateral and vertical limits both hold: along a path whose lateral
share is ``|d_xy| / L`` the path speed is at most ``speed_xy * L / |d_xy|`` and at most
``speed_z * L / |d_z|`` (the axes start and arrive together).

The runtime PD law (:mod:`controllers.runtime`) acts on the measured velocity (no kick on a
set-point step), so on a moving reference it lags by ``kd v / kp`` plus whatever command holds
the speed against drag: about 1 m at 1 m/s with the designed gains. A lab's trajectory
follower adds the reference's velocity and acceleration as feedforward; here they enter as
a lead point handed to the same PD law::

    u_ff,xy = kd_xy v_ref + tan^-1((a_ref + c1 v_ref + k_q |v_ref| v_ref / m) / g) / euler_angle_max
    u_ff,z  = kd_z v_ref,z + (v_ref,z + tau_vz a_ref,z) / control_vz_max
    lead    = reference + u_ff / kp            (per axis; kp = 0 gives no lead)

so that ``kp (lead - p) - kd v = kp (reference - p) + kd (v_ref - v) + the drag, tilt and
climb commands of the reference`` (c1 ``drone.linear_drag_per_s``, k_q = 0.5 rho CdA, tau_vz
``drone.vz_tau_s``: the scenario's model of its drones, as tum_ardrone identifies them). The
acceleration term is taken ``drone.tilt_tau_s`` ahead (the attitude loop's lag). At rest
the lead is the reference itself, so settling and scoring are unchanged.

API::

    ref = LegReference.line(start_m, goal_m, t0_s, limits)   # or LegReference.hold(goal_m)
    pos, vel, acc = ref.at(t_s)                              # (n, 3) each, ENU
    ff = Feedforward.from_scenario(scenario)
    lead = ff.lead_point(ref, t_s)                           # (n, 3): what the PD law is given
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from scenarios import Scenario

FloatArray = NDArray[np.float64]

AIR_DENSITY_KG_M3 = 1.2


@dataclass(frozen=True)
class Limits:
    """The reference's path limits: speeds (m/s) and accelerations (m/s^2), lateral and vertical."""

    speed_xy_m_s: float
    speed_z_m_s: float
    accel_xy_m_s2: float
    accel_z_m_s2: float

    @classmethod
    def from_scenario(cls, s: Scenario) -> Limits:
        """The reference limits of the scenario's ``[trial]`` section."""
        tr = s.trial
        return cls(
            tr.reference_speed_xy_m_s,
            tr.reference_speed_z_m_s,
            tr.reference_accel_xy_m_s2,
            tr.reference_accel_z_m_s2,
        )


def _path_limit(share_xy: FloatArray, share_z: FloatArray, xy: float, z: float) -> FloatArray:
    """(n,) the largest path rate with ``rate * share_xy <= xy`` and ``rate * share_z <= z``."""
    with np.errstate(divide="ignore"):
        return np.minimum(
            np.where(share_xy > 0, xy / np.maximum(share_xy, 1e-300), np.inf),
            np.where(share_z > 0, z / np.maximum(share_z, 1e-300), np.inf),
        )


@dataclass(frozen=True)
class LegReference:
    """The moving references of one leg: a trapezoidal speed profile per drone.

    Drone i moves from ``start_m[i]`` along ``direction[i]`` (unit, (n, 3)) over
    ``length_m[i]`` with a trapezoidal speed profile: acceleration ``accel[i]`` (m/s^2) for
    ``t_acc_s[i]``, cruise at ``peak_m_s[i]``, the same braking, at rest on ``goal_m[i]`` from
    ``t0_s + duration_i[i]``. Build with :meth:`line` or :meth:`hold`.
    """

    start_m: FloatArray
    goal_m: FloatArray
    direction: FloatArray
    length_m: FloatArray
    accel: FloatArray
    peak_m_s: FloatArray
    t_acc_s: FloatArray
    duration_i: FloatArray
    t0_s: float
    end_s: float  # every drone at rest on its goal from here on

    @classmethod
    def hold(cls, goal_m: FloatArray) -> LegReference:
        """Stay at ``goal_m`` (n, 3)."""
        g = np.asarray(goal_m, dtype=float)
        z = np.zeros(len(g))
        return cls(g, g, np.zeros_like(g), z, z, z, z, z, 0.0, -math.inf)

    @classmethod
    def line(
        cls, start_m: FloatArray, goal_m: FloatArray, t0_s: float, limits: Limits
    ) -> LegReference:
        """Straight lines ``start_m`` -> ``goal_m`` (n, 3) from ``t0_s`` within ``limits``."""
        start = np.asarray(start_m, dtype=float)
        goal = np.asarray(goal_m, dtype=float)
        delta = goal - start
        length = np.linalg.norm(delta, axis=1)
        moving = length > 1e-12
        safe = np.where(moving, length, 1.0)
        direction = np.where(moving[:, None], delta / safe[:, None], 0.0)
        share_xy = np.linalg.norm(direction[:, :2], axis=1)
        share_z = np.abs(direction[:, 2])
        v = _path_limit(share_xy, share_z, limits.speed_xy_m_s, limits.speed_z_m_s)
        a = _path_limit(share_xy, share_z, limits.accel_xy_m_s2, limits.accel_z_m_s2)
        v = np.where(moving, v, 0.0)
        a = np.where(moving, a, 0.0)
        # Triangular when the path is too short to reach the cruise speed.
        peak = np.where(moving, np.minimum(v, np.sqrt(length * np.where(moving, a, 0.0))), 0.0)
        t_acc = np.divide(peak, a, out=np.zeros_like(peak), where=moving)
        cruise = np.divide(
            length - peak * t_acc, peak, out=np.zeros_like(peak), where=moving & (peak > 0)
        )
        duration = np.where(moving, 2.0 * t_acc + np.maximum(cruise, 0.0), 0.0)
        end = t0_s + float(duration.max()) if moving.any() else -math.inf
        return cls(start, goal, direction, length, a, peak, t_acc, duration, t0_s, end)

    @property
    def duration_s(self) -> float:
        """The longest of the drones' durations, seconds."""
        return max(self.end_s - self.t0_s, 0.0)

    def _path(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(n,) each: distance along the path, path speed and path acceleration at ``t_s``."""
        tau = np.clip(t_s - self.t0_s, 0.0, self.duration_i)
        a, ta, vp, T = self.accel, self.t_acc_s, self.peak_m_s, self.duration_i
        rising = tau < ta
        braking = tau > T - ta
        left = T - tau
        s = np.where(
            rising,
            0.5 * a * tau**2,
            np.where(braking, self.length_m - 0.5 * a * left**2, 0.5 * a * ta**2 + vp * (tau - ta)),
        )
        v = np.where(rising, a * tau, np.where(braking, a * left, vp))
        acc = np.where(rising, a, np.where(braking, -a, 0.0))
        done = (t_s - self.t0_s) >= T
        return np.where(done, self.length_m, s), np.where(done, 0.0, v), np.where(done, 0.0, acc)

    def at(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(position, velocity, acceleration) (n, 3) each, ENU, at ``t_s``.

        At rest on the goals once every drone is there.
        """
        if t_s >= self.end_s:
            zero = np.zeros_like(self.goal_m)
            return self.goal_m, zero, zero
        s, v, a = self._path(t_s)
        d = self.direction
        return self.start_m + s[:, None] * d, v[:, None] * d, a[:, None] * d

    def position(self, t_s: float) -> FloatArray:
        """(n, 3) m: the reference position at ``t_s``."""
        return self.at(t_s)[0]


@dataclass(frozen=True)
class Feedforward:
    """The feedforward of the module doc for one scenario's gains and drone model."""

    kp: FloatArray  # (3,) kp_xy, kp_xy, kp_z
    kd: FloatArray  # (3,)
    linear_drag_per_s: float
    quadratic_per_kg_m: float  # 0.5 rho CdA / mass, 1/m
    gravity_m_s2: float
    tilt_max_rad: float
    vz_max_m_s: float
    vz_tau_s: float
    preview_s: float

    @classmethod
    def from_scenario(cls, s: Scenario) -> Feedforward:
        """The feedforward of the scenario's gains, drag and gravity."""
        c, d = s.controller, s.drone
        return cls(
            kp=np.array([c.kp_xy, c.kp_xy, c.kp_z]),
            kd=np.array([c.kd_xy, c.kd_xy, c.kd_z]),
            linear_drag_per_s=d.linear_drag_per_s,
            quadratic_per_kg_m=0.5 * AIR_DENSITY_KG_M3 * d.drag_area_m2 / d.mass_kg,
            gravity_m_s2=s.physics.gravity_m_s2,
            tilt_max_rad=math.radians(d.euler_angle_max_deg),
            vz_max_m_s=d.control_vz_max_m_s,
            vz_tau_s=d.vz_tau_s,
            preview_s=d.tilt_tau_s,
        )

    def command(self, vel: FloatArray, acc: FloatArray) -> FloatArray:
        """(n, 3) feedforward commands for a moving reference.

        (n, 3) the feedforward commands (fractions, before the PD law's clip) for a
        reference moving at ``vel`` with ``acc`` (n, 3), world frame.
        """
        speed = np.linalg.norm(vel[:, :2], axis=1, keepdims=True)
        push = (
            acc[:, :2]
            + self.linear_drag_per_s * vel[:, :2]
            + self.quadratic_per_kg_m * speed * vel[:, :2]
        )
        out = np.empty_like(vel)
        out[:, :2] = np.arctan(push / self.gravity_m_s2) / self.tilt_max_rad
        out[:, 2] = (vel[:, 2] + self.vz_tau_s * acc[:, 2]) / self.vz_max_m_s
        return out + self.kd[None, :] * vel

    def lead_point(self, ref: LegReference, t_s: float) -> FloatArray:
        """(n, 3) m: the point handed to the PD law at ``t_s``.

        (n, 3) m: the point handed to the PD law at ``t_s`` (the reference plus the
        feedforward over kp); the reference itself when it is at rest.
        """
        pos, vel, _ = ref.at(t_s)
        if t_s >= ref.end_s:
            return pos
        _, _, acc_ahead = ref.at(t_s + self.preview_s)
        ff = self.command(vel, acc_ahead)
        lead = np.divide(ff, self.kp[None, :], out=np.zeros_like(ff), where=self.kp[None, :] > 0)
        return pos + lead
