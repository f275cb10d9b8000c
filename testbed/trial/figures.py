"""The trial's flight figures from its flight log.

Tracking error in flight and settled, and how hard the drones flew (largest tilt, speed and
climb rate).

Only the mission counts: from the end of the take-off (every drone hovering) to the landing
request. The take-off and landing are the firmware's own manoeuvres, flown without the
position controllers' reference (the landing reference is the floor under each drone, hence
a spike of the take-off altitude's size in the raw error), so they would say nothing of
the tracking.

- ``tracking_rmse_flight_m``: RMS over the mission's control ticks and drones of the true
  distance to the controllers' reference (the moving point of each leg, then its waypoint).
- ``tracking_rmse_settled_m``: RMS of the true distance to the waypoint at each leg's end
  (:meth:`testbed.trial.flight.FlightLoop.tracking_rmse_m`, given here).
- ``max_speed_m_s``, ``max_climb_m_s``: the largest true speed and vertical speed (up or
  down) over the mission, from the true positions differenced between control ticks.
- ``max_tilt_deg``: the largest true tilt (angle of the body's z axis from the vertical) at
  the control ticks of the mission; NaN without a true attitude (a real lab's plant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MissionSpan:
    """Simulation times (s) of the mission.

    From the end of the take-off to the landing request (``end_s`` = inf while the mission
    runs).
    """

    start_s: float = math.inf
    end_s: float = math.inf

    def mask(self, t_s: FloatArray) -> NDArray[np.bool_]:
        """(k,) bool: the ticks ``t_s`` (k,) inside the mission."""
        return (t_s >= self.start_s) & (t_s < self.end_s)


def tilt_deg(quaternion_xyzw: FloatArray) -> FloatArray:
    """Tilt angle (degrees) from quaternions.

    (..., ) degrees: the angle between the body's z axis and the world's (from (..., 4)
    quaternions x, y, z, w): ``acos(1 - 2 (qx^2 + qy^2))``.
    """
    q = np.asarray(quaternion_xyzw, dtype=float)
    cos_tilt = 1.0 - 2.0 * (q[..., 0] ** 2 + q[..., 1] ** 2) / np.sum(q**2, axis=-1)
    return np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0)))


def _rms(err_m: FloatArray) -> float:
    e = err_m[np.isfinite(err_m)]
    return float(np.sqrt(np.mean(e**2))) if e.size else math.nan


def flight_figures(
    t_s: FloatArray,
    true_m: FloatArray,
    reference_m: FloatArray,
    span: MissionSpan,
    *,
    settled_rmse_m: float,
    tilt: FloatArray | None = None,
) -> dict[str, float]:
    """The figures of the module doc.

    Args:
        t_s: (k,) control tick times, s.
        true_m: (k, n, 3) true positions (NaN where the plant has no truth), ENU m.
        reference_m: (k, n, 3) the controllers' references at those ticks, ENU m.
        span: the mission's times.
        settled_rmse_m: the leg-end RMS (``FlightLoop.tracking_rmse_m``).
        tilt: (k, n) true tilts in degrees, or None.

    Returns:
        ``tracking_rmse_flight_m``, ``tracking_rmse_settled_m``, ``max_tilt_deg``,
        ``max_speed_m_s``, ``max_climb_m_s`` (NaN where nothing was measured).
    """
    t = np.asarray(t_s, dtype=float)
    inside = span.mask(t) if len(t) else np.zeros(0, dtype=bool)
    out = {
        "tracking_rmse_flight_m": math.nan,
        "tracking_rmse_settled_m": settled_rmse_m,
        "max_tilt_deg": math.nan,
        "max_speed_m_s": math.nan,
        "max_climb_m_s": math.nan,
    }
    if not inside.any():
        return out
    true = np.asarray(true_m, dtype=float)[inside]
    ref = np.asarray(reference_m, dtype=float)[inside]
    out["tracking_rmse_flight_m"] = _rms(np.linalg.norm(true - ref, axis=2))
    tm = t[inside]
    if len(tm) > 1:
        vel = np.diff(true, axis=0) / np.diff(tm)[:, None, None]
        speed = np.linalg.norm(vel, axis=2)
        if np.isfinite(speed).any():
            out["max_speed_m_s"] = float(np.nanmax(speed))
            out["max_climb_m_s"] = float(np.nanmax(np.abs(vel[..., 2])))
    if tilt is not None:
        tl = np.asarray(tilt, dtype=float)[inside]
        if np.isfinite(tl).any():
            out["max_tilt_deg"] = float(np.nanmax(tl))
    return out
