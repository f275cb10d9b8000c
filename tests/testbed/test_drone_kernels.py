"""The compiled per-tick kernels against the numpy reference formulas, on random states."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.bags.messages import rotation_matrices
from scenarios import load_scenario
from testbed.drone import kernels
from testbed.drone.airframe import Airframe, euler_zyx
from testbed.drone.safety import SafetyLimits, check


@pytest.fixture(scope="module")
def rows() -> np.ndarray:
    """(5, 13) random states: positions, unit quaternions, velocities, angular velocities."""
    rng = np.random.default_rng(7)
    r = rng.normal(size=(5, 13))
    r[:, 3:7] /= np.linalg.norm(r[:, 3:7], axis=1, keepdims=True)
    return r


def _rot(rows: np.ndarray) -> np.ndarray:
    rot = np.empty((len(rows), 3, 3))
    kernels.rotations_from_rows(rows, rot)
    return rot


def test_rotations_match_the_numpy_formula(rows: np.ndarray) -> None:
    rot = _rot(rows)
    np.testing.assert_allclose(rot, rotation_matrices(rows[:, 3:7]), atol=1e-14)
    # and they are rotations
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )


def test_euler_and_body_rates(rows: np.ndarray) -> None:
    rot = _rot(rows)
    out = np.empty((len(rows), 6))
    kernels.euler_and_body_rates(rows, rot, out)
    np.testing.assert_allclose(out[:, :3], euler_zyx(rot), atol=1e-13)
    body = np.einsum("nji,nj->ni", rot, rows[:, 10:13])  # R^T omega
    np.testing.assert_allclose(out[:, 3:], body, atol=1e-13)


def test_motor_forces_match_airframe_formulas(rows: np.ndarray) -> None:
    af = Airframe.from_section(load_scenario("lab_2drone").drone)
    rng = np.random.default_rng(3)
    n = len(rows)
    motor = rng.uniform(0.0, 1.5, size=(n, 4))
    drive = rng.uniform(0.0, 0.5, size=(n, 4))
    yaw = rng.normal(size=n)
    ext = rng.normal(size=(n, 3))
    rot = _rot(rows)
    decay = af.motor_decay(1.0 / 240.0)
    expect_motor = motor * decay + drive
    wrench = af.body_wrench(expect_motor)
    wrench[:, 3] += yaw
    expect_force = rot[:, :, 2] * wrench[:, :1] + af.drag_force(rows[:, 7:10]) + ext
    expect_torque = (rot @ wrench[:, 1:, None])[:, :, 0]
    force = np.empty((n, 3))
    torque = np.empty((n, 3))
    m = motor.copy()
    kernels.motor_forces(
        m, drive, decay, af.mix, yaw, rot, rows, af.linear_drag_vector,
        af.quadratic_drag_kg_m, ext, force, torque,
    )  # fmt: skip
    np.testing.assert_allclose(m, expect_motor, rtol=1e-14)
    np.testing.assert_allclose(force, expect_force, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(torque, expect_torque, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("case", ["clear", "outside", "flipped", "close", "nan"])
def test_geometry_screen_agrees_with_the_worded_check(case: str) -> None:
    s = load_scenario("lab_2drone")
    lim = SafetyLimits.from_section(s.world)
    rows = np.zeros((2, 13))
    rows[:, 6] = 1.0  # level
    rows[0, :3] = (-1.0, 0.0, 1.0)
    rows[1, :3] = (1.0, 0.0, 1.0)
    if case == "outside":
        rows[1, 0] = lim.volume_max_m[0] + 0.01
    elif case == "flipped":
        rows[0, 3:7] = (1.0, 0.0, 0.0, 0.0)  # upside down about x
    elif case == "close":
        rows[1, :3] = rows[0, :3] + (0.5 * lim.min_separation_m, 0.0, 0.0)
    elif case == "nan":
        rows[0, 1] = np.nan
    rot = _rot(rows)
    clear, near = kernels.geometry_screen(
        rows, rot, lim.volume_min_m, lim.volume_max_m, lim.geofence, lim.min_cos_tilt,
        lim.min_separation_m, 1.2,
    )  # fmt: skip
    reasons = check(
        lim,
        ("a", "b"),
        rows[:, :3],
        rot,
        np.zeros((2, 3)),
        np.zeros(2, bool),
        np.zeros((2, 2), bool),
    )
    assert clear == (case == "clear")
    if case != "nan":
        assert clear == (not any(reasons))
    assert near == (case == "close")


def test_min_pair_distance() -> None:
    rng = np.random.default_rng(5)
    pos = rng.normal(size=(4, 3))
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    assert kernels.min_pair_distance(pos) == pytest.approx(
        d[np.triu_indices(4, 1)].min(), rel=1e-14
    )
    assert kernels.min_pair_distance(pos[:1]) == np.inf
