"""Motion capture ([mocap]) and the Kalman filters ([filter])."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from scenarios.base import Section


class Mocap(Section):
    """The emulated motion-capture stream. All effects off gives the true pose at frame times.

    Defaults: 0.5 mm noise (Vicon dynamic error < 2 mm, mdpi 17/7/1591), 10 ms latency
    (Qualisys 6 to 7 ms at 200 Hz). 120 Hz rather than vrpn_client_ros's 100 Hz because the
    rate must divide the physics rate (240 Hz).
    """

    enabled: bool = True
    rate_hz: int = Field(120, ge=1, le=500)
    position_noise_m: float = Field(0.0005, ge=0)
    orientation_noise_rad: float = Field(0.002, ge=0)
    latency_s: float = Field(0.010, ge=0, le=1.0)
    jitter_s: float = Field(0.001, ge=0, le=0.1)
    loss_rate: float = Field(0.0, ge=0, le=1)
    burst_mean_frames: float = Field(1.0, ge=1)
    outlier_prob: float = Field(0.0, ge=0, le=1)
    outlier_jump_m: float = Field(0.3, ge=0)
    swap_prob: float = Field(0.0, ge=0, le=1)


class Filter(Section):
    """The Kalman filter per body (filterpy)."""

    model: Literal["cv", "ca"] = "cv"
    process_accel_std_m_s2: float = Field(2.0, gt=0)
    process_yaw_accel_std_rad_s2: float = Field(4.0, gt=0)
    measurement_position_std_m: float | None = Field(None, gt=0)
    measurement_yaw_std_rad: float | None = Field(None, gt=0)
    gate_chi2: float = Field(18.47, gt=0)  # chi-square, 4 dof, 0.999
    reinit_after_s: float = Field(0.5, gt=0)
