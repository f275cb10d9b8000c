"""Filter consistency over Monte Carlo runs: NEES and NIS inside their chi-square bounds.

Each of M bodies is one Monte Carlo run: its truth follows the filter's own motion model
(white noise on the highest derivative, integrated here in fine steps, independently of the
filter's discretisation), the emulator measures it with its default noise, 25 % of frames are
lost (irregular intervals) and the bank runs with its defaults resolved from the emulator's.
Bar-Shalom's test: at each time, the run-averaged NEES times M is chi-square with M dim_x
degrees of freedom; the share of times inside the two-sided 95 % interval must be near 95 %.
"""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest
from scipy.stats import chi2

from mocap import FilterBank, MocapEmulator, mocap_rng, quaternion_from_yaw
from mocap.filters import NoiseModel
from mocap.frames import wrap_angle
from scenarios.sensing import Filter, Mocap
from scenarios.vehicle import Box

M = 40
DURATION_S = 3.0
SUBSTEPS = 10
BIG = Box(min_m=(-1e3, -1e3, -1e3), max_m=(1e3, 1e3, 1e3))


def truth(model: NoiseModel, rate_hz: int, ticks: int, rng: np.random.Generator) -> np.ndarray:
    """(ticks, M, 4, order) true [x, y, z, yaw] and their derivatives at the capture ticks.

    White noise of spectral density q on derivative order-1, as piecewise-constant steps of
    variance q / h over SUBSTEPS substeps of h per frame; the start drawn from the filter's P0.
    """
    m = model.order
    h = 1.0 / rate_hz / SUBSTEPS
    phi = np.array(
        [[h ** (j - i) / factorial(j - i) if j >= i else 0.0 for j in range(m)] for i in range(m)]
    )
    g = np.array([h ** (m - i) / factorial(m - i) for i in range(m)])
    std0 = np.sqrt(model.p0.reshape(m, 4).T)  # (4 axes, m)
    s = rng.standard_normal((M, 4, m)) * std0
    s[:, :3, 0] += rng.uniform(-1, 1, (M, 3))
    out = np.empty((ticks, M, 4, m))
    for k in range(ticks):
        out[k] = s
        for _ in range(SUBSTEPS):
            w = rng.standard_normal((M, 4)) * np.sqrt(model.q / h)
            s = s @ phi.T + w[..., None] * g
    return out


@pytest.mark.parametrize("backend", ["filterpy", "compiled"])
@pytest.mark.parametrize("kind", ["cv", "ca"])
def test_nees_and_nis_inside_chi_square_bounds(kind: str, backend: str) -> None:
    mocap = Mocap(loss_rate=0.25)
    filt = Filter(model=kind, backend=backend)
    model = NoiseModel.from_sections(filt, mocap)
    bodies = [f"b{i}" for i in range(M)]
    emu = MocapEmulator(mocap, bodies, BIG, mocap_rng(11))
    bank = FilterBank(bodies, model)
    bank.record_innovations()
    times = emu.capture_times(DURATION_S)
    x_true = truth(model, mocap.rate_hz, len(times), np.random.default_rng(12))
    nees_rows = []
    nis_rows = []
    for k, t in enumerate(times):
        pos = x_true[k, :, :3, 0]
        yaw = wrap_angle(x_true[k, :, 3, 0])
        emu.capture(t, pos, quaternion_from_yaw(yaw))
        assert bank.innovations is not None
        start = len(bank.innovations)
        bank.update(emu.arrived(np.inf))
        est = bank.estimate(t)
        if k < 3:
            continue
        assert est.valid.all()
        # The 8 estimated quantities [x, y, z, yaw, vx, vy, vz, yaw_rate].
        ref = np.concatenate([x_true[k, :, :, 0], x_true[k, :, :, 1]], axis=1)
        got = np.concatenate(
            [est.position_m, est.yaw_rad[:, None], est.velocity_m_s, est.yaw_rate_rad_s[:, None]],
            axis=1,
        )
        e = ref - got
        e[:, 3] = wrap_angle(e[:, 3])
        nees_rows.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.covariance), e))
        nis = [i.nis for i in bank.innovations[start:] if np.isfinite(i.nis)]
        nis_rows.append((sum(nis), len(nis)))
    nees = np.array(nees_rows)  # (times, M)
    dim = 8
    lo, hi = chi2.ppf([0.025, 0.975], dim * M) / M
    mean_t = nees.mean(axis=1)
    inside = np.mean((mean_t >= lo) & (mean_t <= hi))
    assert inside > 0.85, (inside, mean_t.mean())
    # Over everything, the average NEES is the dimension (within 10 %).
    assert abs(nees.mean() / dim - 1) < 0.1, nees.mean()
    nis_inside = [
        chi2.ppf(0.025, 4 * c) <= s_ <= chi2.ppf(0.975, 4 * c) for s_, c in nis_rows if c > 0
    ]
    assert np.mean(nis_inside) > 0.85
    all_nis = np.array([i.nis for i in bank.innovations if np.isfinite(i.nis)])
    assert abs(all_nis.mean() / 4 - 1) < 0.05, all_nis.mean()
    # Irregular intervals: a quarter of the frames never came, and the bank counted them.
    lost = est.lost.sum() / (len(times) * M)
    assert 0.2 < lost < 0.3
    # The gate at chi-square 0.999 rejects about 0.1 % of the good frames.
    assert est.rejected.sum() < 0.005 * est.frames.sum()
