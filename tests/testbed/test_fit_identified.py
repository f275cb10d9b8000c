"""testbed fit leaves out the axes it cannot identify (no yaw commands) and keeps the rest."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from test_replay import COMMANDS, main
from test_replay_flight import fly_and_record
from test_replay_requests import LAND_S, fly_trial_like

from mocap.bags.bagfile import open_bag
from mocap.bags.recorded import read_recorded
from scenarios import load_scenario, with_overrides
from testbed.commands import fit as fit_cmd
from testbed.identification.fit import (
    MIN_R2,
    AxisFit,
    Excitation,
    flying_span,
    judge_axes,
)
from testbed.identification.model import fit_first_order

COMMANDS["fit"] = fit_cmd

NON_DEFAULT = {
    "tilt_tau_s": 0.2,  # default 0.143
    "euler_angle_max_deg": 15.0,  # 12
    "vz_tau_s": 0.9,  # 1.25
    "control_vz_max_m_s": 0.9,  # 0.7
    "yaw_rate_tau_s": 0.06,  # 0.04: never excited below, must stay as it is
    "control_yaw_deg_s": 130.0,  # 100
}


def no_yaw_profile(t: float, i: int) -> np.ndarray:
    """Roll, pitch, then vz (4 s each), steps of +-0.5 every second; yaw command always 0."""
    axis = min(int(t / 4.0), 2)
    c = np.zeros(4)
    c[axis] = 0.5 if int(t) % 2 == 0 else -0.5
    return c


@pytest.fixture(scope="module")
def no_yaw_fit(tmp_path_factory):
    scenario = with_overrides(
        load_scenario("lab_2drone"), {f"drone.{k}": v for k, v in NON_DEFAULT.items()}
    )
    folder = tmp_path_factory.mktemp("fit_no_yaw")
    bag = fly_and_record(scenario, folder, 12.0, names=("ardrone1",), profile=no_yaw_profile)
    out = folder / "fit"
    return out, main(["fit", str(bag), "--out", str(out)])


def test_unexcited_yaw_is_reported_and_left_out(no_yaw_fit, capsys):
    out, code = no_yaw_fit
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    yaw = s["bodies"]["ardrone1"]["axes"]["yaw_rate"]
    assert yaw["identified"] is False and "command std 0.000" in yaw["reason"]
    assert "tau_s" not in yaw  # not even fitted
    assert "yaw_rate" in s["not_identified"]["ardrone1"]
    assert set(s["identified"]["ardrone1"]) >= {"roll", "pitch", "vz"}
    frag = tomllib.loads((out / "drone_fit.toml").read_text())["drone"]
    assert "yaw_rate_tau_s" not in frag and "control_yaw_deg_s" not in frag
    assert "yaw_rate_tau_s" not in s["drone"]
    # The excited axes are still recovered.
    for key in ("tilt_tau_s", "euler_angle_max_deg", "vz_tau_s", "control_vz_max_m_s"):
        assert frag[key] == pytest.approx(NON_DEFAULT[key], rel=0.10), key
    # The scenario's own yaw values stay in the fitted scenario (the bag's scenario here).
    fitted = load_scenario(out / "scenario_fitted.toml")
    assert fitted.drone.yaw_rate_tau_s == pytest.approx(NON_DEFAULT["yaw_rate_tau_s"])
    assert fitted.drone.control_yaw_deg_s == pytest.approx(NON_DEFAULT["control_yaw_deg_s"])
    assert fitted.drone.vz_tau_s == pytest.approx(frag["vz_tau_s"])


def test_command_output_says_which_axes_were_kept(tmp_path, capsys, no_yaw_fit):
    out, _ = no_yaw_fit
    bag = next(p for p in out.parent.iterdir() if p.name == "trial")
    assert main(["fit", str(bag), "--out", str(tmp_path / "again")]) == 0
    text = capsys.readouterr().out
    assert "ardrone1: kept roll, pitch, vz" in text
    assert "left out yaw_rate: not identified (command std 0.000 < 0.05)" in text
    assert "drone.yaw_rate_tau_s" not in text


def test_a_poor_fit_is_not_identified():
    """An excited axis whose response does not follow the command (r2 < MIN_R2)."""
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 8.0, 0.002)
    u = np.where(np.floor(t) % 2 == 0, 0.5, -0.5)
    y = rng.normal(0.0, 0.3, size=t.size)  # noise, no first-order response
    noisy = AxisFit(fit_first_order(t, u, y), 0.0)
    assert noisy.fit.r2 < MIN_R2
    good_y = 0.4 * u  # a fast, exact response
    good = AxisFit(fit_first_order(t, u, good_y), 0.0)
    excited = Excitation(0.5, 8.0)
    v = judge_axes(
        {"roll": excited, "pitch": excited, "vz": Excitation(0.5, 0.5)},
        {
            "roll": noisy,
            "pitch": good,
        },
    )
    assert not v["roll"].identified and v["roll"].reason.startswith("fit r2 ")
    assert v["pitch"].identified and v["pitch"].reason is None
    assert not v["vz"].identified and "for 0.50 s < 2.0 s" in v["vz"].reason


def test_flying_span_from_recorded_requests(tmp_path):
    """The fit keeps to the span between reaching take-off altitude and the land request."""
    scenario = load_scenario("lab_2drone")
    with open_bag(fly_trial_like(tmp_path)) as bag:
        rec = read_recorded(bag)
    b = rec.body("ardrone1")
    start, end = flying_span(b, scenario.firmware.takeoff_altitude_m)
    t0 = rec.start_s  # the bag's start (stamps on the epoch clock)
    assert end - t0 == pytest.approx(LAND_S, abs=0.01)
    z_at_start = np.interp(start, b.frames.capture_time_s, b.frames.position_m[:, 2])
    assert z_at_start >= scenario.firmware.takeoff_altitude_m - 0.05
    assert 0.5 < start - t0 < LAND_S
    # Before it, the drone was still climbing.
    before = b.frames.capture_time_s < start
    assert b.frames.position_m[before, 2].max() < scenario.firmware.takeoff_altitude_m - 0.05
    # Without requests (a bag from the air) there is no span.
    no_req = read_recorded_without_requests(tmp_path)
    assert flying_span(no_req, scenario.firmware.takeoff_altitude_m) is None


def read_recorded_without_requests(folder):
    from mocap.bags.recorded import TopicMap

    with open_bag(folder / "trial") as bag:
        rec = read_recorded(bag, TopicMap(takeoff="/x/{body}/t", land="/x/{body}/l"))
    return rec.body("ardrone1")
