"""Navdata, IMU and odometry values from the simulated world (no ROS needed)."""

from __future__ import annotations

import numpy as np

from scenarios import load_scenario
from testbed.drone import LabWorld
from testbed.ros.telemetry import FLIGHT_ENDURANCE_S, TelemetryModel


def _model(world, scenario, battery=100.0):
    af = world.airframe
    g = scenario.physics.gravity_m_s2
    return TelemetryModel(
        world.state().position_m,
        af.hull_half_height_m,
        af.hover_thrust_n(g),
        af.max_thrust_n,
        g,
        battery,
    )


def test_landed_then_hovering_drone_reads_as_the_driver_reports_it():
    s = load_scenario("lab_2drone")
    names = [u.name for u in s.uavs]
    with LabWorld.create(s, names) as w:
        model = _model(w, s)
        tel = model.update(w.state(), w.motor_thrust_n)
        assert tel.state.tolist() == [2, 2]  # landed
        assert tel.altd_mm.tolist() == [0, 0]
        assert np.allclose(tel.acceleration_g, [0.0, 0.0, 1.0], atol=1e-6)  # +1 g standing
        assert tel.motors.tolist() == [[0] * 4] * 2
        assert tel.battery_percent.tolist() == [100.0, 100.0]
        w.takeoff(np.array([True, False]))
        for _ in range(int(8.0 * 50)):
            w.run_for(0.02)
            w.send_command(np.zeros((2, 4)))
            tel = model.update(w.state(), w.motor_thrust_n)
        assert tel.state.tolist() == [4, 2]  # hovering, landed
        height = s.firmware.takeoff_altitude_m - w.airframe.hull_half_height_m
        assert abs(tel.altd_mm[0] - 1000 * height) < 100  # mm
        assert np.allclose(tel.odom_position_m[0, :2], 0.0, atol=0.1)
        assert abs(tel.acceleration_g[0, 2] - 1.0) < 0.05  # hovering: the thrust holds 1 g
        assert 100 < tel.motors[0].min() < 255 and tel.motors[1].max() == 0
        # Drained in proportion to the thrust: about 100 % per FLIGHT_ENDURANCE_S at hover.
        used = 100.0 - tel.battery_percent[0]
        assert 0.3 * 100 * 8.0 / FLIGHT_ENDURANCE_S < used < 2.0 * 100 * 8.0 / FLIGHT_ENDURANCE_S
        assert tel.battery_percent[1] == 100.0


def test_body_velocity_and_angles_follow_the_drivers_signs():
    s = load_scenario("lab_2drone")
    with LabWorld.create(s, [s.uavs[0].name], airborne=True) as w:
        model = _model(w, s)
        cmd = np.array([[0.0, 0.6, 0.0, 0.0]])  # pitch forward (linear.x)
        for _ in range(50):
            w.send_command(cmd)
            w.run_for(0.02)
            tel = model.update(w.state(), w.motor_thrust_n)
        assert tel.state[0] == 3  # flying
        assert tel.rot_deg[0, 1] > 2.0  # rotY > 0: nose down
        assert tel.velocity_mm_s[0, 0] > 100.0  # forward in the body frame
        assert abs(tel.velocity_mm_s[0, 1]) < 0.3 * tel.velocity_mm_s[0, 0]
