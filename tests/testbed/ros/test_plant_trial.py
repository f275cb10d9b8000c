"""``testbed trial --plant ros`` against ``testbed serve`` on sim time (real roscore, real
rospy, serve and the trial as subprocesses): it reaches its goal, decides as the in-process
trial of the same seed does, and ``rosbag record`` of the graph meanwhile replays.

What the transport changes: the ROS trial's control ticks fall on /clock (not on exact
physics ticks), mocap frames reach the filters when rospy delivers them, commands reach the
served firmware a few ticks later, and serve's world started before the trial; so times,
estimates, tracking errors and the bags' frames differ. The decisions (each step's cells and
joint action, greedy policy) are the same, since each step settles in its target cell.

Both trials fly the session's lab_2drone policy (``policy``, tests/testbed/conftest.py): the
shorter hover is no part of the discrete game it was trained on.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mocap.bags import open_bag, read_recorded
from testbed.cli import main

FACTOR = 4.0
# lab_2drone with a shorter hover before each step is scored: less flight, same decisions.
SCENARIO = 'extends = "lab_2drone"\n[trial]\ndwell_s = 0.3\n'
TRIAL_FLAGS = ("--episodes", "1", "--no-learn", "--greedy", "--quiet")
# What rosbag records of the graph: the drivers' and the mocap's topics (not /clock).
RECORD_EXCLUDE = "/clock|/rosout.*"
# What serve publishes from its start, that the bag must hold: rosbag subscribed to these
# before the trial starts.
RECORDED = tuple(
    t
    for d in ("ardrone1", "ardrone2")
    for t in (f"/vrpn_client_node/{d}/pose", f"/{d}/ardrone/navdata")
)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "lab_2drone_short.toml"
    path.write_text(SCENARIO)
    return path


def trial_argv(scenario: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "testbed", "trial", str(scenario), "--out", str(out), *extra]


def summary(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return data


def decisions(out: Path) -> list[tuple[list[list[int]], list[int]]]:
    with open_bag(out / summary(out)["bag"]) as bag:
        rec = read_recorded(bag)
    return [(d.joint_state.tolist(), d.joint_action.tolist()) for d in rec.decisions]


def test_trial_through_serve_reaches_the_goal_with_the_in_process_decisions(
    serve: Any,
    ros_env: dict[str, str],
    subscribed: Any,
    tmp_path: Path,
    policy: Path,
    scenario: Path,
) -> None:
    flags = ("--policy", str(policy), *TRIAL_FLAGS)
    sim_env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_")}
    # The in-process trial of the same seed, while serve starts.
    ref = subprocess.Popen(trial_argv(scenario, tmp_path / "sim", *flags), env=sim_env)
    try:
        h = serve(str(scenario), sim_time=True, factor=FACTOR)
        assert ref.wait(timeout=300) == 0
    finally:
        if ref.poll() is None:  # serve failed to start: no orphan trial
            ref.kill()
            ref.wait()
    bag = tmp_path / "graph.bag"
    rec = subprocess.Popen(
        ["rosbag", "record", "--all", "--exclude", RECORD_EXCLUDE, "-O", str(bag)],
        env=ros_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        # rosbag subscribes to what exists: the drivers' and the mocap's topics.
        subscribed(h.uri, RECORDED, "/record", rec)
        ros = subprocess.run(
            trial_argv(scenario, tmp_path / "ros", "--plant", "ros", *flags),
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=60)
    assert ros.returncode == 0, ros.stderr
    s = summary(tmp_path / "ros")
    assert s["status"] == "completed"
    assert s["plant"] == "ros" and s["use_sim_time"] is True
    assert s["goal_reached"] and s["landed"]
    assert s["mocap"]["frames"] > 0 and s["link"]["sent"] > 0
    assert 0 < s["latency_ms_p50"] <= s["latency_ms_p99"]
    assert s["estimate_rmse_m"] is None  # no ground truth on ROS (NaN in the summary)
    ref_s = summary(tmp_path / "sim")
    assert ref_s["plant"] == "sim" and ref_s["goal_reached"]
    # The same decisions, step by step.
    ours, theirs = decisions(tmp_path / "ros"), decisions(tmp_path / "sim")
    assert ours and ours == theirs
    assert [e["start_cells"] for e in s["episodes"]] == [
        e["start_cells"] for e in ref_s["episodes"]
    ]
    # Serve saw the trial's commands and requests on the driver's topics.
    h.stop()
    served = h.summary()
    for name in ("ardrone1", "ardrone2"):
        assert served["received"][f"/{name}/cmd_vel"] > 0
        assert served["received"][f"/{name}/ardrone/takeoff"] >= 1
        assert served["received"][f"/{name}/ardrone/land"] >= 1
    # rosbag record of the graph meanwhile: testbed replay reads and re-simulates it.
    # In this process (it needs no ROS): one interpreter start less.
    replay_argv = ["replay", str(bag), "--scenario", str(scenario)]
    assert main([*replay_argv, "--out", str(tmp_path / "replay"), "--quiet"]) == 0
    r = summary(tmp_path / "replay")
    assert r["status"] == "completed"
    assert r["topics"]["/ardrone1/cmd_vel"]["count"] > 0
    assert r["topics"]["/ardrone1/ardrone/navdata"]["type"] == "ardrone_autonomy/msg/Navdata"
    # The bag holds the flight: poses up in the air and the trial's commands.
    with open_bag(bag) as b:
        recorded = read_recorded(b)
    for body in ("ardrone1", "ardrone2"):
        r_body = recorded.body(body)
        assert r["bodies"][body]["frames"] == len(r_body.frames) > 0
        assert np.asarray(r_body.frames.position_m)[:, 2].max() > 0.5
        assert len(r_body.commands.t_s) > 0
