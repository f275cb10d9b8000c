"""``[filter] backend = "numpy"``: the written-out predict and update give filterpy's results."""

from __future__ import annotations

import numpy as np
import pytest

from mocap import FilterBank, MocapEmulator, quaternion_from_yaw
from mocap.frames import wrap_angle
from scenarios import ScenarioError, load_scenario, with_overrides


def _circles(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Two bodies on 0.5 m circles at 1 rad/s, headings crossing +-pi."""
    w = np.array([1.0, -1.0])
    centre = np.array([[-0.8, 0.0, 1.0], [0.8, 0.0, 0.8]])
    pos = centre + 0.5 * np.column_stack([np.cos(w * t), np.sin(w * t), np.zeros(2)])
    return pos, wrap_angle(w * t + np.pi / 2 * w)


@pytest.mark.parametrize(
    "effects",
    [
        {},
        # Loss, occlusion, jumps and swaps: gate rejections, re-acquisitions, re-inits.
        {
            "mocap.loss_rate": 0.1,
            "mocap.occlusion_rate": 0.05,
            "mocap.outlier_prob": 0.05,
            "mocap.swap_prob": 0.02,
            "mocap.jitter_s": 0.004,
            "filter.model": "ca",
        },
    ],
)
def test_numpy_backend_equals_filterpy(effects) -> None:
    s = with_overrides(load_scenario("lab_2drone"), effects)
    banks = {
        b: FilterBank.from_scenario(with_overrides(s, {"filter.backend": b}))
        for b in ("filterpy", "numpy")
    }
    assert banks["filterpy"].model.backend == "filterpy"
    assert banks["numpy"].model.backend == "numpy"
    for bank in banks.values():
        bank.record_innovations()
    emu = MocapEmulator.from_scenario(s)
    for k in range(int(6.0 * s.mocap.rate_hz)):
        t = k / s.mocap.rate_hz
        pos, yaw = _circles(t)
        emu.capture(t, pos, quaternion_from_yaw(yaw))
        frames = emu.arrived(t)
        accepted = [bank.update(frames) for bank in banks.values()]
        assert accepted[0] == accepted[1]
        if k % 3 == 0:
            a, b = (bank.estimate(t + 0.004) for bank in banks.values())
            assert np.array_equal(a.valid, b.valid)
            np.testing.assert_allclose(b.position_m, a.position_m, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.velocity_m_s, a.velocity_m_s, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.yaw_rad, a.yaw_rad, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-12, atol=1e-18)
            for name in ("frames", "lost", "rejected", "stale", "reinits"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
    fp, npy = banks["filterpy"].innovations, banks["numpy"].innovations
    assert fp is not None and npy is not None and len(fp) == len(npy) > 1000
    nis = np.array([(i.nis, j.nis) for i, j in zip(fp, npy, strict=True)])
    np.testing.assert_allclose(nis[:, 1], nis[:, 0], rtol=1e-9, equal_nan=True)
    assert [i.accepted for i in fp] == [j.accepted for j in npy]
    if effects:
        est = banks["numpy"].estimate(6.0)
        assert est.rejected.sum() > 0 and est.lost.sum() > 0


def test_unknown_backend_is_refused() -> None:
    with pytest.raises(ScenarioError, match="backend"):
        with_overrides(load_scenario("lab_2drone"), {"filter.backend": "scipy"})
