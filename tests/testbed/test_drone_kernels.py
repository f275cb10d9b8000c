"""The compiled per-tick kernels against the numpy reference formulas, on random states."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.bags.messages import rotation_matrices
from scenarios import load_scenario
from testbed.drone import kernels
from testbed.drone.airframe import Airframe, euler_zyx
from testbed.drone.firmware import FirmwareEmulator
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


def inner_loops_reference(
    target: np.ndarray,
    ref: np.ndarray,
    rows: np.ndarray,
    rot: np.ndarray,
    derived: np.ndarray,
    motor_n: np.ndarray,
    active: np.ndarray,
    gains: np.ndarray,
    alloc_lead: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The firmware's inner loops as numpy equations over all drones (kernel: the same, compiled).

    Channels c = roll, pitch, vz, yaw rate; measurements roll, pitch (rad), vz (m/s), r (rad/s).
    Returns (new reference states (n, 4), motor commands (n, 4) N, yaw torques (n,) N m).
    """
    k = gains[0]
    meas = np.column_stack([derived[:, 0], derived[:, 1], rows[:, 9], derived[:, 5]])
    diff = target - ref
    # reference-slope feed-forward plus feedback on (reference - measurement)
    acc = k["ff_slope"] * diff + k["k_err"] * (ref - meas)
    new_ref = ref + k["k_ref"] * diff  # exact first-order step of the reference models
    acc[:, 0:2] -= k["kd"] * derived[:, 3:5]  # rate damping on p, q
    # vertical acceleration to collective thrust, tilt-compensated (cos tilt floored at 0.5)
    acc[:, 2] = (acc[:, 2] + k["gravity_m_s2"]) * k["mass_kg"] / np.maximum(rot[:, 2, 2], 0.5)
    cmd = acc @ alloc_lead - k["lead"] * motor_n  # allocation with motor-lag inversion
    fmax = k["max_thrust_n"]
    high, low = cmd.max(axis=1), cmd.min(axis=1)
    over = (high > fmax) | (low < 0.0)
    # collective first: the differential part shrinks until every motor is in [0, fmax]
    collective = np.clip(cmd.mean(axis=1), 0.0, fmax)
    shrink = np.minimum.reduce(
        [
            np.ones(len(cmd)),
            (fmax - collective) / np.maximum(high - collective, 1e-9),
            collective / np.maximum(collective - low, 1e-9),
        ]
    )
    limited = (cmd - collective[:, None]) * shrink[:, None] + collective[:, None]
    cmd = np.where(over[:, None], limited, cmd)
    yaw = np.clip(acc[:, 3] * k["izz_kg_m2"], -k["yaw_torque_max_n_m"], k["yaw_torque_max_n_m"])
    return new_ref, cmd * active[:, None], yaw * active


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_firmware_inner_loops_match_the_numpy_equations(seed: int) -> None:
    s = load_scenario("lab_2drone")
    af = Airframe.from_section(s.drone)
    fw = FirmwareEmulator(
        40, s.drone, s.firmware, af, 1.0 / 240.0, s.physics.gravity_m_s2, af.hull_half_height_m
    )
    gains = fw.kernel_gains()
    alloc_lead = fw._alloc_lead
    rng = np.random.default_rng(seed)
    n = 40
    # the first half near hover (the thrust limits not reached), the rest anywhere (they are)
    calm = np.arange(n) < n // 2
    spread = np.where(calm[:, None], 0.02, 1.0)
    rows = rng.normal(size=(n, 13)) * spread
    rows[:, 3:7] = rng.normal(size=(n, 4)) * np.where(calm[:, None], [0.02, 0.02, 1.0, 3.0], 1.0)
    rows[:, 3:7] /= np.linalg.norm(rows[:, 3:7], axis=1, keepdims=True)
    rot = _rot(rows)
    derived = np.empty((n, 6))
    kernels.euler_and_body_rates(rows, rot, derived)
    target = rng.normal(size=(n, 4)) * np.where(calm[:, None], 0.01, 2.0)
    ref = rng.normal(size=(n, 4)) * np.where(calm[:, None], 0.01, 0.3)
    derived[calm, 0:2] = ref[calm, 0:2] + rng.normal(scale=0.002, size=(n // 2, 2))
    hover = af.hover_thrust_n(s.physics.gravity_m_s2)
    motor = np.where(
        calm[:, None],
        hover + rng.normal(scale=0.002, size=(n, 4)),
        rng.uniform(0.0, af.max_thrust_n, size=(n, 4)),
    )
    active = (rng.random(n) < 0.8).astype(float)
    want_ref, want_cmd, want_yaw = inner_loops_reference(
        target, ref, rows, rot, derived, motor, active, gains, alloc_lead
    )
    got_ref = ref.copy()
    cmd = np.full((n, 4), np.nan)
    yaw = np.full(n, np.nan)
    kernels.firmware_inner_loops(
        target, got_ref, rows, rot, derived, motor, active, gains, alloc_lead, cmd, yaw
    )
    np.testing.assert_allclose(got_ref, want_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cmd, want_cmd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(yaw, want_yaw, rtol=1e-12, atol=1e-12)
    # both branches of the limiter and of the yaw clip were exercised, and the limits hold
    on = active > 0
    assert np.any(np.isclose(cmd[on], 0.0) | np.isclose(cmd[on], af.max_thrust_n))
    assert np.any((cmd[on] > 1e-6).all(axis=1) & (cmd[on] < af.max_thrust_n - 1e-6).all(axis=1))
    assert np.all(cmd >= -1e-12) and np.all(cmd <= af.max_thrust_n + 1e-12)
    assert np.any(np.abs(yaw) == s.drone.yaw_torque_max_n_m)
    np.testing.assert_array_equal(cmd[~on], 0.0)


def test_firmware_gains_are_named_fields() -> None:
    s = load_scenario("lab_2drone")
    af = Airframe.from_section(s.drone)
    fw = FirmwareEmulator(1, s.drone, s.firmware, af, 1.0 / 240.0, 9.81, af.hull_half_height_m)
    k = fw.kernel_gains()
    assert k.dtype == kernels.FIRMWARE_GAINS and k.shape == (1,)
    assert k[0]["mass_kg"] == af.mass_kg and k[0]["max_thrust_n"] == af.max_thrust_n
    assert k[0]["gravity_m_s2"] == 9.81 and k[0]["izz_kg_m2"] == af.inertia_kg_m2[2]
