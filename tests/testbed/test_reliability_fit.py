"""fit never writes what it could not identify (a NaN fit or r2), says on the console and in
its exit status when scenario_fitted.toml cannot be written, and its drone_fit.toml is a
scenario ``testbed tune`` loads."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_replay_flight import excitation_profile, fly_and_record

from scenarios import load_scenario
from testbed.cli import main
from testbed.identification.fit import AxisFit, Excitation, judge_axes
from testbed.identification.model import fit_first_order


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fitbag")
    scenario = load_scenario("lab_2drone")
    return fly_and_record(scenario, folder, 8.0, names=("ardrone1",), profile=excitation_profile)


def test_non_finite_fits_are_not_identified() -> None:
    t = np.arange(0.0, 8.0, 0.002)
    u = np.where(np.floor(t) % 2 == 0, 0.5, -0.5)
    good = AxisFit(fit_first_order(t, u, 0.4 * u), 0.0)
    excited = Excitation(0.5, 8.0)
    cases = {
        "roll": dataclasses.replace(good.fit, r2=math.nan),
        "pitch": dataclasses.replace(good.fit, tau_s=math.nan),
        "vz": dataclasses.replace(good.fit, gain=0.0),
        "yaw_rate": good.fit,
    }
    fits = {axis: AxisFit(fit, 0.0) for axis, fit in cases.items()}
    v = judge_axes(dict.fromkeys(cases, excited), fits)
    for axis in ("roll", "pitch", "vz"):
        assert not v[axis].identified and "fit not usable" in str(v[axis].reason), axis
    assert v["yaw_rate"].identified


def test_fragment_loads_as_a_scenario_for_tune(bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "fit"
    assert main(["fit", str(bag), "--out", str(out), "--quiet"]) == 0
    frag_path = out / "drone_fit.toml"
    frag = tomllib.loads(frag_path.read_text())
    fitted = load_scenario(frag_path)  # what `testbed tune drone_fit.toml` does first
    assert fitted.name == "lab_2drone_fitted"
    for key, value in frag["drone"].items():
        assert getattr(fitted.drone, key) == pytest.approx(value)
        assert math.isfinite(value)
    assert fitted.uavs == load_scenario(out / "scenario.toml").uavs


def test_fitted_scenario_not_written_is_said_and_fails(
    bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fit"
    (out / "scenario_fitted.toml").mkdir(parents=True)  # nothing can be written there
    assert main(["fit", str(bag), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "testbed fit: scenario_fitted.toml not written" in err and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "fitted_scenario_error" in summary
