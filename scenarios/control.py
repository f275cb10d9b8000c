"""The PD position controller ([controller]) and its design specification."""

from __future__ import annotations

from pydantic import Field

from scenarios.base import Section


class Spec(Section):
    """Design specification for one axis family."""

    overshoot_pct: float = Field(10.0, ge=0, le=100)
    settling_s: float = Field(3.0, gt=0)
    phase_margin_deg: float = Field(45.0, ge=0, lt=90)


class Controller(Section):
    """Gains per axis (x and y alike, z, yaw). Defaults: tum_ardrone cfg/AutopilotParams.cfg."""

    rate_hz: int = Field(48, ge=1)
    kp_xy: float = Field(0.5, ge=0)
    kd_xy: float = Field(0.35, ge=0)
    ki_xy: float = Field(0.0, ge=0)
    kp_z: float = Field(0.6, ge=0)
    kd_z: float = Field(0.1, ge=0)
    ki_z: float = Field(0.001, ge=0)
    kp_yaw: float = Field(0.05, ge=0)
    kd_yaw: float = Field(0.0, ge=0)
    derivative_filter_tau_s: float = Field(0.05, ge=0)
    integral_limit: float = Field(0.3, ge=0)
    spec: Spec = Spec()
