"""``testbed trial``: real PyBullet, mocap emulator, filterpy filters, PD control, bags, CE-Q team.

Short trials (one episode) with a policy pretrained on the discrete game: the goal is
reached (also with faults), the run folder holds a readable bag and the plots, a crash ends
the trial as failed, the same seed gives the same summary, bad flags are refused.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from learner.game import CoverageGame
from mocap.bags.bagfile import open_bag
from mocap.bags.messages import DECISION_TOPIC, decision_from_msg
from scenarios import ScenarioError, load_scenario, to_toml, with_overrides
from testbed.cli import main
from testbed.trial.run import check_flyable, prepare_team

HULL_M = 0.515
# Keys that hold wall-clock times (or the argv with its --out): the rest must repeat exactly.
WALL_KEYS = {"started_utc", "wall_s", "flight_wall_s", "real_time_factor", "train_wall_s", "argv"}


def _decisions(bag: Path) -> list:
    with open_bag(bag) as reader:
        return [decision_from_msg(m.message) for m in reader.messages([DECISION_TOPIC])]


def test_a_two_drone_trial_with_a_pretrained_policy_reaches_the_goal(lab_run) -> None:
    out, code, s = lab_run
    assert code == 0
    assert s["status"] == "completed" and s["reason"] is None
    assert s["goal_reached"] is True and s["landed"] is True
    (ep,) = s["episodes"]
    assert ep["goal_reached"] is True and ep["steps"] >= 1
    # The final cells are a goal of the discrete game: full coverage, no overlap.
    game = CoverageGame(load_scenario("lab_2drone"))
    assert game.success(np.array(ep["final_cells"]))
    # Never closer than a hull's width (the safety check crashes below 0.3 m or on contact).
    assert s["min_separation_m"] > HULL_M
    assert s["tracking_rmse_m"] < load_scenario("lab_2drone").trial.settle_position_tol_m * 2
    assert s["sim_time_s"] > 0 and s["real_time_factor"] > 0
    assert s["mocap"]["frames"] > 0 and s["mocap"]["lost"] == 0
    for name in ("footprints.png", "trajectories.png", "tracking_error.png", "scenario.toml"):
        assert (out / name).stat().st_size > 0
    # The bag: every issue-6 topic, one decision per step, the last one a full cover.
    bag = out / s["bag"]
    with open_bag(bag) as reader:
        topics = set(reader.topics)
        for body in ("ardrone1", "ardrone2"):
            for topic in (
                f"/vrpn_client_node/{body}/pose",
                f"/{body}/cmd_vel",
                f"/{body}/estimate",
                f"/{body}/ground_truth",
            ):
                assert topic in topics
        last_truth = [m for m in reader.messages(["/ardrone1/ground_truth"])][-1]
    assert last_truth.message.pose.pose.position.z < 0.1  # landed
    decisions = _decisions(bag)
    assert len(decisions) == ep["steps"]
    assert decisions[-1].coverage == game.n_points and decisions[-1].overlap == 0
    assert decisions[-1].reward == pytest.approx(game.reward)
    np.testing.assert_array_equal(decisions[-1].next_state, ep["final_cells"])


def test_the_same_scenario_and_seed_give_the_same_summary(
    lab_run, policy, tmp_path, run_trial
) -> None:
    _, _, first = lab_run
    code, again = run_trial(
        tmp_path / "again", "lab_2drone", "--policy", str(policy), "--episodes", "1", "--seed", "0"
    )
    assert code == 0
    strip = lambda d: {k: v for k, v in d.items() if k not in WALL_KEYS}  # noqa: E731
    assert strip(again) == strip(first)


def test_with_frame_loss_latency_link_faults_and_a_gust_the_goal_is_still_reached(
    policy, tmp_path, run_trial
) -> None:
    s = load_scenario("lab_2drone_faults")
    assert s.mocap.loss_rate >= 0.2 and s.mocap.latency_s >= 0.03
    assert s.link.loss_prob > 0 and s.faults.gust_duration_s > 0
    code, summary = run_trial(
        tmp_path / "faults", "lab_2drone_faults", "--policy", str(policy), "--episodes", "1",
        "--seed", "0",
    )  # fmt: skip
    assert code == 0 and summary["status"] == "completed"
    assert summary["goal_reached"] is True
    m = summary["mocap"]
    assert m["lost"] / m["captured"] > 0.2  # random loss plus occlusion bursts
    assert summary["link"]["lost"] > 0
    assert summary["min_separation_m"] > HULL_M


def test_a_crash_ends_the_trial_as_failed_with_everything_recorded(
    policy, tmp_path, run_trial
) -> None:
    # A strong gust from the west blows the drones out of the capture volume (the geofence).
    s = with_overrides(
        load_scenario("lab_2drone"),
        {"faults.gust_start_s": 3.0, "faults.gust_duration_s": 10.0,
         "faults.gust_force_n": [3.0, 0.0, 0.0]},
    )  # fmt: skip
    path = tmp_path / "windy.toml"
    path.write_text(to_toml(s))
    code, summary = run_trial(
        tmp_path / "crash", str(path), "--policy", str(policy), "--episodes", "1",
        "--bag-format", "ros1",
    )  # fmt: skip
    assert code == 1
    assert summary["bag"] == "trial.bag"
    assert summary["status"] == "failed"
    assert "crash" in summary["reason"] and "capture volume" in summary["reason"]
    assert summary["goal_reached"] is False
    with open_bag(tmp_path / "crash" / summary["bag"]) as reader:
        assert reader.message_count > 100
        stamps = [m.stamp_ns for m in reader.messages(["/vrpn_client_node/ardrone1/pose"])]
    assert stamps[-1] / 1e9 > 3.0  # recorded up to the crash, after the gust began
    assert (tmp_path / "crash" / "tracking_error.png").is_file()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["no_such_scenario"], "not a file and not a shipped scenario"),
        (["lab_2drone", "--policy", "/nonexistent/policy.npz"], "no such policy file"),
        (["lab_2drone", "--seed", "-3"], "--seed"),
        (["paper_sim_3uav"], "paper_sim_3uav: firmware.altitude_max_m"),
    ],
)
def test_bad_scenarios_and_flags_are_refused_in_one_line(args, needle, tmp_path, capsys) -> None:
    code = main(["trial", *args, "--out", str(tmp_path / "bad"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "flag", [["--episodes", "0"], ["--bag-format", "zip"], ["--learn", "--no-learn"]]
)
def test_bad_flag_values_are_usage_errors(flag, tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["trial", "lab_2drone", *flag, "--out", str(tmp_path / "bad")])
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_a_policy_for_other_uavs_or_a_bad_scenario_file_is_refused(tmp_path, capsys) -> None:
    paper = with_overrides(load_scenario("paper_sim_3uav"), {"trial.train_episodes": 0})
    prepare_team(paper, None, tmp_path)
    code = main(["trial", "lab_2drone", "--policy", str(tmp_path / "policy.npz"), "--quiet",
                 "--out", str(tmp_path / "mismatch")])  # fmt: skip
    assert code == 2
    assert "UAVs" in capsys.readouterr().err
    data = tomllib.loads(to_toml(load_scenario("lab_2drone")))
    data["trial"]["settle_seconds"] = 3
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(data))
    code = main(["trial", str(bad), "--quiet", "--out", str(tmp_path / "badfile")])
    err = capsys.readouterr().err
    assert code == 2 and str(bad) in err and "trial.settle_seconds" in err


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"world.capture_volume.max_m": [1.5, 2.6, 3.0]}, "world.capture_volume"),
        ({"world.capture_volume.max_m": [2.6, 2.6, 2.5]}, "world.capture_volume"),
        ({"grid.cell_size_m": 0.5, "grid.origin_m": [-1.75, -1.75]}, "grid.cell_size_m"),
        ({"uavs": [{"name": "a", "rank": 1, "pad_m": [0.0, -3.5]}, {"name": "b", "rank": 2}]},
         "uavs[0].pad_m"),
    ],
)  # fmt: skip
def test_scenarios_the_drones_cannot_fly_are_refused(overrides, key) -> None:
    s = with_overrides(load_scenario("lab_2drone"), overrides)
    with pytest.raises(ScenarioError) as exc:
        check_flyable(s, "lab")
    assert exc.value.key == key


def test_gui_without_a_display_is_refused_in_one_line(policy, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    code = main(["trial", "lab_2drone", "--policy", str(policy), "--gui", "--quiet",
                 "--out", str(tmp_path / "gui")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "--gui: no X display" in err
