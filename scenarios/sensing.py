"""Motion capture ([mocap]) and the Kalman filters ([filter])."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from scenarios.base import Section


class Mocap(Section):
    """The emulated motion-capture stream. All effects off gives the true pose at frame times.

    Defaults: 0.5 mm noise (Vicon dynamic error < 2 mm, mdpi 17/7/1591), 10 ms latency
    (Qualisys 6 to 7 ms at 200 Hz). 120 Hz rather than vrpn_client_ros's 100 Hz because the
    rate must divide the physics rate (240 Hz).

    Loss has two causes, independent of each other and per body: random loss (each frame
    dropped with probability ``loss_rate``) and occlusions, a two-state (Gilbert) model whose
    long-run fraction of occluded frames is ``occlusion_rate`` and whose mean burst length is
    ``burst_mean_frames``. ``enabled = false`` gives an ideal stream (true pose, no latency,
    no loss) through the same interface.
    """

    enabled: bool = True
    rate_hz: int = Field(120, ge=1, le=500)
    position_noise_m: float = Field(0.0005, ge=0)
    orientation_noise_rad: float = Field(0.002, ge=0)
    latency_s: float = Field(0.010, ge=0, le=1.0)
    jitter_s: float = Field(0.001, ge=0, le=0.1)
    loss_rate: float = Field(0.0, ge=0, le=1)
    occlusion_rate: float = Field(0.0, ge=0, lt=1)
    burst_mean_frames: float = Field(1.0, ge=1)
    outlier_prob: float = Field(0.0, ge=0, le=1)
    outlier_jump_m: float = Field(0.3, ge=0)
    swap_prob: float = Field(0.0, ge=0, le=1)

    @model_validator(mode="after")
    def _burst_feasible(self) -> Mocap:
        # Gilbert model: leave the burst with r = 1/L, enter it with p = rate r / (1 - rate);
        # p <= 1 needs rate <= L / (L + 1).
        top = self.burst_mean_frames / (self.burst_mean_frames + 1.0)
        if self.occlusion_rate > top + 1e-12:
            raise ValueError(
                f"occlusion_rate {self.occlusion_rate} cannot have mean bursts of "
                f"{self.burst_mean_frames} frames; expected occlusion_rate <= {top:.4g} "
                "(burst_mean_frames / (burst_mean_frames + 1)) or longer bursts"
            )
        return self


class Filter(Section):
    """The Kalman filter per body (filterpy), state ENU position, yaw and their rates.

    Process noise is continuous white noise on the highest derivative (acceleration for
    ``cv``, jerk for ``ca``) with spectral density ``std**2 / mocap.rate_hz``: over one nominal
    frame interval T it spreads the velocity of a ``cv`` filter by ``std * T``, as a
    piecewise-constant acceleration of that std would, but stays consistent over irregular
    intervals. Measurement noise left unset takes the emulator's ([mocap]
    ``position_noise_m``, ``orientation_noise_rad``).
    """

    model: Literal["cv", "ca"] = "cv"
    # About half the AR.Drone's largest horizontal acceleration, g tan(12 deg) = 2.1 m/s^2
    # (euler_angle_max, ardronelib config_keys.h): on the lab's 0.5 mm frames it smooths
    # hovering noise to about 0.7 of the raw error without lagging manoeuvres into the gate.
    process_accel_std_m_s2: float = Field(1.0, gt=0)
    process_yaw_accel_std_rad_s2: float = Field(4.0, gt=0)
    process_jerk_std_m_s3: float = Field(20.0, gt=0)
    process_yaw_jerk_std_rad_s3: float = Field(40.0, gt=0)
    measurement_position_std_m: float | None = Field(None, gt=0)
    measurement_yaw_std_rad: float | None = Field(None, gt=0)
    initial_velocity_std_m_s: float = Field(1.0, gt=0)
    initial_yaw_rate_std_rad_s: float = Field(1.0, gt=0)
    initial_accel_std_m_s2: float = Field(2.0, gt=0)
    gate_chi2: float = Field(18.47, gt=0)  # chi-square, 4 dof, 0.999
    reinit_after_s: float = Field(0.5, gt=0)
    # "filterpy": one filterpy KalmanFilter per body does each predict and update (the
    # mission's filters). "compiled": the same filter for all bodies in numba kernels
    # (mocap/filter_kernel.py), one call per batch of frames and one per estimate, equal to
    # filterpy's within 1e-9 with the same gating decisions (tests/mocap/test_filter_compiled.py).
    backend: Literal["filterpy", "compiled"] = "filterpy"
