"""PD design: pole placement by hand, refusal of infeasible specs, margins under sampling and latency."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from controllers import InfeasibleSpecError, design_scenario, discretise, place_pd
from controllers.batch import phase_margins, simulate_steps, step_metrics
from controllers.design import design_axis, discrete_plants, zeta_from_overshoot
from controllers.loop import (
    Gains,
    closed_loop,
    continuous_closed_loop,
    continuous_loop_transfer,
    loop_transfer,
)
from controllers.plant import AxisPlant, axis_plants
from scenarios import load_scenario, with_overrides
from scenarios.control import Spec

# python-control says when it falls back to frequency-response margins for sampled loops.
pytestmark = pytest.mark.filterwarnings(
    "ignore:stability_margins:UserWarning", "ignore::scipy.signal.BadCoefficients"
)


def double_integrator(gain: float) -> AxisPlant:
    """x'' = gain u; states (v, x), outputs (x, v)."""
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    B = np.array([gain, 0.0])
    C = np.array([[0.0, 1.0], [1.0, 0.0]])
    return AxisPlant("z", A, B, C, "m")


@pytest.fixture(scope="module")
def lab():
    return load_scenario("lab_2drone")


def test_zeta_from_overshoot_matches_the_second_order_formula():
    # 10 % overshoot: zeta = -ln 0.1 / sqrt(pi^2 + ln^2 0.1) = 0.5912
    assert zeta_from_overshoot(10.0) == pytest.approx(0.59116, abs=1e-4)
    assert zeta_from_overshoot(0.0) == 1.0


def test_pole_placement_on_a_double_integrator_is_the_textbook_one():
    K, zeta, wn = 2.5, 0.6, 2.0
    g = place_pd(double_integrator(K), zeta, wn)
    assert g.kp == pytest.approx(wn**2 / K)
    assert g.kd == pytest.approx(2 * zeta * wn / K)
    poles = np.sort_complex(control.poles(continuous_closed_loop(double_integrator(K), g)))
    expected = np.sort_complex(np.roots([1, 2 * zeta * wn, wn**2]))
    np.testing.assert_allclose(poles, expected, atol=1e-9)


def test_pole_placement_with_the_attitude_lag_puts_the_pair_and_the_third_pole_by_hand(lab):
    p = axis_plants(lab)["xy"]
    zeta, wn = 0.6, 1.5
    g = place_pd(p, zeta, wn)
    poles = control.poles(continuous_closed_loop(p, g))
    s0 = complex(-zeta * wn, wn * math.sqrt(1 - zeta**2))
    assert np.min(np.abs(poles - s0)) < 1e-8
    # Sum of the roots of tau s^3 + (1 + tau c) s^2 + ...: -(1/tau + c) = 2 Re(s0) + s3.
    d = lab.drone
    s3 = -(1 / d.tilt_tau_s + d.linear_drag_per_s) + 2 * zeta * wn
    assert np.min(np.abs(poles - s3)) < 1e-8
    # kd, kp from the characteristic polynomial by hand: K (kd s + kp) = -(den) at s0.
    K = 9.81 * math.radians(d.euler_angle_max_deg) / d.tilt_tau_s
    den = d.tilt_tau_s * 0 + (s0 + 1 / d.tilt_tau_s) * (s0 + d.linear_drag_per_s) * s0
    rhs = -den / K
    assert g.kd == pytest.approx(rhs.imag / s0.imag)
    assert g.kp == pytest.approx(rhs.real - g.kd * s0.real)


def test_design_meets_its_spec_on_a_simple_plant():
    p = double_integrator(2.0)
    spec = Spec(overshoot_pct=8.0, settling_s=3.0, phase_margin_deg=40.0, saturation=1.0, step=0.25)
    d = design_axis("z", p, discretise(p, 50.0, 0.0), spec, filter_tau_s=0.0)
    pred = d.prediction.as_dict()
    assert pred["overshoot_pct"] == pytest.approx(8.0, abs=1.0)
    assert pred["settling_s"] <= 3.0 + 1e-9
    assert pred["phase_margin_deg"] >= 40.0
    assert pred["peak_command"] <= 1.0
    # Close to the continuous placement: sampling at 50 Hz barely moves a 3 s design.
    assert d.gains.kp == pytest.approx(d.placement.kp, rel=0.25)


def test_the_lab_design_predicts_the_spec_and_tum_gains_give_ten_percent(lab):
    d = design_scenario(lab, axes=("xy",))
    pred = d.predicted()["xy"]
    assert pred["overshoot_pct"] == pytest.approx(lab.controller.spec_xy.overshoot_pct, abs=1.0)
    assert pred["settling_s"] <= lab.controller.spec_xy.settling_s
    assert pred["peak_command"] <= 1.0
    assert set(d.overrides()) == {"controller.kp_xy", "controller.kd_xy"}
    # The model reproduces tum_ardrone's hand tuning: Kp 0.5, Kd 0.35 give about 10 %.
    p = discrete_plants(lab)["xy"]
    b = simulate_steps(p, np.array([0.5]), np.array([0.35]), filter_tau_s=0.05, duration_s=15)
    assert step_metrics(b, 1.0).overshoot_pct[0] == pytest.approx(10.0, abs=1.5)


def test_predicted_margins_find_the_crossover_python_controls_default_misses(lab):
    # A slow yaw loop: python-control's default grid for sampled loops misses its crossover.
    from controllers.analysis import margins

    p = discrete_plants(lab)["yaw"]
    g = Gains(0.5347, 0.0, 0.0, 0.05)
    exact = control.stability_margins(loop_transfer(p, g), method="poly")
    got = margins(p, g)
    assert got["phase_margin_deg"] == pytest.approx(exact[1], abs=0.05)
    assert got["gain_crossover_rad_s"] == pytest.approx(exact[4], rel=1e-3)
    assert got["gain_margin"] == pytest.approx(exact[0], rel=1e-4)


def test_an_infeasible_settling_time_is_refused_naming_it_and_the_closest(lab):
    s = with_overrides(lab, {"controller.spec_xy.settling_s": 1.0})
    with pytest.raises(InfeasibleSpecError) as exc:
        design_scenario(s, source="lab.toml", axes=("xy",))
    msg = str(exc.value)
    assert msg.startswith("lab.toml: controller.spec_xy.settling_s:")
    assert "\n" not in msg
    closest = float(msg.split("fastest that meets the others is ")[1].split(" s")[0])
    assert closest > 1.0
    # The closest reported is indeed achievable.
    ok = with_overrides(lab, {"controller.spec_xy.settling_s": closest + 0.1})
    assert design_scenario(ok, axes=("xy",)).predicted()["xy"]["settling_s"] <= closest + 0.1


def test_an_infeasible_phase_margin_is_refused_naming_it(lab):
    s = with_overrides(lab, {"controller.spec_z.phase_margin_deg": 89.0})
    with pytest.raises(
        InfeasibleSpecError, match=r"controller\.spec_z\.phase_margin_deg: .*largest"
    ):
        design_scenario(s, axes=("z",))


def test_sampling_and_latency_lower_the_margin_as_python_control_predicts(lab):
    p = axis_plants(lab)["xy"]
    g = Gains(0.9, 0.57, 0.0, 0.05)
    rate, latency = 48.0, 0.05
    T = 1 / rate
    pm_c = control.stability_margins(continuous_loop_transfer(p, g))[1]
    pm_d = control.stability_margins(loop_transfer(discretise(p, rate, 0.0), g))[1]
    pm_l = control.stability_margins(loop_transfer(discretise(p, rate, latency), g))[1]
    assert pm_c > pm_d > pm_l
    # The hold acts like half a sample of delay, the latency like its own: python-control's
    # continuous loop with a Pade delay of T/2 + latency predicts the sampled, late margin.
    for delay, pm in ((T / 2, pm_d), (T / 2 + latency, pm_l)):
        num, den = control.pade(delay, 5)
        late = continuous_loop_transfer(p, g) * control.tf(num, den)
        assert pm == pytest.approx(control.stability_margins(late)[1], abs=1.0)
    # The batched margins agree with python-control's.
    pm_batch, _ = phase_margins(
        discretise(p, rate, latency), np.array([0.9]), np.array([0.57]), filter_tau_s=0.05
    )
    assert pm_batch[0] == pytest.approx(pm_l, abs=0.3)


def test_discrete_latency_is_exact_against_a_fine_simulation(lab):
    p = axis_plants(lab)["z"]
    rate, latency = 48.0, 1.5 / 48.0  # one sample and a half
    dp = discretise(p, rate, latency)
    n = 60
    u = np.sin(np.arange(n) * 0.3)
    x = np.zeros(dp.A.shape[0])
    y_d = []
    for k in range(n):
        y_d.append(dp.C[0] @ x)
        x = dp.A @ x + dp.B * u[k]
    # Fine Euler-free reference: exact matrix exponential over tiny steps of the delayed hold.
    sub = 480
    h = 1 / rate / sub
    Phi = control.c2d(p.ss(), h).A
    Gam = control.c2d(p.ss(), h).B[:, 0]
    xf = np.zeros(p.A.shape[0])
    y_f = []
    for k in range(n):
        y_f.append(p.C[0] @ xf)
        for j in range(sub):
            t = k / rate + j * h
            idx = math.floor((t - latency) * rate + 1e-9)
            uk = u[idx] if idx >= 0 else 0.0
            xf = Phi @ xf + Gam * uk
    np.testing.assert_allclose(y_d, y_f, atol=1e-9)


def test_batched_metrics_agree_with_step_info(lab):
    p = discrete_plants(lab)["xy"]
    g = Gains(0.7, 0.45, 0.0, 0.05)
    info = control.step_info(closed_loop(p, g)[0, 0], timepts=np.arange(0, 15, p.dt))
    b = simulate_steps(p, np.array([g.kp]), np.array([g.kd]), filter_tau_s=0.05, duration_s=15)
    m = step_metrics(b, 1.0)
    assert m.overshoot_pct[0] == pytest.approx(info["Overshoot"], abs=1e-6)
    assert m.settling_s[0] == pytest.approx(info["SettlingTime"], abs=p.dt + 1e-9)
    assert m.rise_s[0] == pytest.approx(info["RiseTime"], abs=p.dt + 1e-9)
