"""The mocap emulator: noise, loss, latency, capture volume, outliers, determinism, bad settings."""

from __future__ import annotations

import numpy as np
import pytest

from mocap import FrameBatch, MocapEmulator, mocap_rng, quaternion_from_yaw, yaw_from_quaternion
from mocap.frames import from_ns, to_ns, wrap_angle
from scenarios import ScenarioError, load_scenario, with_overrides
from scenarios.sensing import Mocap
from scenarios.vehicle import Box

BIG = Box(min_m=(-100.0, -100.0, -100.0), max_m=(100.0, 100.0, 100.0))
OFF = {
    "position_noise_m": 0.0,
    "orientation_noise_rad": 0.0,
    "latency_s": 0.0,
    "jitter_s": 0.0,
}


def emulator(n: int = 2, seed: int = 1, volume: Box = BIG, **settings: object) -> MocapEmulator:
    return MocapEmulator(Mocap(**settings), [f"b{i}" for i in range(n)], volume, mocap_rng(seed))


def static_poses(n: int) -> tuple[np.ndarray, np.ndarray]:
    pos = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.ones(n)])
    return pos, quaternion_from_yaw(np.linspace(-3.0, 3.0, n))


def run_static(emu: MocapEmulator, ticks: int) -> FrameBatch:
    """Capture ``ticks`` ticks of static poses; return every frame that arrives."""
    pos, quat = static_poses(len(emu.bodies))
    out = []
    for t in emu.capture_times(ticks / emu.rate_hz):
        emu.capture(t, pos, quat)
        out.append(emu.arrived(t))
    out.append(emu.arrived(np.inf))
    return FrameBatch.concatenate(emu.bodies, out)


def delivered_mask(emu: MocapEmulator, ticks: int) -> np.ndarray:
    """(ticks, n) whether each captured pose produced a frame."""
    pos, quat = static_poses(len(emu.bodies))
    got = np.zeros((ticks, len(emu.bodies)), dtype=bool)
    for k, t in enumerate(emu.capture_times(ticks / emu.rate_hz)):
        got[k, emu.capture(t, pos, quat).body_index] = True
    return got


def burst_lengths(lost: np.ndarray) -> np.ndarray:
    """Lengths of runs of True in a 1-D bool array."""
    padded = np.concatenate([[False], lost, [False]]).astype(int)
    edges = np.diff(padded)
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def test_all_effects_off_gives_true_pose_at_frame_times() -> None:
    emu = emulator(3, **OFF)
    pos, quat = static_poses(3)
    for k, t in enumerate(emu.capture_times(0.5)):
        moved = pos + 0.01 * k
        batch = emu.capture(t, moved, quat)
        assert len(batch) == 3
        np.testing.assert_array_equal(batch.capture_time_s, t)
        np.testing.assert_array_equal(batch.arrival_time_s, t)
        np.testing.assert_array_equal(batch.position_m, moved[batch.body_index])
        np.testing.assert_allclose(batch.quaternion_xyzw, quat[batch.body_index], atol=1e-15)
        assert len(emu.arrived(t)) == 3


def test_disabled_stream_is_ideal() -> None:
    emu = emulator(2, enabled=False, loss_rate=0.5, position_noise_m=0.1)
    batch = run_static(emu, 50)
    pos, _ = static_poses(2)
    assert len(batch) == 100
    np.testing.assert_array_equal(batch.position_m, pos[batch.body_index])
    np.testing.assert_array_equal(batch.arrival_time_s, batch.capture_time_s)


def test_noise_statistics_match_configuration() -> None:
    sigma_p, sigma_o = 0.002, 0.01
    emu = emulator(2, position_noise_m=sigma_p, orientation_noise_rad=sigma_o)
    batch = run_static(emu, 4000)
    pos, quat = static_poses(2)
    err = batch.position_m - pos[batch.body_index]
    m = err.shape[0]
    assert m == 8000
    # Mean within 4 standard errors; std within 4 standard errors of a sample std (1/sqrt(2m)).
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma_p / np.sqrt(m))
    assert np.all(np.abs(err.std(axis=0) / sigma_p - 1) < 4 / np.sqrt(2 * m))
    # Per-axis axes are independent.
    corr = np.corrcoef(err.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 4 / np.sqrt(m))
    yaw_err = wrap_angle(
        yaw_from_quaternion(batch.quaternion_xyzw) - yaw_from_quaternion(quat[batch.body_index])
    )
    assert abs(yaw_err.std() / sigma_o - 1) < 4 / np.sqrt(2 * m)
    # The whole rotation error: angle^2 / sigma^2 is chi-square with 3 dof (mean 3).
    assert np.allclose(np.linalg.norm(batch.quaternion_xyzw, axis=1), 1.0)
    dots = np.abs(np.sum(batch.quaternion_xyzw * quat[batch.body_index], axis=1))
    angle = 2 * np.arccos(np.clip(dots, -1, 1))
    assert abs(np.mean(angle**2) / sigma_o**2 - 3) < 4 * np.sqrt(6 / m)


def test_random_loss_long_run_rate() -> None:
    emu = emulator(2, loss_rate=0.3, **OFF)
    got = delivered_mask(emu, 20000)
    lost = ~got
    m = lost.size
    assert abs(lost.mean() - 0.3) < 4 * np.sqrt(0.3 * 0.7 / m)
    # Independent loss: bursts are geometric with mean 1 / (1 - p).
    lengths = np.concatenate([burst_lengths(lost[:, i]) for i in range(2)])
    assert abs(lengths.mean() - 1 / 0.7) < 0.05
    counts = emu.counts()
    assert np.array_equal(counts.lost, lost.sum(axis=0))
    assert np.array_equal(counts.delivered, got.sum(axis=0))
    assert np.all(counts.occluded == 0)


def test_occlusion_bursts_long_run_rate_and_mean_length() -> None:
    rate, burst = 0.2, 8.0
    emu = emulator(2, occlusion_rate=rate, burst_mean_frames=burst, **OFF)
    got = delivered_mask(emu, 40000)
    lost = ~got
    lengths = np.concatenate([burst_lengths(lost[:, i]) for i in range(2)])
    # Bursts correlate the frames: the rate's standard error is about sqrt(L) times larger.
    assert abs(lost.mean() - rate) < 0.02
    assert abs(lengths.mean() / burst - 1) < 0.08
    # Geometric bursts: the std of the length is sqrt(L (L - 1)).
    assert abs(lengths.std() / np.sqrt(burst * (burst - 1)) - 1) < 0.15
    assert np.array_equal(emu.counts().occluded, lost.sum(axis=0))


def test_latency_and_jitter() -> None:
    latency, jitter = 0.012, 0.002
    emu = emulator(2, latency_s=latency, jitter_s=jitter, rate_hz=100)
    pos, quat = static_poses(2)
    seen: list[FrameBatch] = []
    times = emu.capture_times(20.0)
    for t in times:
        emu.capture(t, pos, quat)
        got = emu.arrived(t)
        # Nothing arrives before its arrival time, and frames come in arrival order.
        assert np.all(got.arrival_time_s <= t)
        assert np.all(np.diff(got.arrival_time_s) >= 0)
        seen.append(got)
    seen.append(emu.arrived(np.inf))
    allf = FrameBatch.concatenate(emu.bodies, seen)
    assert len(allf) == 2 * len(times)  # each frame collected exactly once
    assert emu.pending == 0
    delay = allf.arrival_time_s - allf.capture_time_s
    assert np.all(delay >= 0)
    assert abs(delay.mean() - latency) < 1e-4
    assert abs(delay.std() / jitter - 1) < 0.05
    # Each body's stream keeps its order.
    for b in emu.bodies:
        one = allf.of_body(b)
        assert np.all(np.diff(one.capture_time_s) > 0)
        assert np.all(np.diff(one.arrival_time_s) >= 0)
    # Times are whole nanoseconds.
    np.testing.assert_array_equal(from_ns(to_ns(allf.arrival_time_s)), allf.arrival_time_s)


def test_frames_are_late_not_early() -> None:
    emu = emulator(1, latency_s=0.05, jitter_s=0.0, rate_hz=100)
    pos, quat = static_poses(1)
    emu.capture(0.0, pos, quat)
    assert len(emu.arrived(0.049)) == 0
    assert emu.pending == 1
    got = emu.arrived(0.05)
    assert len(got) == 1 and got.capture_time_s[0] == 0.0 and got.arrival_time_s[0] == 0.05


def test_capture_volume_drops_poses_outside() -> None:
    volume = Box(min_m=(-2.0, -1.25, 0.0), max_m=(2.0, 1.25, 1.75))
    emu = emulator(2, volume=volume, **OFF)
    quat = quaternion_from_yaw(np.zeros(2))
    xs = np.linspace(-3.0, 3.0, 601)
    reported = []
    for k, x in enumerate(xs):
        pos = np.array([[x, 0.0, 1.0], [0.0, 0.0, 1.0 + x]])
        batch = emu.capture(k / 120, pos, quat)
        reported.append(set(batch.body_index.tolist()))
        assert np.all(np.isfinite(batch.position_m))
        inside = batch.position_m
        assert np.all((inside >= volume.min_m) & (inside <= volume.max_m))
    first = np.array([0 in r for r in reported])
    second = np.array([1 in r for r in reported])
    np.testing.assert_array_equal(first, np.abs(xs) <= 2.0 + 1e-12)
    np.testing.assert_array_equal(second, (xs >= -1.0 - 1e-12) & (xs <= 0.75 + 1e-12))
    assert np.array_equal(emu.counts().outside_volume, [(~first).sum(), (~second).sum()])


def test_outliers_jump_by_the_configured_distance() -> None:
    emu = emulator(2, outlier_prob=0.05, outlier_jump_m=0.3, **OFF)
    batch = run_static(emu, 4000)
    pos, _ = static_poses(2)
    dist = np.linalg.norm(batch.position_m - pos[batch.body_index], axis=1)
    jumped = dist > 1e-9
    assert abs(jumped.mean() - 0.05) < 4 * np.sqrt(0.05 * 0.95 / dist.size)
    np.testing.assert_allclose(dist[jumped], 0.3)
    assert emu.counts().outliers.sum() == jumped.sum()


def test_marker_swap_reports_another_body() -> None:
    emu = emulator(3, swap_prob=0.05, **OFF)
    batch = run_static(emu, 3000)
    pos, quat = static_poses(3)
    own = np.all(batch.position_m == pos[batch.body_index], axis=1)
    swapped = ~own
    assert abs(swapped.mean() - 0.05) < 0.01
    # A swapped frame carries the exact pose of one of the other bodies.
    for k in np.flatnonzero(swapped):
        other = np.flatnonzero(np.all(pos == batch.position_m[k], axis=1))
        assert other.size == 1 and other[0] != batch.body_index[k]
        np.testing.assert_array_equal(batch.quaternion_xyzw[k], quat[other[0]])
    assert emu.counts().swaps.sum() == swapped.sum()


def test_marker_swap_of_a_single_body_turns_it_half_way() -> None:
    emu = emulator(1, swap_prob=0.2, **OFF)
    batch = run_static(emu, 500)
    _, quat = static_poses(1)
    yaw_err = wrap_angle(yaw_from_quaternion(batch.quaternion_xyzw) - yaw_from_quaternion(quat))
    flipped = np.abs(yaw_err) > 1.0
    np.testing.assert_allclose(np.abs(yaw_err[flipped]), np.pi, atol=1e-9)
    assert flipped.sum() == emu.counts().swaps[0] > 50


def test_lost_frames_are_absent_never_nan() -> None:
    emu = emulator(3, loss_rate=0.2, occlusion_rate=0.2, burst_mean_frames=5.0, outlier_prob=0.05)
    batch = run_static(emu, 2000)
    for arr in (batch.position_m, batch.quaternion_xyzw, batch.capture_time_s):
        assert np.all(np.isfinite(arr))
    assert len(batch) == emu.counts().delivered.sum() < 3 * 2000
    assert all(abs(f.position_m[2] - 1.0) < 1.0 for f in batch.frames()[:50])


def test_same_seed_same_stream_other_seed_other_stream() -> None:
    settings = {"loss_rate": 0.1, "occlusion_rate": 0.1, "burst_mean_frames": 3.0}
    a = run_static(emulator(2, seed=5, **settings), 300)
    b = run_static(emulator(2, seed=5, **settings), 300)
    c = run_static(emulator(2, seed=6, **settings), 300)
    assert a.frames() == b.frames()
    assert len(a) != len(c) or not np.array_equal(a.position_m, c.position_m)


def test_from_scenario_uses_uav_names_volume_and_seed() -> None:
    s = load_scenario("lab_2drone")
    emu = MocapEmulator.from_scenario(s)
    assert emu.bodies == ("ardrone1", "ardrone2")
    pos = np.array([[0.0, 0.0, 1.0], [5.0, 0.0, 1.0]])  # the second is outside the volume
    batch = emu.capture(0.0, pos, quaternion_from_yaw(np.zeros(2)))
    assert batch.body_index.tolist() == [0]
    again = MocapEmulator.from_scenario(s).capture(0.0, pos, quaternion_from_yaw(np.zeros(2)))
    np.testing.assert_array_equal(batch.position_m, again.position_m)


def test_capture_refuses_wrong_shapes_and_times() -> None:
    emu = emulator(2)
    pos, quat = static_poses(2)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        emu.capture(0.0, pos[:1], quat[:1])
    emu.capture(0.1, pos, quat)
    with pytest.raises(ValueError, match="does not follow"):
        emu.capture(0.1, pos, quat)


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("mocap.position_noise_m", -0.001, "greater than or equal to 0"),
        ("mocap.orientation_noise_rad", -1.0, "greater than or equal to 0"),
        ("mocap.loss_rate", 1.5, "less than or equal to 1"),
        ("mocap.loss_rate", -0.1, "greater than or equal to 0"),
        ("mocap.occlusion_rate", 0.9, "burst_mean_frames"),
        ("mocap.rate_hz", 500, "above the physics rate"),
        ("mocap.rate_hz", 150, "does not divide the physics rate"),
        ("mocap.jitter_s", -0.01, "greater than or equal to 0"),
        ("filter.process_accel_std_m_s2", -2.0, "greater than 0"),
        ("filter.measurement_position_std_m", 0.0, "greater than 0"),
        ("filter.model", "ekf", "'cv' or 'ca'"),
    ],
)
def test_bad_settings_are_refused_with_a_clear_message(
    key: str, value: object, expected: str
) -> None:
    with pytest.raises(ScenarioError) as info:
        with_overrides(load_scenario("lab_2drone"), {key: value}, "my.toml")
    msg = str(info.value)
    assert "\n" not in msg
    section, field = key.split(".")
    # Field checks name the dotted key; the cross-field check names the section and the field.
    assert msg.startswith((f"my.toml: {key}: ", f"my.toml: {section}: {field} "))
    assert expected in msg
