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
from testbed.drone.state import Mode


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


def test_motor_step_matches_airframe_formulas(rows: np.ndarray) -> None:
    af = Airframe.from_section(load_scenario("lab_2drone").drone)
    rng = np.random.default_rng(3)
    n = len(rows)
    motor = rng.uniform(0.0, 1.5, size=(n, 4))
    command = rng.uniform(0.0, 3.0, size=(n, 4))
    yaw = rng.normal(size=n)
    ext = rng.normal(size=(n, 3))
    decay = af.motor_decay(1.0 / 240.0)
    expect_rot = rotation_matrices(rows[:, 3:7])
    expect_motor = motor * decay + command * (1.0 - decay)
    wrench = af.body_wrench(expect_motor)
    wrench[:, 3] += yaw
    expect_force = expect_rot[:, :, 2] * wrench[:, :1] + af.drag_force(rows[:, 7:10]) + ext
    expect_torque = (expect_rot @ wrench[:, 1:, None])[:, :, 0]
    consts = np.zeros(kernels.AIRFRAME_CONSTANTS)
    consts[kernels.A_DECAY] = decay
    consts[kernels.A_SHARE] = 1.0 - decay
    consts[kernels.A_MIX : kernels.A_MIX + 16] = af.mix.reshape(16)
    consts[kernels.A_LINEAR_DRAG : kernels.A_LINEAR_DRAG + 3] = af.linear_drag_vector
    consts[kernels.A_QUADRATIC_DRAG] = af.quadratic_drag_kg_m
    rot = np.full((n, 3, 3), np.nan)
    out = np.full((n, 6), np.nan)
    m = motor.copy()
    kernels.motor_step(rows, rot, m, command, yaw, ext, consts, out)
    np.testing.assert_allclose(rot, expect_rot, atol=1e-14)
    np.testing.assert_allclose(m, expect_motor, rtol=1e-14)
    np.testing.assert_allclose(out[:, :3], expect_force, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[:, 3:], expect_torque, rtol=1e-12, atol=1e-12)


def _safety_limits(lim: SafetyLimits, touch_m: float) -> np.ndarray:
    flat = np.zeros(kernels.SAFETY_CONSTANTS)
    flat[kernels.L_VOLUME_MIN : kernels.L_VOLUME_MIN + 3] = lim.volume_min_m
    flat[kernels.L_VOLUME_MAX : kernels.L_VOLUME_MAX + 3] = lim.volume_max_m
    flat[kernels.L_MIN_COS_TILT] = lim.min_cos_tilt
    flat[kernels.L_MIN_SEPARATION] = lim.min_separation_m
    flat[kernels.L_TOUCH_DISTANCE] = touch_m
    flat[kernels.L_GEOFENCE] = 1.0 if lim.geofence else 0.0
    return flat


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
    clear, near = kernels.geometry_screen(rows, _safety_limits(lim, 1.2))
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
        target, got_ref, rows, rot, derived, motor, active, gains.view(np.float64), alloc_lead,
        cmd, yaw,
    )  # fmt: skip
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


def test_geometry_screen_without_geofence_ignores_the_volume() -> None:
    s = load_scenario("lab_2drone")
    lim = SafetyLimits.from_section(s.world, geofence=False)
    rows = np.zeros((2, 13))
    rows[:, 6] = 1.0
    rows[0, :3] = (-1.0, 0.0, 1.0)
    rows[1, :3] = (lim.volume_max_m[0] + 1.0, 0.0, 1.0)
    assert kernels.geometry_screen(rows, _safety_limits(lim, 1.2)) == (True, False)


def targets_reference(
    rows: np.ndarray,
    rot: np.ndarray,
    hold_z: np.ndarray,
    cmd_target: np.ndarray,
    modes: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The firmware's targets as numpy equations (kernel: ``firmware_targets``).

    Returns (targets (n, 4), hold_z (n,), ref (n, 4)), the inputs left unchanged.
    """
    k = gains[0]
    flying = modes[:, kernels.M_FLYING] > 0
    z = rows[:, 2]
    # hover brake on the body-frame horizontal velocity, altitude hold through vz
    x = np.einsum("nj,nji->ni", rows[:, 7:10], rot)
    x[:, 2] = hold_z - z
    out = x @ k["hover_map"]
    out[:, 2] = out[:, 2] * modes[:, kernels.M_HOVERING] + modes[:, kernels.M_VZ_CONST]
    out = np.clip(out, -k["hover_limit"], k["hover_limit"])
    climb = np.clip(
        k["takeoff_k_per_s"] * (k["takeoff_altitude_m"] - z),
        k["takeoff_min_speed_m_s"],
        k["takeoff_max_speed_m_s"],
    )
    out[:, 2] = np.where(modes[:, kernels.M_TAKING_OFF] > 0, climb, out[:, 2])
    new_ref = ref.copy()
    maneuver = modes[:, kernels.M_MANEUVER] > 0
    new_ref[maneuver, 2] = out[maneuver, 2]
    out[flying] = cmd_target[flying]
    new_hold = hold_z.copy()
    if flying.any():
        # no climbing at the ceiling, no descent at the floor; hover holds where flying left
        out[:, 2] = np.where(z >= k["altitude_max_m"], np.minimum(out[:, 2], 0.0), out[:, 2])
        out[:, 2] = np.where(z <= k["altitude_min_m"], np.maximum(out[:, 2], 0.0), out[:, 2])
        new_hold[flying] = z[flying]
    return out, new_hold, new_ref


def _firmware_case(seed: int, n: int = 60) -> tuple[FirmwareEmulator, dict[str, np.ndarray]]:
    """A firmware and a random tick: every mode, some drones above the ceiling or below the floor."""
    s = load_scenario("lab_2drone")
    af = Airframe.from_section(s.drone)
    fw = FirmwareEmulator(
        n, s.drone, s.firmware, af, 1.0 / 200.0, s.physics.gravity_m_s2, af.hull_half_height_m
    )
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(n, 13))
    rows[:, 2] = rng.uniform(s.firmware.altitude_min_m - 0.3, s.firmware.altitude_max_m + 0.3, n)
    rows[:, 3:7] /= np.linalg.norm(rows[:, 3:7], axis=1, keepdims=True)
    fw.mode[:] = rng.integers(0, 6, size=n)
    fw.command[:] = rng.uniform(-1.0, 1.0, size=(n, 4))
    fw._refresh_masks()
    return fw, {
        "rows": rows,
        "hold_z": rng.uniform(0.5, 2.0, n),
        "ref": rng.normal(scale=0.3, size=(n, 4)),
        "motor": rng.uniform(0.0, af.max_thrust_n, size=(n, 4)),
    }


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("all_flying", [False, True])
def test_firmware_targets_match_the_numpy_equations(seed: int, all_flying: bool) -> None:
    fw, c = _firmware_case(seed)
    modes_seen = {int(m) for m in fw.mode}
    if all_flying:
        fw.mode[:] = Mode.FLYING
        fw._refresh_masks()
    modes = fw._modes
    rows = c["rows"]
    rot = _rot(rows)
    gains = fw.kernel_gains()
    cmd_target = fw._cmd_target
    want, want_hold, want_ref = targets_reference(
        rows, rot, c["hold_z"], cmd_target, modes, c["ref"], gains
    )
    got = np.full((len(rows), 4), np.nan)
    hold, ref = c["hold_z"].copy(), c["ref"].copy()
    kernels.firmware_targets(rows, rot, hold, cmd_target, modes, ref, gains.view(np.float64), got)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(hold, want_hold)
    np.testing.assert_array_equal(ref, want_ref)
    # every branch was taken: each mode, the ceiling and the floor clamps
    assert modes_seen == set(range(6))
    z = rows[:, 2]
    assert (z >= fw.section.altitude_max_m).any() and (z <= fw.section.altitude_min_m).any()


def test_firmware_step_is_the_kernels_in_sequence() -> None:
    fw, c = _firmware_case(3)
    rows, n = c["rows"], len(c["rows"])
    gains = fw.kernel_gains()
    rot = _rot(rows)
    derived = np.empty((n, 6))
    kernels.euler_and_body_rates(rows, rot, derived)
    target, hold, ref = targets_reference(
        rows, rot, c["hold_z"], fw._cmd_target, fw._modes, c["ref"], gains
    )
    active = fw._modes[:, kernels.M_ACTIVE]
    want_ref, want_cmd, want_yaw = inner_loops_reference(
        target, ref, rows, rot, derived, c["motor"], active, gains, fw._alloc_lead
    )
    got_rot = np.full((n, 3, 3), np.nan)
    got_derived = np.full((n, 6), np.nan)
    got_hold, got_ref = c["hold_z"].copy(), c["ref"].copy()
    got_target = np.full((n, 4), np.nan)
    cmd = np.full((n, 4), np.nan)
    yaw = np.full(n, np.nan)
    kernels.firmware_step(
        rows, got_rot, got_derived, c["motor"], got_hold, fw._cmd_target, fw._modes, got_ref,
        gains.view(np.float64), fw._alloc_lead, got_target, cmd, yaw,
    )  # fmt: skip
    np.testing.assert_allclose(got_rot, rot, atol=1e-15)
    np.testing.assert_allclose(got_derived, derived, atol=1e-15)
    np.testing.assert_allclose(got_target, target, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(got_hold, hold)
    np.testing.assert_allclose(got_ref, want_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cmd, want_cmd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(yaw, want_yaw, rtol=1e-12, atol=1e-12)


def test_accept_commands_clips_scales_and_tells_who_flies() -> None:
    rng = np.random.default_rng(4)
    cmd = rng.uniform(-2.0, 2.0, size=(6, 4))
    cmd[2] = 0.0  # hover
    scale = np.array([-0.2, 0.2, 1.0, 1.7])
    flying = np.array([True, False, True, True, True, True])
    out_cmd = np.full((6, 4), np.nan)
    out_target = np.full((6, 4), np.nan)
    assert kernels.accept_commands(cmd, scale, out_cmd, out_target, flying)
    np.testing.assert_array_equal(out_cmd, np.clip(cmd, -1.0, 1.0))
    np.testing.assert_array_equal(out_target, np.clip(cmd, -1.0, 1.0) * scale)
    np.testing.assert_array_equal(flying, [True, True, False, True, True, True])
    assert not kernels.accept_commands(cmd, scale, out_cmd, out_target, flying)


def test_derive_state_is_rotations_then_euler(rows: np.ndarray) -> None:
    rot = np.full((len(rows), 3, 3), np.nan)
    derived = np.full((len(rows), 6), np.nan)
    kernels.derive_state(rows, rot, derived)
    want = np.empty((len(rows), 6))
    kernels.euler_and_body_rates(rows, _rot(rows), want)
    np.testing.assert_array_equal(rot, _rot(rows))
    np.testing.assert_array_equal(derived, want)


def test_clip_unit_clips_and_refuses_non_finite() -> None:
    rng = np.random.default_rng(6)
    v = rng.uniform(-3.0, 3.0, size=(3, 4))
    out = np.full((3, 4), np.nan)
    assert kernels.clip_unit(v, out)
    np.testing.assert_array_equal(out, np.minimum(np.maximum(v, -1.0), 1.0))
    assert (np.abs(v) > 1.0).any() and (np.abs(v) < 1.0).any()
    for bad in (np.nan, np.inf, -np.inf):
        w = v.copy()
        w[2, 3] = bad
        assert not kernels.clip_unit(w, out)
