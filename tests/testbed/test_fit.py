"""testbed fit: a sim bag flown with non-default drone parameters gives them back within 10 %."""

from __future__ import annotations

import json
import tomllib

import pytest
from test_replay import COMMANDS, main
from test_replay_flight import excitation_profile, fly_and_record

from scenarios import load_scenario, with_overrides
from testbed.commands import fit as fit_cmd

COMMANDS["fit"] = fit_cmd

NON_DEFAULT = {
    "tilt_tau_s": 0.2,  # default 0.143
    "euler_angle_max_deg": 15.0,  # 12
    "vz_tau_s": 0.9,  # 1.25
    "control_vz_max_m_s": 0.9,  # 0.7
    "yaw_rate_tau_s": 0.06,  # 0.04
    "control_yaw_deg_s": 130.0,  # 100
}


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    base = load_scenario("lab_2drone")
    scenario = with_overrides(base, {f"drone.{k}": v for k, v in NON_DEFAULT.items()})
    folder = tmp_path_factory.mktemp("fit")
    bag = fly_and_record(scenario, folder, 16.0, names=("ardrone1",), profile=excitation_profile)
    out = folder / "fit"
    assert main(["fit", str(bag), "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("key", sorted(NON_DEFAULT))
def test_fit_recovers_non_default_parameters(fitted, key):
    s = json.loads((fitted / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["drone"][key] == pytest.approx(NON_DEFAULT[key], rel=0.10)


def test_fit_writes_fragment_and_fitted_scenario(fitted):
    frag = tomllib.loads((fitted / "drone_fit.toml").read_text())["drone"]
    assert set(NON_DEFAULT) <= set(frag)
    fitted_scenario = load_scenario(fitted / "scenario_fitted.toml")
    assert fitted_scenario.drone.vz_tau_s == pytest.approx(frag["vz_tau_s"])
    s = json.loads((fitted / "summary.json").read_text())
    axes = s["bodies"]["ardrone1"]["axes"]
    assert set(axes) >= {"roll", "pitch", "vz", "yaw_rate"} and all(
        a["r2"] > 0.9 for a in axes.values()
    )
    assert (fitted / "fit_ardrone1.png").stat().st_size > 0


def test_fit_without_commands_is_one_line(tmp_path, capsys):
    import numpy as np

    from mocap.bags import messages as msgs
    from mocap.bags.bagfile import bag_writer
    from mocap.bags.rosmsg import POSE_MSGTYPE, frame_to_record
    from mocap.frames import Frame

    bag = tmp_path / "poses_only"
    with bag_writer(bag, "mcap", msgs.typestore()) as w:
        for k in range(50):
            f = Frame(
                "ardrone1", k / 100, k / 100, np.array([0.0, 0.0, 1.0]), np.array([0, 0, 0, 1.0])
            )
            topic, stamp, m = frame_to_record(f)
            w.write(topic, POSE_MSGTYPE, stamp, m)
    assert main(["fit", str(bag), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no recorded commands to fit" in err[0]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["status"] == "failed" and s["topics"]["/vrpn_client_node/ardrone1/pose"]["count"] == 50
