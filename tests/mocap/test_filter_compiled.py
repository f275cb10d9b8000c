"""``[filter] backend = "compiled"``: the numba kernels give filterpy's results, frame by frame.

Long streams of three bodies with every case the filter handles: random loss, arrival jitter
larger than the frame interval (out-of-order, hence stale, frames), outliers the gate
rejects, gaps longer than ``reinit_after_s`` (re-initialisation), real jumps (a run of
rejections, then re-acquisition), headings crossing +-pi and tilted quaternions. Both
models. Every estimate (state and covariance), every full filter state, every NIS and
counter must equal filterpy's within 1e-9, and every gating decision must be the same.
"""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from mocap import Estimate, FilterBank, Frame, FrameBatch, quaternion_from_yaw
from mocap.frames import quantize_time, quaternion_from_rotvec, quaternion_multiply, wrap_angle
from scenarios import ScenarioError, load_scenario, with_overrides

RATE_HZ = 120
CONTROL_HZ = 48
NAMES = ("a", "b", "c")
RTOL = 1e-9


def _stream(seconds: float, seed: int) -> list[tuple[float, FrameBatch]]:
    """(control time, frames arrived since the previous control tick) for the three bodies.

    Per body: 0.5 mm and 2 mrad noise, 10 % random loss, 3 % outliers 0.3 m off, arrival
    10 ms plus exponential jitter of 6 ms mean after capture (frames overtake each other);
    body a loses 0.7 s of frames at 5 s and jumps 0.5 m at 15 s, body b jumps 0.5 m at 8 s and
    loses 0.8 s at 12 s, body c spins (yaw rate 3 rad/s) on a wider circle.
    """
    rng = np.random.default_rng(seed)
    t = quantize_time(np.arange(int(seconds * RATE_HZ)) / RATE_HZ)
    w = np.array([1.0, -1.3, 0.7])
    radius = np.array([0.5, 0.4, 1.0])
    centre = np.array([[-0.8, 0.0, 1.0], [0.8, 0.0, 0.8], [0.0, 1.0, 1.2]])
    ang = t[:, None] * w[None, :]
    pos = centre[None] + radius[None, :, None] * np.stack(
        [np.cos(ang), np.sin(ang), 0.1 * np.sin(2 * ang)], axis=-1
    )
    yaw = wrap_angle(ang + np.pi / 2 * np.sign(w))
    yaw[:, 2] = wrap_angle(3.0 * t)
    pos[t >= 15.0, 0, 0] += 0.5
    pos[t >= 8.0, 1, 1] += 0.5
    pos += rng.normal(0.0, 0.0005, pos.shape)
    yaw += rng.normal(0.0, 0.002, yaw.shape)
    outlier = rng.random(yaw.shape) < 0.03
    pos[outlier] += rng.choice([-0.3, 0.3], size=(int(outlier.sum()), 3))
    tilt = rng.normal(0.0, 0.05, (*yaw.shape, 3))
    tilt[..., 2] = 0.0
    quat = quaternion_multiply(
        quaternion_from_yaw(yaw.ravel()), quaternion_from_rotvec(tilt.reshape(-1, 3))
    ).reshape(*yaw.shape, 4)
    keep = rng.random(yaw.shape) >= 0.1
    keep[(t >= 5.0) & (t < 5.7), 0] = False
    keep[(t >= 12.0) & (t < 12.8), 1] = False
    arrival = quantize_time(t[:, None] + 0.010 + rng.exponential(0.006, yaw.shape))
    k, body = np.nonzero(keep)
    order = np.lexsort((body, t[k], arrival[k, body]))
    k, body = k[order], body[order]
    arr = arrival[k, body]
    out = []
    # Whole nanoseconds: the filterpy path caches F(dt) and Q(dt) by dt rounded to 1 ns, so
    # off the ns grid its estimate is that of a dt up to 0.5 ns away (0.3 nm at 0.6 m/s).
    ticks = quantize_time(np.arange(1, int(seconds * CONTROL_HZ)) / CONTROL_HZ)
    edges = np.searchsorted(arr, ticks, side="right")
    start = 0
    for tc, stop in zip(ticks, edges, strict=True):
        s = slice(start, stop)
        out.append(
            (
                float(tc),
                FrameBatch(
                    NAMES,
                    body[s].astype(np.int64),
                    t[k[s]],
                    arr[s],
                    pos[k[s], body[s]],
                    quat[k[s], body[s]],
                ),
            )
        )
        start = stop
    return out


def _banks(model: str) -> dict[str, FilterBank]:
    s = with_overrides(load_scenario("lab_2drone"), {"filter.model": model})
    # The banks' body order differs from the stream's: the remapping is exercised too.
    bodies = list(reversed(NAMES))
    banks = {
        b: FilterBank.from_scenario(with_overrides(s, {"filter.backend": b}), bodies=bodies)
        for b in ("filterpy", "compiled")
    }
    for bank in banks.values():
        bank.record_innovations()
    return banks


def _assert_state_close(xb: np.ndarray, Pb: np.ndarray, xa: np.ndarray, Pa: np.ndarray) -> None:
    """(..., d) states and (..., d, d) covariances equal within RTOL of the value or of sigma.

    Elementwise relative error alone fails on a component that crosses zero (an
    acceleration of 1e-6 differing by 1e-13), so the scale of each difference is the value
    or its standard deviation, whichever is larger: the covariance entry (i, j) relative to
    sigma_i sigma_j, the state component i relative to sigma_i.
    """
    sigma = np.sqrt(np.diagonal(Pa, axis1=-2, axis2=-1))
    np.testing.assert_array_less(np.abs(xb - xa), RTOL * np.maximum(np.abs(xa), sigma) + 1e-300)
    np.testing.assert_array_less(
        np.abs(Pb - Pa),
        RTOL * np.maximum(np.abs(Pa), sigma[..., :, None] * sigma[..., None, :]) + 1e-300,
    )


def _assert_estimates_equal(a: Estimate, b: Estimate) -> None:
    assert a.bodies == b.bodies and a.t_s == b.t_s
    np.testing.assert_array_equal(a.valid, b.valid)
    v = a.valid

    def vec(e: Estimate) -> np.ndarray:
        """[x, y, z, yaw, vx, vy, vz, yaw_rate] (k, 8) of the valid bodies."""
        return np.column_stack([e.position_m, e.yaw_rad, e.velocity_m_s, e.yaw_rate_rad_s])[v]

    xa, xb = vec(a), vec(b)
    # Both wrapped to [-pi, pi); compared as angles so that -pi and pi - 1e-16 agree.
    xb[:, 3] = xa[:, 3] + wrap_angle(xb[:, 3] - xa[:, 3])
    _assert_state_close(xb, b.covariance[v], xa, a.covariance[v])
    assert np.all(b.yaw_rad[v] >= -np.pi) and np.all(b.yaw_rad[v] < np.pi)
    np.testing.assert_allclose(b.age_s, a.age_s, rtol=RTOL, atol=1e-12)
    assert np.all(np.isnan(b.position_m[~v])) and np.all(np.isnan(b.covariance[~v]))
    for name in ("frames", "lost", "rejected", "stale", "reinits"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
        assert getattr(b, name).dtype == np.int64


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_compiled_backend_equals_filterpy_on_long_streams(model: str) -> None:
    banks = _banks(model)
    fp, cp = banks["filterpy"], banks["compiled"]
    assert cp.model.backend == "compiled"
    d = cp.model.dim_x
    for k, (t, batch) in enumerate(_stream(20.0, seed=7)):
        assert fp.update(batch) == cp.update(batch)
        _assert_estimates_equal(fp.estimate(t + 0.004_000_001), cp.estimate(t + 0.004_000_001))
        if k % 10 == 0:
            # Before the state time: reported at the state time, as filterpy's path does.
            _assert_estimates_equal(fp.estimate(t - 0.05), cp.estimate(t - 0.05))
        for body in NAMES:
            (ta, xa, Pa), (tb, xb, Pb) = fp.state(body), cp.state(body)
            assert xb.shape == (d,) and Pb.shape == (d, d)
            np.testing.assert_array_equal(tb, ta)
            _assert_state_close(xb, Pb, xa, Pa)
    ia, ib = fp.innovations, cp.innovations
    assert ia is not None and ib is not None and len(ia) == len(ib) > 6000
    assert [(i.body_index, i.capture_time_s, i.accepted) for i in ia] == [
        (i.body_index, i.capture_time_s, i.accepted) for i in ib
    ]
    nis = np.array([(i.nis, j.nis) for i, j in zip(ia, ib, strict=True)])
    np.testing.assert_allclose(nis[:, 1], nis[:, 0], rtol=RTOL, equal_nan=True)
    # The streams did exercise every path, on every body.
    est = cp.estimate(20.0)
    assert np.all(est.rejected > 30) and np.all(est.lost > 150) and np.all(est.stale > 5)
    by_body = dict(zip(est.bodies, est.reinits.tolist(), strict=True))
    # a and b: the first frame, one gap and one re-acquisition each.
    assert by_body["a"] >= 3 and by_body["b"] >= 3 and by_body["c"] >= 1
    yaws = np.array([st[1][3] for st in (cp.state(b) for b in NAMES)])
    assert np.all(np.abs(yaws) <= np.pi)


def test_compiled_backend_before_any_frame_and_with_frame_lists() -> None:
    s = with_overrides(load_scenario("lab_2drone"), {"filter.backend": "compiled"})
    bank = FilterBank.from_scenario(s)
    est = bank.estimate(0.0)
    assert not est.valid.any() and np.all(np.isinf(est.age_s))
    assert np.all(np.isnan(est.position_m)) and est.covariance.shape == (2, 8, 8)
    t_state, x, P = bank.state("ardrone1")
    assert np.isnan(t_state) and np.all(np.isnan(x)) and np.all(np.isnan(P))
    assert bank.update(FrameBatch.empty(bank.bodies)) == 0
    q = quaternion_from_yaw(np.array([np.pi - 1e-3]))[0]
    frames = [
        Frame("ardrone2", k / 120, k / 120 + 0.01, np.array([0.1, 0.2, 1.0]), q) for k in range(3)
    ]
    assert bank.update(frames) == 3
    est = bank.estimate(3 / 120)
    assert est.valid.tolist() == [False, True] and est.frames.tolist() == [0, 3]
    assert est.reinits.tolist() == [0, 1]
    np.testing.assert_allclose(est.position_m[1], [0.1, 0.2, 1.0], atol=1e-6)
    assert abs(wrap_angle(est.yaw_rad[1] - (np.pi - 1e-3))) < 1e-6
    with pytest.raises(ValueError, match="unknown body 'x'"):
        bank.update([Frame("x", 0.0, 0.0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))])
    # A malformed batch (index past the bodies) is refused before any frame is applied.
    bad = FrameBatch(
        bank.bodies,
        np.array([0, 2]),
        np.array([1.0, 1.0]),
        np.array([1.0, 1.0]),
        np.zeros((2, 3)),
        np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
    )
    with pytest.raises(ValueError, match="frame 1 of the batch: body index 2"):
        bank.update(bad)
    assert bank.estimate(1.0).frames.tolist() == [0, 3]
    # Estimates go to the bag writer's process pickled; the bank pickles as filterpy's does.
    est = pickle.loads(pickle.dumps(bank.estimate(1.0)))
    assert isinstance(est, Estimate) and est.frames.tolist() == [0, 3]
    with pytest.raises(dataclasses.FrozenInstanceError):
        est.t_s = 2.0  # type: ignore[misc]
    copy = pickle.loads(pickle.dumps(bank))
    assert copy.update([Frame("ardrone1", 1.0, 1.0, np.zeros(3), q)]) == 1
    assert copy.estimate(1.0).frames.tolist() == [1, 3]
    assert bank.estimate(1.0).frames.tolist() == [0, 3]


def test_compiled_is_an_accepted_backend_name() -> None:
    s = with_overrides(load_scenario("paper_sim_3uav"), {"filter.backend": "compiled"})
    assert s.filter.backend == "compiled"
    # filterpy is the section's default; the lab scenarios fly the compiled bank.
    assert load_scenario("paper_sim_3uav").filter.backend == "filterpy"
    assert load_scenario("lab_2drone").filter.backend == "compiled"
    with pytest.raises(ScenarioError, match="backend"):
        with_overrides(s, {"filter.backend": "numba"})
