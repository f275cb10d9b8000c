"""The Kalman filter bank on emulated streams: accuracy, loss, occlusion, outliers, re-init."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from mocap import FilterBank, Frame, MocapEmulator, quaternion_from_yaw
from mocap.filters import REINIT_AFTER_REJECTIONS, Kinematics, NoiseModel, batch_step
from mocap.frames import wrap_angle
from scenarios import Scenario, load_scenario, with_overrides

Trajectory = Callable[[float], tuple[np.ndarray, np.ndarray]]


def circles(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Two drones on circles of 0.5 m radius at 1 rad/s (0.5 m/s), turning with the circle.

    Returns (2, 3) positions and (2,) yaw; the second flies the other way, so both headings
    cross +-pi.
    """
    w = np.array([1.0, -1.0])
    centre = np.array([[-0.8, 0.0, 1.0], [0.8, 0.0, 0.8]])
    pos = centre + 0.5 * np.column_stack([np.cos(w * t), np.sin(w * t), np.zeros(2)])
    yaw = wrap_angle(w * t + np.pi / 2 * w)
    return pos, yaw


def hover(t: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([[-0.5, 0.0, 1.0], [0.5, 0.2, 0.9]]), np.array([0.3, -2.0])


def fly(
    scenario: Scenario,
    trajectory: Trajectory,
    duration_s: float,
    drop: Callable[[Frame], bool] | None = None,
) -> dict[str, np.ndarray]:
    """Emulate, filter and read estimates at the control rate; errors against the truth.

    Returns per control tick: ``est_err`` (ticks, n) estimate position error at t_now,
    ``raw_err`` (ticks, n) error of the last arrived raw frame against the truth at t_now,
    ``est_vec`` (ticks, n, 3) the signed estimate error, ``yaw_err``, ``rate_err`` (yaw rate), ``sigma`` (ticks, n) position 1-sigma (norm), ``age``
    the counters at the end, ``span``, the capture ticks from each body's first to last frame,
    and ``verdicts`` (frames, 2): whether each frame was an outlier and whether it was accepted.
    """
    emu = MocapEmulator.from_scenario(scenario)
    bank = FilterBank.from_scenario(scenario)
    physics = scenario.physics.rate_hz
    mocap_every = physics // scenario.mocap.rate_hz
    control_every = physics // scenario.controller.rate_hz
    n = len(emu.bodies)
    last_raw = np.full((n, 3), np.nan)
    bank.record_innovations()
    verdicts: list[tuple[bool, bool]] = []
    first_t = np.full(n, np.inf)
    last_t = np.full(n, -np.inf)
    rows: dict[str, list[np.ndarray]] = {
        k: [] for k in ("t", "est_vec", "est_err", "raw_err", "yaw_err", "rate_err", "sigma", "age")
    }
    est = None
    for step in range(int(duration_s * physics)):
        t = step / physics
        pos, yaw = trajectory(t)
        if step % mocap_every == 0:
            emu.capture(t, pos, quaternion_from_yaw(yaw))
        arrived = emu.arrived(t)
        if drop is not None:
            arrived = arrived.select(np.array([not drop(f) for f in arrived.frames()], bool))
        assert bank.innovations is not None
        start = len(bank.innovations)
        bank.update(arrived)
        for f, inn in zip(arrived.frames(), bank.innovations[start:], strict=True):
            # A frame more than 5 cm off the truth at its capture time is an outlier or swap.
            bad = np.linalg.norm(f.position_m - trajectory(f.capture_time_s)[0][inn.body_index])
            verdicts.append((bad > 0.05, inn.accepted))
            i = emu.bodies.index(f.body)
            last_raw[i] = f.position_m
            first_t[i] = min(first_t[i], f.capture_time_s)
            last_t[i] = max(last_t[i], f.capture_time_s)
        if step % control_every == 0 and t > 0.5:
            est = bank.estimate(t)
            assert est.valid.all()
            dt = 1e-4
            _, yaw_next = trajectory(t + dt)
            rows["t"].append(np.array(t))
            rows["est_vec"].append(est.position_m - pos)
            rows["est_err"].append(np.linalg.norm(est.position_m - pos, axis=1))
            rows["raw_err"].append(np.linalg.norm(last_raw - pos, axis=1))
            rows["yaw_err"].append(np.abs(wrap_angle(est.yaw_rad - yaw)))
            rows["rate_err"].append(np.abs(est.yaw_rate_rad_s - wrap_angle(yaw_next - yaw) / dt))
            rows["sigma"].append(np.sqrt(np.trace(est.covariance[:, :3, :3], axis1=1, axis2=2)))
            rows["age"].append(est.age_s)
    out = {k: np.array(v) for k, v in rows.items()}
    assert est is not None
    est = bank.estimate(t)
    for k in ("frames", "lost", "rejected", "reinits", "stale"):
        out[k] = getattr(est, k)
    # Capture ticks from each body's first to its last frame.
    out["span"] = np.rint((last_t - first_t) * scenario.mocap.rate_hz).astype(int) + 1
    # (frames, 2): [is an outlier, was accepted] per frame fed to the bank.
    out["verdicts"] = np.array(verdicts, dtype=bool).reshape(-1, 2)
    return out


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


@pytest.fixture(scope="module", params=["filterpy", "compiled"])
def lab(request: pytest.FixtureRequest) -> Scenario:
    """The lab scenario with each filter backend: every behaviour here holds for both."""
    return with_overrides(load_scenario("lab_2drone"), {"filter.backend": request.param})


def test_estimate_error_below_raw_error_in_the_default_setting(lab: Scenario) -> None:
    # Hovering, the filter averages the noise (at lab_2drone's 100 Hz stream and process noise
    # to 0.85 of the raw error); flying, it also removes the latency lag (to about 0.1).
    for trajectory, ratio in ((hover, 0.9), (circles, 0.2)):
        r = fly(lab, trajectory, 4.0)
        assert rms(r["est_err"]) < ratio * rms(r["raw_err"]), trajectory.__name__
        assert np.max(r["yaw_err"]) < 0.01
        assert np.all(r["rejected"] <= 2) and np.all(r["reinits"] == 1)
    assert rms(r["raw_err"]) > 0.003  # 0.5 m/s times ~12 ms of latency
    assert rms(r["est_err"]) < 0.002
    # The heading crossed +-pi without a jump, and the yaw rate is tracked.
    assert np.median(r["rate_err"]) < 0.05


def test_thirty_percent_loss_and_a_half_second_occlusion(lab: Scenario) -> None:
    s = with_overrides(lab, {"mocap.loss_rate": 0.3})

    def occluded(f: Frame) -> bool:
        return f.body == "ardrone1" and 2.0 <= f.capture_time_s < 2.5

    r = fly(s, circles, 4.0, drop=occluded)
    t = r["t"]
    during = (t >= 2.0) & (t < 2.55)
    before = t < 2.0
    after = t > 2.8
    e = r["est_err"][:, 0]
    # 30 % loss alone: still millimetres.
    assert rms(e[before]) < 0.004 and rms(r["est_err"][:, 1]) < 0.004
    # Through the occlusion the error stays bounded (0.5 m/s^2 of centripetal acceleration
    # over 0.5 s of prediction gives a few centimetres) and inside the filter's own 3 sigma.
    assert np.max(e[during]) < 0.1
    assert np.all(e[during] < 3 * r["sigma"][during, 0] + 0.002)
    assert r["sigma"][during, 0].max() > 10 * r["sigma"][before, 0].max()
    assert r["age"][during, 0].max() > 0.45
    # And it recovers.
    assert rms(e[after]) < 0.004
    # Every frame missing between the first and the last one is counted as lost, the
    # occluded ones included.
    np.testing.assert_array_equal(r["frames"] + r["lost"], r["span"])
    assert r["lost"][0] > 60


def test_outliers_and_marker_swaps_are_rejected(lab: Scenario) -> None:
    s = with_overrides(
        lab, {"mocap.outlier_prob": 0.03, "mocap.outlier_jump_m": 0.2, "mocap.swap_prob": 0.02}
    )
    r = fly(s, circles, 4.0)
    assert np.max(r["est_err"]) < 0.005
    assert np.max(r["yaw_err"]) < 0.02
    outlier, accepted = r["verdicts"].T
    assert outlier.sum() > 25  # 5 % of 2 x 400 frames: about 40
    # Every jump of 0.2 m and every swap is far outside the gate; a few good frames may be
    # rejected too (0.1 % false alarms at the 0.999 gate).
    assert not np.any(outlier & accepted)
    assert np.sum(~outlier & ~accepted) <= 4
    assert r["rejected"].sum() == np.sum(~accepted)
    assert np.all(r["reinits"] == 1)


def test_reinitialise_after_a_long_loss_or_a_real_jump(lab: Scenario) -> None:
    bank = FilterBank.from_scenario(lab, bodies=["a"])
    q = quaternion_from_yaw(np.zeros(1))[0]

    def frame(t: float, x: float) -> Frame:
        return Frame("a", t, t + 0.01, np.array([x, 0.0, 1.0]), q)

    bank.update([frame(k / 120, 0.0) for k in range(60)])
    # One second without frames and the body is elsewhere: a fresh start there.
    bank.update([frame(1.5 + k / 120, 1.0) for k in range(10)])
    est = bank.estimate(1.6)
    assert est.reinits[0] == 2 and est.rejected[0] == 0
    assert abs(est.position_m[0, 0] - 1.0) < 0.01
    # A real jump without a gap: rejected REINIT_AFTER_REJECTIONS times, then taken.
    bank.update([frame(2.0 + k / 120, 2.0) for k in range(REINIT_AFTER_REJECTIONS + 3)])
    est = bank.estimate(2.1)
    assert est.rejected[0] == REINIT_AFTER_REJECTIONS and est.reinits[0] == 3
    assert abs(est.position_m[0, 0] - 2.0) < 0.01
    # Stale frames (older than the state) are ignored and counted.
    bank.update([frame(1.9, 5.0)])
    assert bank.estimate(2.1).stale[0] == 1


def test_reacquire_after_a_jump_keeps_the_velocity(lab: Scenario) -> None:
    """A body at 1 m/s whose pose jumps by 0.5 m (re-calibrated mocap): the filter re-acquires
    the new position after a run of rejections and does not forget that it moves."""
    bank = FilterBank.from_scenario(lab, bodies=["a"])
    q = quaternion_from_yaw(np.zeros(1))[0]
    frames = [
        Frame("a", t, t, np.array([t + (0.5 if t >= 1.0 else 0.0), 0.0, 1.0]), q)
        for t in np.arange(240) / 120
    ]
    bank.update(frames[:120])
    assert abs(bank.estimate(1.0).velocity_m_s[0, 0] - 1.0) < 0.02
    bank.update(frames[120 : 120 + REINIT_AFTER_REJECTIONS + 1])
    est = bank.estimate(frames[120 + REINIT_AFTER_REJECTIONS].capture_time_s)
    assert est.rejected[0] == REINIT_AFTER_REJECTIONS and est.reinits[0] == 2
    assert abs(est.velocity_m_s[0, 0] - 1.0) < 0.05
    bank.update(frames[120 + REINIT_AFTER_REJECTIONS + 1 :])
    est = bank.estimate(2.0)
    assert abs(est.position_m[0, 0] - 2.5) < 0.002 and est.rejected[0] == REINIT_AFTER_REJECTIONS


def test_estimate_before_any_frame_is_flagged_invalid(lab: Scenario) -> None:
    est = FilterBank.from_scenario(lab).estimate(0.0)
    assert not est.valid.any()
    assert np.all(np.isinf(est.age_s)) and np.all(np.isnan(est.position_m))
    assert est.position_m.shape == (2, 3) and est.covariance.shape == (2, 8, 8)
    with pytest.raises(ValueError, match="unknown body 'x'"):
        FilterBank.from_scenario(lab).update(
            [Frame("x", 0.0, 0.0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))]
        )


def test_latency_compensation_predicts_to_now(lab: Scenario) -> None:
    """A 100 ms latency on a body at 1 m/s: the estimate at t_now is where it is, not was."""
    s = with_overrides(lab, {"mocap.latency_s": 0.1, "mocap.jitter_s": 0.0, "filter.model": "cv"})

    def line(t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([[-1.5 + 1.0 * t, 0.0, 1.0], [0.0, 0.0, 1.0]]), np.zeros(2)

    r = fly(s, line, 2.0)
    assert rms(r["raw_err"][:, 0]) > 0.09
    assert rms(r["est_err"][:, 0]) < 0.003


def test_constant_acceleration_model_follows_acceleration_better(lab: Scenario) -> None:
    def accelerating(t: float) -> tuple[np.ndarray, np.ndarray]:
        x = -1.5 + 0.5 * 0.8 * t**2
        return np.array([[x, 0.0, 1.0], [0.0, 0.0, 1.0]]), np.zeros(2)

    s = with_overrides(lab, {"mocap.latency_s": 0.05})
    cv = fly(s, accelerating, 2.5)
    ca = fly(with_overrides(s, {"filter.model": "ca"}), accelerating, 2.5)
    # The constant-velocity filter lags behind (and extrapolates the latency without the
    # acceleration); the constant-acceleration filter has no such bias.
    lag_cv = np.mean(cv["est_vec"][:, 0, 0])
    lag_ca = np.mean(ca["est_vec"][:, 0, 0])
    assert lag_cv < -0.001
    assert abs(lag_ca) < 0.3 * abs(lag_cv)


def test_same_seed_same_estimates(lab: Scenario) -> None:
    s = with_overrides(lab, {"mocap.loss_rate": 0.2, "mocap.outlier_prob": 0.02})
    a = fly(s, circles, 1.5)
    b = fly(s, circles, 1.5)
    c = fly(with_overrides(s, {"seed": 8}), circles, 1.5)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["est_err"], c["est_err"])


def test_filterpy_path_equals_the_vectorised_path(lab: Scenario) -> None:
    """The numpy batch step used in the benchmark does the same arithmetic as filterpy."""
    for model in ("cv", "ca"):
        s = with_overrides(lab, {"filter.model": model, "mocap.outlier_prob": 0.05})
        emu = MocapEmulator.from_scenario(s)
        bank = FilterBank.from_scenario(s)
        nm = NoiseModel.from_sections(s.filter, s.mocap)
        kin = Kinematics(nm.order, nm.q)
        x = P = None
        t_prev = 0.0
        accepted = 0
        for t in emu.capture_times(1.0):
            pos, yaw = circles(t)
            batch = emu.capture(t, pos, quaternion_from_yaw(yaw))
            if len(batch) != 2:
                continue
            order = np.argsort(batch.body_index)
            batch = batch.select(order)
            bank.update(batch)
            if x is None:
                states = [bank.state(b) for b in bank.bodies]
                x = np.stack([st[1] for st in states])
                P = np.stack([st[2] for st in states])
            else:
                z = np.column_stack([batch.position_m, [f.yaw_rad for f in batch.frames()]])
                x, P, _, ok = batch_step(
                    kin, x, P, np.full(2, t - t_prev), z, np.diag(nm.r), nm.gate_chi2
                )
                accepted += int(ok.sum())
                for i, b in enumerate(bank.bodies):
                    _, xb, Pb = bank.state(b)
                    np.testing.assert_allclose(x[i], xb, rtol=1e-9, atol=1e-12)
                    np.testing.assert_allclose(P[i], Pb, rtol=1e-9, atol=1e-15)
            t_prev = t
        assert accepted > 150
