"""``testbed tune``: the PyBullet closed loop against the prediction, the sweep, --apply, refusals."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from scenarios import load_scenario
from testbed.cli import main
from testbed.sweep.spec import declared_keys


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    applied = out / "tuned.toml"
    argv = ["tune", "lab_2drone", "--grid", "2", "--workers", "2", "--quiet"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main([*argv, "--out", str(out / "run"), "--apply", str(applied)])
    return code, out / "run", applied, printed.getvalue()


def test_quiet_still_prints_the_gains_and_the_run_folder(tuned):
    _, run, _, printed = tuned
    s = json.loads((run / "summary.json").read_text())
    lines = printed.strip().splitlines()
    assert [line.split(":")[0].strip() for line in lines[:3]] == ["xy", "z", "yaw"]
    for line, axis in zip(lines, ("xy", "z", "yaw"), strict=False):
        d = s["design"][axis]
        assert f"kp {d['kp']:.4g} kd {d['kd']:.4g}" in line
    assert lines[-1].endswith(f"run folder {run}")


def test_the_summary_has_the_declared_keys(tuned):
    # testbed.commands.tune.SUMMARY_KEYS, as the sweep reads them; --apply adds "applied".
    _, run, _, _ = tuned
    s = json.loads((run / "summary.json").read_text())
    assert declared_keys("tune").check(s) == [] and "applied" in s


def test_the_simulated_loop_meets_the_acceptance_bounds(tuned):
    code, run, _, _ = tuned
    assert code == 0
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "completed"
    lab = load_scenario("lab_2drone")
    specs = {"xy": lab.controller.spec_xy, "z": lab.controller.spec_z}
    for axis, spec in specs.items():
        sim, pred = s["simulated"][axis], s["predicted"][axis]
        assert sim["crashed"] == ""
        # The acceptance: overshoot within 5 points of the spec, settling within 25 %.
        assert abs(sim["overshoot_pct"] - spec.overshoot_pct) <= 5.0
        assert abs(sim["settling_s"] - pred["settling_s"]) <= 0.25 * pred["settling_s"]
        assert abs(sim["final_error"]) < 0.02
    assert s["acceptance"]["passed"] is True
    assert s["predicted"]["yaw"]["phase_margin_deg"] >= lab.controller.spec_yaw.phase_margin_deg


def test_the_sweep_has_a_row_per_candidate_and_plots_are_written(tuned):
    _, run, _, _ = tuned
    s = json.loads((run / "summary.json").read_text())
    rows = s["sweep"]
    assert len(rows) == 2 * 2 * 2  # 2 x 2 grid, lateral and vertical
    for r in rows:
        assert {"axis", "kp", "kd", "predicted", "simulated"} <= set(r)
        assert r["simulated"]["crashed"] == ""
    # A stiffer kp with the softer kd overshoots more, in prediction and in simulation.
    xy = [r for r in rows if r["axis"] == "xy"]
    lo_kd_hi_kp = max((r for r in xy), key=lambda r: r["kp"] / r["kd"])
    hi_kd_lo_kp = min((r for r in xy), key=lambda r: r["kp"] / r["kd"])
    for kind in ("predicted", "simulated"):
        assert lo_kd_hi_kp[kind]["overshoot_pct"] > hi_kd_lo_kp[kind]["overshoot_pct"]
    for name in ("step_responses.png", "bode.png", "sweep.png"):
        assert (run / name).stat().st_size > 10_000


def test_apply_writes_a_loadable_scenario_with_the_designed_gains(tuned):
    _, run, applied, _ = tuned
    s = json.loads((run / "summary.json").read_text())
    tuned_scenario = load_scenario(applied)
    assert tuned_scenario.controller.kp_xy == pytest.approx(s["design"]["xy"]["kp"], rel=1e-5)
    assert tuned_scenario.controller.kd_z == pytest.approx(s["design"]["z"]["kd"], rel=1e-5)
    assert tuned_scenario.grid == load_scenario("lab_2drone").grid


def test_an_infeasible_spec_is_one_line_and_exit_2(tmp_path, capsys):
    code = main(["tune", "lab_2drone", "--spec", "settling=1", "--out", str(tmp_path), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "controller.spec_xy.settling_s" in err and "fastest" in err
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "failed"


def test_a_malformed_spec_key_is_refused(tmp_path, capsys):
    code = main(["tune", "lab_2drone", "--spec", "speed=3", "--out", str(tmp_path), "--quiet"])
    assert code == 2
    assert "--spec: 'speed'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def serial_design():
    """lab_2drone's design by ``controllers.design_scenario`` in this process."""
    from controllers import design_scenario

    return design_scenario(load_scenario("lab_2drone"), axes=("xy", "z", "yaw"))


def test_candidates_side_by_side_fly_as_they_do_alone(serial_design):
    from testbed.tuning.flights import Flight, design_flights, fly_step, fly_steps

    s = load_scenario("lab_2drone")
    design = serial_design
    f = design_flights(s, design, axes=("xy",))[0]
    stiff = Flight("xy", f.kp * 1.4, f.kd * 0.7, f.step, f.duration_s, "stiff")
    alone = fly_step(s, f).summary()
    pair = fly_steps(s, [f, stiff])
    together = pair[0].summary()
    assert together["crashed"] == "" and pair[1].summary()["crashed"] == ""
    assert together["overshoot_pct"] == pytest.approx(alone["overshoot_pct"], abs=1.0)
    assert together["settling_s"] == pytest.approx(alone["settling_s"], rel=0.1)
    # The neighbour really flew its own gains.
    assert pair[1].summary()["overshoot_pct"] > together["overshoot_pct"] + 5


def test_design_in_the_pool_and_the_flight_plan_match_the_serial_path(serial_design):
    import numpy as np

    from testbed.tuning.flights import (
        design_flights,
        design_in_pool,
        fly_many,
        fly_plan,
        make_pool,
        sweep_flights,
    )

    s = load_scenario("lab_2drone")
    serial = serial_design
    with make_pool(2, "fork") as pool:
        parallel = design_in_pool(s, pool)
        assert parallel.as_dict() == serial.as_dict()
        assert list(parallel.axes) == list(serial.axes)
        flights = design_flights(s, serial, axes=("xy",))
        flights = [type(f)(f.axis, f.kp, f.kd, f.step, 4.0, f.label) for f in flights]
        sweep = [
            type(f)(f.axis, f.kp, f.kd, f.step, 4.0, f.label)
            for f in sweep_flights(serial, np.array([0.9, 1.1]), axes=("xy",))
        ]
        landed: list[int] = []
        plotted: list[bool] = []
        alone, side = fly_plan(
            s, flights, sweep, pool, per_world=2, on_done=landed.append,
            meanwhile=lambda: plotted.append(True),
        )  # fmt: skip
    assert plotted == [True] and sorted(landed) == [1, 2, 2]
    # Same flights, same order, same results as flown in this process, one call each.
    ref_alone = fly_many(s, flights, 1)
    ref_side = fly_many(s, sweep, 1, per_world=2)
    for got, ref in ((alone, ref_alone), (side, ref_side)):
        assert [g.flight for g in got] == [r.flight for r in ref]
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_array_equal(g.y, r.y)
