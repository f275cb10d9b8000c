"""The leg reference (trapezoidal speed profile) and the PD feedforward onto it."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios import load_scenario
from testbed.trial.reference import Feedforward, LegReference, Limits

LIMITS = Limits(speed_xy_m_s=1.0, speed_z_m_s=0.5, accel_xy_m_s2=1.5, accel_z_m_s2=0.5)


def _sample(ref: LegReference, dt: float = 1e-3) -> tuple[np.ndarray, ...]:
    t = np.arange(ref.t0_s - 0.2, ref.end_s + 0.2, dt)
    pos, vel, acc = (np.stack(x) for x in zip(*(ref.at(float(ti)) for ti in t), strict=True))
    return t, pos, vel, acc


def test_profile_keeps_the_limits_and_ends_at_rest_on_the_goal() -> None:
    start = np.array([[0.0, 0.0, 1.2], [1.0, 1.0, 1.8], [0.0, 0.0, 0.6], [2.0, 0.0, 1.0]])
    goal = np.array([[2.1, 0.0, 1.2], [1.0, 1.5, 1.8], [0.0, 0.0, 1.8], [2.0, 0.0, 1.0]])
    ref = LegReference.line(start, goal, 3.0, LIMITS)
    t, pos, vel, acc = _sample(ref)
    np.testing.assert_allclose(pos[0], start, atol=1e-12)
    np.testing.assert_allclose(pos[-1], goal, atol=1e-12)
    np.testing.assert_allclose(vel[-1], 0.0, atol=1e-12)
    tol = 1e-9
    assert (np.linalg.norm(vel[:, :, :2], axis=2) <= LIMITS.speed_xy_m_s + tol).all()
    assert (np.abs(vel[:, :, 2]) <= LIMITS.speed_z_m_s + tol).all()
    assert (np.linalg.norm(acc[:, :, :2], axis=2) <= LIMITS.accel_xy_m_s2 + tol).all()
    assert (np.abs(acc[:, :, 2]) <= LIMITS.accel_z_m_s2 + tol).all()
    # The long lateral leg cruises at the speed limit; the 0.5 m one is triangular, below it.
    assert np.linalg.norm(vel[:, 0, :2], axis=1).max() == pytest.approx(1.0)
    assert np.linalg.norm(vel[:, 1, :2], axis=1).max() < 1.0
    # Velocity is the derivative of position, acceleration of velocity (away from the kinks).
    dp = np.gradient(pos, t, axis=0)
    np.testing.assert_allclose(dp[1:-1], vel[1:-1], atol=2e-3)
    # Straight lines: every point between start and goal.
    for i in range(3):
        d = goal[i] - start[i]
        frac = (pos[:, i] - start[i]) @ d / (d @ d)
        np.testing.assert_allclose(pos[:, i], start[i] + frac[:, None] * d, atol=1e-12)
        assert (np.diff(frac) >= -1e-12).all()
    # A drone that does not move stays put; the leg ends when the slowest arrives.
    assert (pos[:, 3] == start[3]).all()
    assert ref.duration_s == pytest.approx(float(ref.duration_i.max()))


def test_trapezoid_duration_by_hand() -> None:
    # 2.1 m at 1 m/s with 1.5 m/s^2: 2/3 s up, 2/3 s down, (2.1 - 2/3) / 1 s cruising.
    ref = LegReference.line(np.zeros((1, 3)), np.array([[2.1, 0.0, 0.0]]), 0.0, LIMITS)
    assert ref.duration_s == pytest.approx(2 * (2 / 3) + (2.1 - 2 / 3))
    # 0.5 m: triangular, peak sqrt(0.5 * 1.5).
    tri = LegReference.line(np.zeros((1, 3)), np.array([[0.0, 0.5, 0.0]]), 0.0, LIMITS)
    assert tri.peak_m_s[0] == pytest.approx(np.sqrt(0.75))
    assert tri.duration_s == pytest.approx(2 * np.sqrt(0.75) / 1.5)


def test_feedforward_is_zero_at_rest_and_holds_speed_against_drag() -> None:
    s = load_scenario("lab_2drone")
    ff = Feedforward.from_scenario(s)
    goal = np.array([[1.0, 2.0, 1.2]])
    hold = LegReference.hold(goal)
    np.testing.assert_array_equal(ff.lead_point(hold, 5.0), goal)
    # Cruising at 1 m/s east: the lead makes kp (lead - ref) = kd v + the drag tilt command.
    ref = LegReference.line(np.array([[0.0, 0, 1.2]]), np.array([[5.0, 0, 1.2]]), 0.0, LIMITS)
    t = 2.0
    pos, vel, acc = ref.at(t)
    assert vel[0, 0] == pytest.approx(1.0) and acc[0, 0] == 0.0
    lead = ff.lead_point(ref, t)
    c, d = s.controller, s.drone
    drag = d.linear_drag_per_s + 0.5 * 1.2 * d.drag_area_m2 / d.mass_kg
    tilt = np.degrees(np.arctan(drag / s.physics.gravity_m_s2)) / d.euler_angle_max_deg
    assert c.kp_xy * (lead[0, 0] - pos[0, 0]) == pytest.approx(c.kd_xy + tilt)
    assert lead[0, 1:] == pytest.approx(pos[0, 1:])


def test_hot_path_equals_the_vectorised_feedforward() -> None:
    s = load_scenario("lab_2drone")
    ff = Feedforward.from_scenario(s)
    rng = np.random.default_rng(3)
    start = rng.uniform(-2, 2, (3, 3))
    goal = start + rng.uniform(-1.5, 1.5, (3, 3))
    goal[2] = start[2]  # one drone holds
    ref = LegReference.line(start, goal, 1.0, LIMITS)
    for t in np.linspace(0.5, ref.end_s + 0.5, 200):
        pos, vel, _ = ref.at(float(t))
        _, _, ahead = ref.at(float(t) + ff.preview_s)
        want = pos + ff.command(vel, ahead) / ff.kp[None, :]
        if t >= ref.end_s:
            want = pos
        got_pos, got_lead = ff.targets(ref, float(t))
        np.testing.assert_allclose(got_pos, pos, atol=1e-12)
        np.testing.assert_allclose(got_lead, want, atol=1e-12)
