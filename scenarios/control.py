"""The PD position controller ([controller]) and its design specifications.

Units: position errors in metres, yaw errors in radians, commands as the AR.Drone's
normalised ``cmd_vel`` fraction in [-1, 1] (ardrone_autonomy). A gain is therefore
command fraction per metre (``kp_xy``, ``kp_z``), per m/s (``kd_xy``, ``kd_z``), per
radian (``kp_yaw``) or per rad/s (``kd_yaw``).
"""

from __future__ import annotations

from pydantic import Field

from scenarios.base import Section


class Spec(Section):
    """Design specification for one axis family, checked on a step of size ``step``.

    ``overshoot_pct`` is the target peak overshoot of the step, ``settling_s`` the largest
    2 % settling time, ``phase_margin_deg`` the smallest phase margin of the loop (latency
    included) and ``saturation`` the largest |command| the step may ask for, so that the
    linear design holds. ``step`` is in metres (xy, z) or degrees (yaw).
    """

    overshoot_pct: float = Field(10.0, ge=0, le=100)
    settling_s: float = Field(4.0, gt=0)
    phase_margin_deg: float = Field(45.0, ge=0, lt=90)
    saturation: float = Field(1.0, gt=0, le=1.0)
    step: float = Field(1.0, gt=0)


class Controller(Section):
    """Gains per axis (x and y alike, z, yaw).

    Lateral and vertical defaults: tum_ardrone ``cfg/AutopilotParams.cfg`` (roll/pitch Kp 0.5,
    Kd 0.35; vertical Kp 0.6, Kd 0.1, Ki 0.001). ``kp_yaw`` is tum_ardrone's 0.05 per degree
    expressed per radian (2.86). ``testbed tune --apply`` writes designed gains here.
    """

    rate_hz: int = Field(48, ge=1)
    kp_xy: float = Field(0.5, ge=0)
    kd_xy: float = Field(0.35, ge=0)
    ki_xy: float = Field(0.0, ge=0)
    kp_z: float = Field(0.6, ge=0)
    kd_z: float = Field(0.1, ge=0)
    ki_z: float = Field(0.001, ge=0)
    kp_yaw: float = Field(2.86, ge=0)
    kd_yaw: float = Field(0.0, ge=0)
    derivative_filter_tau_s: float = Field(0.05, ge=0)
    integral_limit: float = Field(0.3, ge=0)
    spec_xy: Spec = Spec()
    spec_z: Spec = Spec(overshoot_pct=5.0, settling_s=6.0, phase_margin_deg=45.0, step=0.5)
    spec_yaw: Spec = Spec(overshoot_pct=0.0, settling_s=2.5, phase_margin_deg=60.0, step=45.0)
