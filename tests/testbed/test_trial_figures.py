"""The trial's flight figures on a hand-made flight log (mission only, take-off and landing out)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from testbed.trial.figures import MissionSpan, flight_figures, tilt_deg


def test_tilt_of_known_rotations() -> None:
    q = Rotation.from_euler("xyz", [[0, 0, 0], [10, 0, 0], [0, -12, 30], [3, 4, 90]], degrees=True)
    got = tilt_deg(q.as_quat())  # scipy's quaternions are x, y, z, w
    z_axis = q.apply([0.0, 0.0, 1.0])
    want = np.degrees(np.arccos(z_axis[:, 2]))
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert got[1] == pytest.approx(10.0) and got[2] == pytest.approx(12.0)


def test_figures_count_the_mission_only() -> None:
    t = np.arange(0.0, 10.0, 0.02)
    k = len(t)
    ref = np.zeros((k, 2, 3))
    ref[:, :, 2] = 1.0
    true = ref.copy()
    # Drone 0 flies 1 m east at 1 m/s from t = 4 s; its truth follows 0.1 s late.
    ref[:, 0, 0] = np.clip(t - 4.0, 0.0, 1.0)
    true[:, 0, 0] = np.clip(t - 4.1, 0.0, 1.0)
    moving = (t >= 4.0) & (t < 5.1)
    # Take-off (t < 2) and landing (t >= 8): far off the reference, a fast descent, big tilts.
    true[t < 2.0, :, 2] = 0.0
    true[t >= 8.0, :, 2] = (1.0 - 3.0 * (t[t >= 8.0] - 8.0))[:, None]
    tilt = np.where((t < 2.0) | (t >= 8.0), 40.0, 2.0)[:, None] * np.ones((1, 2))
    tilt[moving, 0] = 9.0
    fig = flight_figures(t, true, ref, MissionSpan(2.0, 8.0), settled_rmse_m=0.01, tilt=tilt)
    inside = (t >= 2.0) & (t < 8.0)
    err = np.abs(true[inside, 0, 0] - ref[inside, 0, 0])
    assert err.max() == pytest.approx(0.1)
    want = math.sqrt(np.sum(err**2) / (2 * int(inside.sum())))
    assert fig["tracking_rmse_flight_m"] == pytest.approx(want)
    assert fig["tracking_rmse_settled_m"] == 0.01
    assert fig["max_tilt_deg"] == 9.0
    assert fig["max_speed_m_s"] == pytest.approx(1.0)
    assert fig["max_climb_m_s"] == pytest.approx(0.0)


def test_no_mission_no_figures() -> None:
    t = np.arange(0.0, 1.0, 0.02)
    z = np.zeros((len(t), 1, 3))
    fig = flight_figures(t, z, z, MissionSpan(), settled_rmse_m=math.nan)
    assert all(math.isnan(v) for v in fig.values())
