"""Identification: the simulated drone's step responses against tum_ardrone's model, the
scenario's own (non-default) response parameters recovered, limits respected, the fit itself
on synthetic series, and the ``testbed identify`` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from scenarios import load_scenario, with_overrides
from testbed.cli import main
from testbed.commands.identify import scenario_targets
from testbed.identification.model import (
    REFERENCE,
    FitError,
    fit_axes,
    fit_first_order,
    inputs_from_command,
    responses_from_state,
    simulate_first_order,
)
from testbed.identification.stepflight import DOUBLETS, fly_axis


def _fit(flight):
    fits = fit_axes(
        flight.t_s,
        inputs_from_command(flight.command, flight.euler_rad),
        responses_from_state(flight.euler_rad, flight.body_rates_rad_s, flight.velocity_m_s),
        windows={flight.axis: flight.window_s},
        delay_s=None,
    )
    return fits[flight.axis]


@pytest.fixture(scope="module")
def lab():
    return load_scenario("lab_2drone")


@pytest.fixture(scope="module")
def flights(lab):
    return {axis: fly_axis(lab, axis) for axis in DOUBLETS}


@pytest.mark.parametrize("axis", list(DOUBLETS))
def test_step_response_matches_tum_ardrone_within_25pct(flights, axis: str) -> None:
    fit = _fit(flights[axis])
    ref = REFERENCE[axis]
    assert fit.tau_s == pytest.approx(ref.tau_s, rel=0.25)
    assert fit.gain == pytest.approx(ref.gain, rel=0.25)
    assert fit.r2 > 0.99


@pytest.mark.parametrize("axis", list(DOUBLETS))
def test_step_response_is_the_scenarios_within_10pct(lab, flights, axis: str) -> None:
    tau, gain = scenario_targets(lab)[axis]
    fit = _fit(flights[axis])
    assert fit.tau_s == pytest.approx(tau, rel=0.10)
    assert fit.gain == pytest.approx(gain, rel=0.10)


def test_limits_respected(lab, flights) -> None:
    d = lab.drone
    tilt = max(np.abs(flights[a].euler_rad[:, :2]).max() for a in ("roll", "pitch"))
    assert tilt <= math.radians(d.euler_angle_max_deg) * 1.05
    assert np.abs(flights["vz"].velocity_m_s[:, 2]).max() <= d.control_vz_max_m_s * 1.02
    yaw_rate = np.abs(flights["yaw_rate"].body_rates_rad_s[:, 2]).max()
    assert yaw_rate <= math.radians(d.control_yaw_deg_s) * 1.02
    # and the full command does reach them
    assert tilt > math.radians(d.euler_angle_max_deg) * 0.95
    assert yaw_rate > math.radians(d.control_yaw_deg_s) * 0.95


@pytest.mark.parametrize(
    ("axis", "overrides", "key"),
    [
        ("pitch", {"drone.tilt_tau_s": 0.25, "drone.euler_angle_max_deg": 8.0}, "tilt"),
        ("vz", {"drone.vz_tau_s": 0.8, "drone.control_vz_max_m_s": 0.5}, "vz"),
        ("yaw_rate", {"drone.yaw_rate_tau_s": 0.08, "drone.control_yaw_deg_s": 60.0}, "yaw"),
    ],
)
def test_non_default_response_is_what_the_drone_does(lab, axis, overrides, key) -> None:
    s = with_overrides(lab, overrides)
    tau, gain = scenario_targets(s)[axis]
    fit = _fit(fly_axis(s, axis))
    assert fit.tau_s == pytest.approx(tau, rel=0.10), key
    assert fit.gain == pytest.approx(gain, rel=0.10), key


def test_fit_recovers_a_known_first_order_model() -> None:
    t = np.arange(0.0, 6.0, 0.01)
    u = np.where((t > 1.0) & (t < 3.5), 1.0, np.where(t >= 3.5, -0.5, 0.0))
    y = simulate_first_order(t, u, tau_s=0.4, gain=2.5, delay_s=0.12)
    y = y + np.random.default_rng(0).normal(0.0, 0.01, len(t))
    fit = fit_first_order(t, u, y, delay_s=None)
    assert fit.tau_s == pytest.approx(0.4, rel=0.03)
    assert fit.gain == pytest.approx(2.5, rel=0.02)
    assert fit.delay_s == pytest.approx(0.12, abs=0.011)
    # irregular sampling (a bag) gives the same answer
    keep = np.sort(np.random.default_rng(1).choice(len(t), 450, replace=False))
    again = fit_first_order(t[keep], u[keep], y[keep], delay_s=0.12)
    assert again.tau_s == pytest.approx(0.4, rel=0.06)


def test_fit_refuses_what_it_cannot_fit() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(FitError, match="zero throughout"):
        fit_first_order(t, np.zeros_like(t), t)
    with pytest.raises(FitError, match="equal length"):
        fit_first_order(t, t[:-1], t)
    with pytest.raises(FitError, match="increasing"):
        fit_first_order(t[::-1], t, t)


def test_identify_command_writes_summary_and_plots(tmp_path, capsys) -> None:
    out = tmp_path / "id"
    assert main(["identify", "--axes", "yaw_rate,vz", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert set(summary["axes"]) == {"yaw_rate", "vz"}
    yaw = summary["axes"]["yaw_rate"]
    for key in ("tau_s", "gain", "delay_s", "tau_ratio", "gain_ratio", "within_25pct"):
        assert key in yaw
    assert yaw["reference"]["tau_s"] == pytest.approx(0.04)
    assert yaw["tau_ratio"] == pytest.approx(yaw["tau_s"] / 0.04)
    assert (out / "yaw_rate.png").stat().st_size > 10_000
    assert (out / "flights.npz").exists() and (out / "scenario.toml").exists()
    assert "yaw_rate" in capsys.readouterr().out


def test_identify_refuses_unknown_axes(tmp_path, capsys) -> None:
    assert main(["identify", "--axes", "spin", "--out", str(tmp_path / "x")]) == 2
    assert "--axes" in capsys.readouterr().err
