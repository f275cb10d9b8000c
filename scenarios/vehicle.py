"""The AR.Drone 2.0 sections.

Airframe and firmware ([drone]), physics ([physics]), the lab world ([world]) and the command
link ([link]).

Each default names its source (OpenMAS ``objects/ARdrone.m``, paparazzi's AR.Drone 2 airframe
files, ARDroneLib's ``config_keys.h``, tum_ardrone's identified model).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from scenarios.base import Section

Pos = Annotated[float, Field(gt=0)]


class Drone(Section):
    """Airframe, rotors and the firmware's closed-loop response of one AR.Drone 2.0."""

    # Airframe: OpenMAS objects/ARdrone.m (indoor hull mass), paparazzi simple_ardrone2.xml.
    mass_kg: Pos = 0.436
    # Indoor hull 0.515 m across (OpenMAS); about 0.127 m tall (Parrot's product sheet).
    hull_size_m: Pos = 0.515
    hull_height_m: Pos = 0.127
    arm_length_m: Pos = 0.175
    inertia_kg_m2: tuple[Pos, Pos, Pos] = (0.00678, 0.00678, 0.01356)
    max_thrust_per_motor_n: Pos = 1.557
    yaw_torque_per_thrust_m: Pos = 0.016
    # The yaw-rate loop's direct body torque limit (see testbed/drone/airframe.py: the lagged
    # rotor drag torque cannot give the identified 0.04 s yaw response).
    yaw_torque_max_n_m: Pos = 1.0
    motor_tau_s: Pos = 0.108
    drag_area_m2: float = Field(0.0151, ge=0)
    # tum_ardrone DroneKalmanFilter.cpp, c1 = 0.58 1/s: horizontal velocity drag time constant ~1.7 s.
    linear_drag_per_s: float = Field(0.58, ge=0)
    # Firmware command scaling: ardronelib config_keys.h, indoor defaults.
    euler_angle_max_deg: float = Field(12.0, gt=0, le=30)
    control_vz_max_m_s: float = Field(0.7, gt=0, le=2.0)
    # The firmware's default yaw limit, 100 deg/s, is followed (tum_ardrone fitted c6 = 90 deg/s).
    control_yaw_deg_s: float = Field(100.0, gt=0, le=350)
    # Closed-loop time constants identified by tum_ardrone (c3 = 7, c5 = 25, c7 = 0.8): the
    # emulated firmware makes the drone do these (testbed identify fits them back; the tilt
    # response also shows a dead time of about 85 ms, tum_ardrone's control latency is ~100 ms).
    tilt_tau_s: Pos = 0.143
    yaw_rate_tau_s: Pos = 0.04
    vz_tau_s: Pos = 1.25

    @model_validator(mode="after")
    def _thrust_lifts(self) -> Drone:
        weight = self.mass_kg * 9.81
        lift = 4.0 * self.max_thrust_per_motor_n
        if lift <= weight:
            raise ValueError(
                f"max_thrust_per_motor_n: 4 x {self.max_thrust_per_motor_n} N = {lift:.3f} N does not "
                f"lift mass_kg {self.mass_kg} (weight {weight:.3f} N); expected thrust above weight"
            )
        return self


class Firmware(Section):
    """The emulated onboard firmware: loop rate, watchdog, take-off and landing."""

    # 120 Hz, not the physics' 240: the real AR.Drone 2.0 firmware runs its control loops at
    # 200 Hz (ardronelib), and ``testbed identify`` fits the same first-order responses at
    # 120 Hz as at 240 Hz (lab_2drone: tilt tau 0.138 s against 0.140 s, yaw rate 0.038 s
    # against 0.040 s, vz 1.239 s against 1.240 s; all within 5 % of the targets and of
    # tum_ardrone within 25 %), while every firmware tick costs as much as the rest of a
    # physics tick. 200 Hz does not divide 240 Hz physics; lab_2drone runs 200 Hz on 400 Hz.
    rate_hz: int = Field(120, ge=1)
    watchdog_s: float = Field(2.0, gt=0)
    takeoff_altitude_m: float = Field(0.8, gt=0)
    landing_speed_m_s: float = Field(0.5, gt=0)
    altitude_max_m: float = Field(3.0, gt=0)  # ardronelib altitude_max 3000 mm
    altitude_min_m: float = Field(0.05, ge=0)  # ardronelib altitude_min 50 mm


class Physics(Section):
    """The PyBullet world's fixed step."""

    rate_hz: int = Field(240, ge=50, le=2000)
    gravity_m_s2: float = Field(9.81, gt=0)


class Link(Section):
    """The ground station to drone command link (ARDroneLib sends about every 20 ms)."""

    command_hz: int = Field(48, ge=1)
    latency_s: float = Field(0.0, ge=0, le=1.0)
    loss_prob: float = Field(0.0, ge=0, le=1)


class Box(Section):
    """An axis-aligned box in the world frame (ENU, metres)."""

    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        if not all(lo < hi for lo, hi in zip(self.min_m, self.max_m, strict=True)):
            raise ValueError(
                f"expected min_m < max_m on every axis, got {self.min_m} and {self.max_m}"
            )
        return self


class World(Section):
    """The lab: its capture volume (also the geofence) and the safety limits."""

    # ntnu-arl/cortex_ros_bridge: a Cortex lab's volume x [-2, 2], y [-1.25, 1.25], z [0, 1.75] m.
    capture_volume: Box = Box(min_m=(-2.0, -1.25, 0.0), max_m=(2.0, 1.25, 1.75))
    max_tilt_deg: float = Field(60.0, gt=0, le=180)
    max_landing_speed_m_s: float = Field(1.5, gt=0)
    min_separation_m: float = Field(0.3, ge=0)
