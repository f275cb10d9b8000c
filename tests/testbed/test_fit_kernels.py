"""The fit's compiled cost kernels against the numpy reference, and the fit pinned to it.

The reference is the fit as it was written first: every cost from ``model._sse_gain_reference``
(``lfilter`` and numpy sums). The compiled path must give the same fitted values to the digits
``testbed fit`` prints (4 significant digits), on a flown and recorded bag.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_replay import COMMANDS, main
from test_replay_flight import excitation_profile, fly_and_record

from mocap.bags.bagfile import open_bag
from mocap.bags.recorded import read_recorded
from scenarios import load_scenario
from testbed.cli import main as cli_main
from testbed.commands import fit as fit_cmd
from testbed.identification import fit as fit_mod
from testbed.identification import kernels, model

COMMANDS["fit"] = fit_cmd


def _series(seed: int, k: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """A held random-step input and a noisy first-order response to it, offset from zero."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-0.5, 0.5, size=k // 100 + 1), 100)[:k]
    y = 0.3 + model.simulate_first_order(np.arange(k) * 0.002, u, 0.15, 0.2, y0=0.1, delay_s=0.04)
    return u, y + rng.normal(scale=1e-3, size=k)


@pytest.mark.parametrize("n_delay", [0, 1, 20, 150])
def test_kernels_match_the_numpy_reference(n_delay: int) -> None:
    u, y = _series(n_delay)
    taus = [0.005, 0.04, 0.15, 1.3, 20.0]
    poles = np.exp(-0.002 / np.array(taus))
    many = np.empty(len(poles))
    kernels.sse_many(u, y, poles, n_delay, many)
    for a, sse_m in zip(poles, many, strict=True):
        sse_ref, gain_ref = model._sse_gain_reference(u, y, float(a), n_delay)
        sse, gain = kernels.sse_gain(u, y, float(a), n_delay)
        assert sse == pytest.approx(sse_ref, rel=1e-9)
        assert gain == pytest.approx(gain_ref, rel=1e-9)
        # The one-pass forms differ from the direct sum by rounding of S_rr only.
        scale = float((y - y[0] * a ** np.arange(len(y))) @ (y - y[0] * a ** np.arange(len(y))))
        sse_f, gain_f = kernels.sse_gain_fast(u, y, float(a), n_delay)
        assert sse_f == pytest.approx(sse_ref, abs=1e-12 * scale)
        assert gain_f == pytest.approx(gain_ref, rel=1e-9)
        assert sse_m == pytest.approx(sse_ref, abs=1e-12 * scale)


def test_kernel_zero_input_has_zero_gain() -> None:
    y = np.linspace(0.0, 1.0, 50)
    sse, gain = kernels.sse_gain(np.zeros(50), y, 0.9, 3)
    assert gain == 0.0
    assert sse == pytest.approx(model._sse_gain_reference(np.zeros(50), y, 0.9, 3)[0])


def _use_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every cost of the fit from the numpy reference: the fit as first written."""

    def fast(u: np.ndarray, y: np.ndarray, a: float, n: int) -> tuple[float, float]:
        return model._sse_gain_reference(u, y, a, n)

    def many(u: np.ndarray, y: np.ndarray, poles: np.ndarray, n: int, out: np.ndarray) -> None:
        out[:] = [model._sse_gain_reference(u, y, float(a), n)[0] for a in poles]

    monkeypatch.setattr(model, "sse_gain_fast", fast)
    monkeypatch.setattr(model, "sse_gain", fast)
    monkeypatch.setattr(model, "sse_many", many)


def test_fit_command_equals_the_reference_fit_to_printed_digits(tmp_path, monkeypatch) -> None:
    scenario = load_scenario("lab_2drone")
    bag = fly_and_record(scenario, tmp_path, 9.0, names=("ardrone1",), profile=excitation_profile)
    out = tmp_path / "fit"
    assert main(["fit", str(bag), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    fitted = summary["drone"]
    assert fitted, "the flight excites some axes"

    with open_bag(bag) as b:
        rec = read_recorded(b)
    body = rec.bodies[0]
    series = fit_mod.series_from_record(
        body,
        scenario.link.latency_s,
        "bag",
        fit_mod.flying_span(body, scenario.firmware.takeoff_altitude_m),
    )
    _use_reference(monkeypatch)
    fits = fit_mod.fit_series(series)
    verdicts = fit_mod.judge_axes(fit_mod.excitation(series), fits)
    reference = fit_mod.drone_fragment(fit_mod.identified_fits(fits, verdicts))
    assert sorted(reference) == sorted(fitted)
    for key, value in reference.items():
        assert f"{fitted[key]:.4g}" == f"{value:.4g}", key
    axes = summary["bodies"][body.body]["axes"]
    for axis, f in fits.items():
        assert axes[axis]["delay_s"] == pytest.approx(f.delay_s, abs=1e-12)
        assert math.isclose(axes[axis]["r2"], f.fit.r2, rel_tol=1e-6)


def test_bench_fit_quick_writes_its_figures(tmp_path) -> None:
    scenario = load_scenario("lab_2drone")
    bag = fly_and_record(scenario, tmp_path, 6.0, names=("ardrone1",), profile=excitation_profile)
    out = tmp_path / "figures.json"
    argv = ["bench", "fit", "--quick", "--fit-bag", str(bag), "--json", str(out)]
    assert cli_main([*argv, "--out", str(tmp_path / "run")]) == 0
    fig = json.loads(out.read_text())
    assert set(fig) == {
        "fit_wall_s_trial_bag",
        "fit_cpu_s_trial_bag",
        "bag_flight_s",
        "fit_samples",
        "fit_search_samples",
        "fit_ms_per_delay_compiled",
        "fit_ms_per_delay_numpy",
        "speedup_fit_compiled",
    }
    assert fig["fit_samples"] > 1000 and 5.0 < fig["bag_flight_s"] < 7.0
    assert all(v > 0 for v in fig.values())
