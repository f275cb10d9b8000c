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

import functools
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


def _trapezoid(
    length: float, accel: float, peak: float, t_acc: float, duration: float, tau: float
) -> tuple[float, float, float]:
    """Distance, speed and acceleration ``tau`` seconds into one trapezoidal profile.

    At rest at 0 before it starts and at ``length`` after ``duration``.
    """
    if tau < 0.0:
        return 0.0, 0.0, 0.0
    if tau >= duration:
        return length, 0.0, 0.0
    if tau < t_acc:
        return 0.5 * accel * tau * tau, accel * tau, accel
    left = duration - tau
    if left < t_acc:
        return length - 0.5 * accel * left * left, accel * left, -accel
    return 0.5 * accel * t_acc * t_acc + peak * (tau - t_acc), peak, 0.0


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
        """(n,) each: distance along the path, path speed and path acceleration at ``t_s``.

        Drone by drone in floats (a few drones: cheaper than a dozen numpy calls per tick).
        """
        rows = [_trapezoid(L, a, vp, ta, T, t_s - self.t0_s) for L, a, vp, ta, T in self._rows]
        s, v, acc = zip(*rows, strict=True)
        return np.array(s), np.array(v), np.array(acc)

    @functools.cached_property
    def _geometry(
        self,
    ) -> list[
        tuple[
            tuple[float, float, float, float, float],
            tuple[float, float, float],
            tuple[float, float, float],
        ]
    ]:
        """Per drone: its profile row, start and direction as floats (for the hot path)."""
        starts = [tuple(r) for r in self.start_m.tolist()]
        dirs = [tuple(r) for r in self.direction.tolist()]
        return list(zip(self._rows, starts, dirs, strict=True))

    @functools.cached_property
    def _rows(self) -> list[tuple[float, float, float, float, float]]:
        return list(
            zip(
                self.length_m.tolist(),
                self.accel.tolist(),
                self.peak_m_s.tolist(),
                self.t_acc_s.tolist(),
                self.duration_i.tolist(),
                strict=True,
            )
        )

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

        The reference plus the feedforward over kp; the reference itself at rest.
        """
        return self.targets(ref, t_s)[1]

    def targets(self, ref: LegReference, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(reference, lead) (n, 3) each at ``t_s``, in one pass per drone in floats.

        The reference position and the point handed to the PD law (:meth:`lead_point`): the
        control tick's hot path, equal to :meth:`command` on :meth:`LegReference.at` (the
        vectorised reference, pinned by a test).
        """
        if t_s >= ref.end_s:
            return ref.goal_m, ref.goal_m
        kp_xy, kd_xy, kp_z, kd_z = self._gains
        g, c1, kq = self.gravity_m_s2, self.linear_drag_per_s, self.quadratic_per_kg_m
        tilt, vz_max, tau_vz = self.tilt_max_rad, self.vz_max_m_s, self.vz_tau_s
        tau = t_s - ref.t0_s
        pos, lead = [], []
        for (L, a, vp, ta, T), (sx, sy, sz), (dx, dy, dz) in ref._geometry:
            dist, v, _ = _trapezoid(L, a, vp, ta, T, tau)
            acc = _trapezoid(L, a, vp, ta, T, tau + self.preview_s)[2]
            p = (sx + dist * dx, sy + dist * dy, sz + dist * dz)
            pos.append(p)
            vx, vy, vz = v * dx, v * dy, v * dz
            drag = c1 + kq * math.hypot(vx, vy)
            ux = math.atan((acc * dx + drag * vx) / g) / tilt + kd_xy * vx
            uy = math.atan((acc * dy + drag * vy) / g) / tilt + kd_xy * vy
            uz = (vz + tau_vz * acc * dz) / vz_max + kd_z * vz
            lead.append(
                (
                    p[0] + (ux / kp_xy if kp_xy > 0 else 0.0),
                    p[1] + (uy / kp_xy if kp_xy > 0 else 0.0),
                    p[2] + (uz / kp_z if kp_z > 0 else 0.0),
                )
            )
        return np.array(pos), np.array(lead)

    @functools.cached_property
    def _gains(self) -> tuple[float, float, float, float]:
        return float(self.kp[0]), float(self.kd[0]), float(self.kp[2]), float(self.kd[2])
