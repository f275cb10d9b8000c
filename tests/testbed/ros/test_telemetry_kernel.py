"""The compiled telemetry (TelemetryModel.update) is its numpy reference, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios import load_scenario
from testbed.drone import LabWorld
from testbed.ros.telemetry import Telemetry, TelemetryModel


def _models(world: LabWorld, g: float, battery: float) -> tuple[TelemetryModel, TelemetryModel]:
    af = world.airframe
    args = (world.state().position_m, af.hull_half_height_m, af.hover_thrust_n(g))
    return (
        TelemetryModel(*args, af.max_thrust_n, g, battery),
        TelemetryModel(*args, af.max_thrust_n, g, battery),
    )


def _assert_same(a: Telemetry, b: Telemetry) -> None:
    for f in dataclasses.fields(Telemetry):
        x, y = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        # Bit for bit (NaN-free here): the packed messages are the same bytes.
        assert x.tobytes() == y.tobytes(), f.name


def test_kernel_matches_the_numpy_reference_through_a_flight() -> None:
    s = load_scenario("lab_2drone")
    names = [u.name for u in s.uavs]
    rng = np.random.default_rng(3)
    with LabWorld.create(s, names) as w:
        fast, ref = _models(w, s.physics.gravity_m_s2, 30.0)
        _assert_same(
            fast.update(w.state(), w.motor_thrust_n),
            ref.update_reference(w.state(), w.motor_thrust_n),
        )
        w.takeoff()
        changed = 0
        for k in range(300):  # 6 s at 50 Hz: take-off, then random commands
            w.run_for(0.02)
            if k > 150:
                w.send_command(rng.uniform(-0.5, 0.5, size=(2, 4)))
            state = w.state()
            a = fast.update(state, w.motor_thrust_n)
            b = ref.update_reference(state, w.motor_thrust_n)
            _assert_same(a, b)
            changed += int(np.any(a.acceleration_g[:, :2] != 0.0))
        assert changed > 100  # the flight exercised the rotations, not only a drone at rest
        assert np.all(a.battery_percent < 30.0) and np.all(a.motors > 0)
        np.testing.assert_array_equal(fast.battery, ref.battery)


def test_kernel_matches_the_reference_on_random_states() -> None:
    s = load_scenario("lab_2drone")
    names = [u.name for u in s.uavs]
    rng = np.random.default_rng(11)
    with LabWorld.create(s, names) as w:
        fast, ref = _models(w, s.physics.gravity_m_s2, 100.0)
        base = w.state()
        for k in range(500):
            q = rng.normal(size=(2, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            state = dataclasses.replace(
                base,
                t_s=0.02 * k,
                position_m=rng.normal(size=(2, 3)) * 2.0,
                quaternion_xyzw=q,
                velocity_m_s=rng.normal(size=(2, 3)) * rng.choice([1e-4, 1.0, 5.0]),
                euler_rad=rng.uniform(-np.pi, np.pi, size=(2, 3)),
                body_rates_rad_s=rng.normal(size=(2, 3)),
                mode=rng.integers(0, 6, size=2).astype(np.int8),
            )
            thrust = rng.uniform(0.0, 1.2, size=(2, 4)) * w.airframe.max_thrust_n
            _assert_same(fast.update(state, thrust), ref.update_reference(state, thrust))
