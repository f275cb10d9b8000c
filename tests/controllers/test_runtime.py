"""The runtime PD: the designed loop in a closed-loop numpy simulation, frames, saturation, anti-windup."""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest

from controllers import PDGains, PositionController, closed_loop, discretise
from controllers.loop import Gains, continuous_closed_loop
from controllers.plant import axis_plants
from controllers.runtime import COL_CLIMB, COL_FORWARD, COL_LEFT, COL_YAW, to_cmd_vel
from scenarios import load_scenario

RATE = 48


@pytest.fixture(scope="module")
def lab():
    return load_scenario("lab_2drone")


def gains(**kw: float) -> PDGains:
    base = dict(
        kp_xy=0.9, kd_xy=0.57, kp_z=1.75, kd_z=1.0, kp_yaw=0.8, kd_yaw=0.0, filter_tau_s=0.05
    )
    base.update(kw)
    return PDGains(**base)  # type: ignore[arg-type]


def fly_lateral(lab, g: PDGains, step: float, seconds: float, sub: int = 20):
    """Lateral plant (x, world = body at yaw 0) integrated exactly between holds, PD at RATE."""
    p = axis_plants(lab)["xy"]
    h = 1 / RATE / sub
    fine = control.c2d(p.ss(), h)
    x = np.zeros(3)
    ctl = PositionController(g, 1, RATE)
    ys, us = [], []
    for k in range(round(seconds * RATE)):
        pos = np.array([[x[2], 0.0, 1.0]])
        vel = np.array([[x[1], 0.0, 0.0]])
        cmd = ctl.command(
            k / RATE, pos, vel, np.zeros(1), np.zeros(1), np.array([[step, 0.0, 1.0]])
        )
        u = cmd[0, COL_FORWARD]
        ys.append(x[2])
        us.append(u)
        for _ in range(sub):
            x = fine.A @ x + fine.B[:, 0] * u
    return np.array(ys), np.array(us), ctl


def test_runtime_pd_is_the_designed_discrete_loop_and_close_to_the_continuous_one(lab):
    g = gains()
    ys, us, _ = fly_lateral(lab, g, 1.0, 10.0)
    t = np.arange(ys.size) / RATE
    p = axis_plants(lab)["xy"]
    design = Gains(g.kp_xy, g.kd_xy, 0.0, g.filter_tau_s)
    # Exactly the sampled design (no latency here).
    disc = control.step_response(closed_loop(discretise(p, RATE, 0.0), design), t, squeeze=False)
    np.testing.assert_allclose(ys, disc.outputs[0, 0], atol=1e-9)
    np.testing.assert_allclose(us, disc.outputs[1, 0], atol=1e-9)
    # Within a few centimetres of the continuous design (the hold adds half a sample of lag).
    cont = control.step_response(continuous_closed_loop(p, design), t, squeeze=False)
    assert np.max(np.abs(ys - cont.outputs[0, 0])) < 0.03
    assert ys.max() == pytest.approx(cont.outputs[0, 0].max(), abs=0.02)


def test_errors_are_rotated_into_the_body_frame_and_columns_follow_the_drone():
    ctl = PositionController(gains(kd_xy=0.0), 2, RATE)
    pos = np.zeros((2, 3))
    wp = np.array([[0.5, 0.0, 0.2], [0.5, 0.0, 0.0]])
    yaw = np.array([0.0, math.pi / 2])  # the second faces north: east is to its right
    cmd = ctl.command(0.0, pos, np.zeros((2, 3)), yaw, np.zeros(2), wp, yaw)
    assert cmd[0, COL_FORWARD] == pytest.approx(0.45)
    assert cmd[0, COL_LEFT] == pytest.approx(0.0)
    assert cmd[0, COL_CLIMB] == pytest.approx(1.75 * 0.2)
    assert cmd[1, COL_FORWARD] == pytest.approx(0.0, abs=1e-12)
    assert cmd[1, COL_LEFT] == pytest.approx(-0.45)
    np.testing.assert_allclose(to_cmd_vel(cmd)[:, :2], cmd[:, [COL_FORWARD, COL_LEFT]])


def test_yaw_error_is_wrapped_the_short_way():
    ctl = PositionController(gains(), 1, RATE)
    z = np.zeros((1, 3))
    cmd = ctl.command(0.0, z, z, np.array([3.1]), np.zeros(1), z, np.array([-3.1]))
    assert cmd[0, COL_YAW] == pytest.approx(0.8 * (2 * math.pi - 6.2))


def test_outputs_saturate_at_one():
    ctl = PositionController(gains(), 3, RATE)
    wp = np.array([[50.0, -50.0, 10.0], [-50.0, 50.0, -10.0], [0.0, 0.0, 0.0]])
    cmd = ctl.command(
        0.0, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(3), wp, np.array([0, 0, 3.0])
    )
    assert np.abs(cmd).max() == 1.0
    np.testing.assert_array_equal(cmd[0, :3], [-1.0, 1.0, 1.0])
    np.testing.assert_array_equal(cmd[1, :3], [1.0, -1.0, -1.0])
    assert cmd[2, COL_YAW] == 1.0


def _assert_rows_match_alone(together, alone, rng, steps, with_ref):
    """Each row of the vectorised controller equals a one-drone controller fed that row."""
    for k in range(steps):
        pos, vel, wp = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        yaw, rate = rng.uniform(-3, 3, 3), rng.normal(size=3)
        ref = rng.uniform(-3, 3, 3) if with_ref else None
        cmd = together.command(k / RATE, pos, vel, yaw, rate, wp, ref)
        for i, c in enumerate(alone):
            row = slice(i, i + 1)
            one = c.command(
                k / RATE,
                pos[row],
                vel[row],
                yaw[row],
                rate[row],
                wp[row],
                None if ref is None else ref[row],
            )
            np.testing.assert_allclose(cmd[i], one[0], atol=1e-12)


def test_vectorised_rows_equal_separate_controllers():
    g = gains(ki_xy=0.1, ki_z=0.05)
    together = PositionController(g, 3, RATE)
    alone = [PositionController(g, 1, RATE) for _ in range(3)]
    _assert_rows_match_alone(together, alone, np.random.default_rng(0), 20, with_ref=True)


def test_per_drone_gains_equal_separate_controllers():
    rows = [
        gains(kp_xy=0.5 + i, kd_z=0.2 * i, ki_z=0.1 * i, integral_limit=0.05 * (i + 1))
        for i in range(3)
    ]
    together = PositionController(rows, 3, RATE)
    alone = [PositionController(g, 1, RATE) for g in rows]
    _assert_rows_match_alone(together, alone, np.random.default_rng(1), 30, with_ref=False)
    with pytest.raises(ValueError, match="filter_tau_s"):
        PositionController([gains(), gains(filter_tau_s=0.1)], 2, RATE)


def test_integral_does_not_wind_up_while_saturated_and_is_clamped(lab):
    g = gains(ki_xy=0.2, integral_limit=0.1)
    ctl = PositionController(g, 1, RATE)
    pos = np.zeros((1, 3))
    wp = np.array([[5.0, 0.0, 0.0]])  # far: the forward command saturates
    for k in range(50):
        cmd = ctl.command(k / RATE, pos, np.zeros((1, 3)), np.zeros(1), np.zeros(1), wp)
        assert cmd[0, COL_FORWARD] == 1.0
    assert ctl.integral[0, 0] == 0.0  # conditional integration: nothing accumulated
    # Unsaturated with a steady error: it integrates, but |ki I| stops at integral_limit.
    wp = np.array([[0.3, 0.0, 0.0]])
    for k in range(50, 2000):
        ctl.command(k / RATE, pos, np.zeros((1, 3)), np.zeros(1), np.zeros(1), wp)
    assert g.ki_xy * ctl.integral[0, 0] == pytest.approx(0.1)


def test_anti_windup_limits_the_overshoot_of_a_saturated_step(lab):
    # A 3 m step saturates for seconds; a plain integrator winds up over that time.
    g = gains(ki_xy=0.15, integral_limit=0.3)
    ys_aw, us, _ = fly_lateral(lab, g, 3.0, 14.0, sub=4)
    assert (us == 1.0).sum() > RATE  # saturated for more than a second
    ys_plain, _, _ = fly_lateral(lab, replace(g, anti_windup=False), 3.0, 14.0, sub=4)
    over_aw, over_plain = ys_aw.max() - 3.0, ys_plain.max() - 3.0
    assert over_plain > 2 * over_aw
    assert abs(ys_aw[-RATE:].mean() - 3.0) < 0.05


def test_positions_are_differenced_when_no_velocity_is_given():
    ctl = PositionController(gains(filter_tau_s=0.0), 1, RATE)
    wp = np.zeros((1, 3))
    ctl.command(0.0, np.zeros((1, 3)), None, np.zeros(1), None, wp)
    cmd = ctl.command(1 / RATE, np.array([[0.01, 0.0, 0.0]]), None, np.zeros(1), None, wp)
    # velocity 0.48 m/s: u = -kp 0.01 - kd 0.48
    assert cmd[0, COL_FORWARD] == pytest.approx(-0.9 * 0.01 - 0.57 * 0.48)


def test_from_scenario_takes_the_gains_and_one_row_per_uav(lab):
    ctl = PositionController.from_scenario(lab)
    assert ctl.n == len(lab.uavs)
    assert ctl.gains.kp_xy == lab.controller.kp_xy
    assert ctl.dt == pytest.approx(1 / lab.controller.rate_hz)
    with pytest.raises(ValueError, match="position"):
        ctl.command(0.0, np.zeros((3, 3)), None, np.zeros(2), None, np.zeros((2, 3)))
