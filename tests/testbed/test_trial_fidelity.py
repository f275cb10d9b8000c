"""Lab fidelity of the trial: the field check, coverage by UAV, flight figures over the
mission, the dwell before scoring, exploratory decisions and ``--greedy``.

Short real trials (PyBullet, mocap emulator, filters, PD, CE-Q team) of one episode with a
policy pretrained on the discrete game.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from learner.game import CoverageGame
from scenarios import load_scenario, to_toml, with_overrides
from testbed.cli import main
from testbed.recorder import Recorder
from testbed.trial.flight import FlightLoop
from testbed.trial.run import dwell, prepare_team

ONE_DRONE_FIELD = [".......", ".###...", ".###...", "..#.##.", "...###.", "....#..", "......."]


def test_summary_has_the_field_check_coverage_by_uav_and_flight_figures(lab_run) -> None:
    _, code, s = lab_run
    assert code == 0 and s["status"] == "completed" and s["goal_reached"] is True
    # The field check ran (as for learn) and the lab field needs both drones.
    assert s["cover_searched"] is True and s["cover_configurations"] > 0
    assert s["solo_cover_cells"] == [] and s["min_team_size"] == 2
    assert s["fewer_uavs_can_cover"] is False
    game = CoverageGame(load_scenario("lab_2drone"))
    (ep,) = s["episodes"]
    by_uav = ep["coverage_by_uav"]
    assert set(by_uav) == {"ardrone1", "ardrone2"}
    # At the goal each drone covers part of the field and together all of it, no overlap.
    assert all(n > 0 for n in by_uav.values()) and sum(by_uav.values()) == game.n_points
    # Flight figures: over the mission, against the moving reference, small; settled smaller.
    tol = load_scenario("lab_2drone").trial.settle_position_tol_m
    assert 0 < s["tracking_rmse_settled_m"] < tol
    assert s["tracking_rmse_settled_m"] <= s["tracking_rmse_flight_m"] < 0.15
    assert s["tracking_rmse_m"] == s["tracking_rmse_settled_m"]
    # Lab-like legs: well above the old 0.5 m/s and 3 deg, within the firmware's envelope
    # (12 deg per axis: at most about 17 deg of total tilt; 0.7 m/s vertical).
    assert 0.8 < s["max_speed_m_s"] < 1.5
    assert 6.0 < s["max_tilt_deg"] < 17.0
    assert 0.2 < s["max_climb_m_s"] <= 0.7
    # Online learning explores with epsilon >= trial.explore_epsilon; the steps are listed.
    assert ep["epsilon"] >= load_scenario("lab_2drone").trial.explore_epsilon
    assert isinstance(ep["explored_steps"], list)
    assert s["explored_decisions"] == len(ep["explored_steps"])
    assert all(1 <= k <= ep["steps"] for k in ep["explored_steps"])
    assert ep["dwell_incomplete"] == 0 and s["greedy"] is False


def test_explored_decisions_are_reported_and_greedy_flies_none(policy, tmp_path, run_trial) -> None:
    s = with_overrides(
        load_scenario("lab_2drone"),
        {"trial.explore_epsilon": 1.0, "trial.max_steps": 2, "trial.dwell_s": 0.2},
    )
    path = tmp_path / "explore.toml"
    path.write_text(to_toml(s))
    code, explore = run_trial(tmp_path / "explore", str(path), "--policy", str(policy),
                              "--episodes", "1")  # fmt: skip
    assert code == 0
    (ep,) = explore["episodes"]
    assert ep["epsilon"] == 1.0
    assert ep["explored_steps"] == list(range(1, ep["steps"] + 1))
    code, greedy = run_trial(tmp_path / "greedy", str(path), "--policy", str(policy),
                             "--episodes", "1", "--greedy")  # fmt: skip
    assert code == 0 and greedy["greedy"] is True and greedy["learn"] is True
    (ep,) = greedy["episodes"]
    assert ep["epsilon"] == 0.0 and ep["explored_steps"] == []
    assert greedy["explored_decisions"] == 0


def test_dwell_holds_until_settled_for_its_length() -> None:
    s = load_scenario("lab_2drone")
    with FlightLoop.create(s, Recorder(None, s.recording)) as loop:
        loop.takeoff()
        loop.fly(loop.waypoints, 8.0)
        t0 = loop.t_s
        assert dwell(loop, 1.0, 4.0)
        assert 1.0 <= loop.t_s - t0 < 1.5
        # Tolerances no drone can meet: the dwell gives up after max_s.
        loop._tol_p = 1e-9
        t0 = loop.t_s
        assert not dwell(loop, 1.0, 0.5)
        assert loop.t_s - t0 == pytest.approx(0.5, abs=0.05)
        assert dwell(loop, 0.0, 0.5)


def test_trial_warns_in_one_line_when_one_uav_covers_the_field(tmp_path, caplog) -> None:
    s = with_overrides(load_scenario("lab_2drone"), {"field.mask": ONE_DRONE_FIELD})
    path = tmp_path / "one.toml"
    path.write_text(to_toml(s))
    # A policy for other UAVs: the trial stops (exit 2) right after the field check.
    paper = with_overrides(load_scenario("paper_sim_3uav"), {"trial.train_episodes": 0})
    prepare_team(paper, None, tmp_path)
    with caplog.at_level(logging.WARNING):
        code = main(["trial", str(path), "--policy", str(tmp_path / "policy.npz"), "--quiet",
                     "--out", str(tmp_path / "run")])  # fmt: skip
    assert code == 2
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "1 UAV(s) suffice" in warnings[0] and "\n" not in warnings[0]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["fewer_uavs_can_cover"] is True
    assert summary["solo_cover_cells"] == [[3, 3, 3]]


def test_tracking_plot_leaves_out_take_off_and_landing(lab_run) -> None:
    # The figures say "mission only": the landing's floor reference is not in the flight RMS.
    _, _, s = lab_run
    assert (
        s["tracking_rmse_flight_m"] < 0.5 * load_scenario("lab_2drone").firmware.takeoff_altitude_m
    )
    assert np.isfinite(s["max_tilt_deg"])
