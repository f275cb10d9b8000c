"""``trial --plant ros`` checks the graph before any command (real roscore, rospy, serve):
``--dry-run`` reports every topic, type and rate and sends nothing; no master, a topic
missing or of the wrong type, a body not seen on the mocap: one line, exit 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from testbed.cli import main
from testbed.ros.environment import import_ros_module
from testbed.ros.master import free_port

# Serve's real-time factor on sim time for the dry run.
FACTOR = 2.0


def trial(env: dict[str, str], out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "testbed", "trial", "lab_2drone", "--plant", "ros"]
    return subprocess.run(
        [*argv, "--out", str(out), "--quiet", *extra],
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )


def one_line(p: subprocess.CompletedProcess[str]) -> str:
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


def test_dry_run_checks_every_topic_type_and_rate_then_an_unseen_body_is_refused(
    serve: Any, ros_env: dict[str, str], rospy_node: Any, tmp_path: Path
) -> None:
    # On sim time the rates are per simulated second, whatever the machine's load; at twice
    # real time the dry run's window and the unseen body's wait (plant s) take half the wall time.
    h = serve("lab_2drone", sim_time=True, factor=FACTOR)
    p = trial(ros_env, tmp_path / "dry", "--dry-run")
    assert p.returncode == 0, p.stdout + p.stderr
    s: dict[str, Any] = json.loads((tmp_path / "dry" / "summary.json").read_text())
    assert s["status"] == "completed" and s["dry_run"] and s["checks_failed"] == 0
    checked = {c["topic"] for c in s["checks"]}
    for name in ("ardrone1", "ardrone2"):
        assert f"/vrpn_client_node/{name}/pose" in checked
        for key in ("cmd_vel", "ardrone/takeoff", "ardrone/land", "ardrone/reset"):
            assert f"/{name}/{key}" in checked
        for key in ("navdata", "imu", "odometry"):
            assert f"/{name}/ardrone/{key}" in checked
    rates = [c for c in s["checks"] if " Hz over " in c["found"]]
    assert len(rates) == 8 and all(c["ok"] for c in rates)
    assert p.stdout.count("\nok   ") + p.stdout.startswith("ok   ") == len(s["checks"])
    # ardrone2's rigid body out of view (serve's mocap silenced for it): refused, one line.
    std = import_ros_module("std_msgs.msg")
    silence = rospy_node.Publisher(
        "/testbed_serve/silence_mocap", std.String, queue_size=1, latch=True
    )
    try:
        silence.publish(std.String(data="ardrone2"))
        line = one_line(trial(ros_env, tmp_path / "t"))
    finally:
        silence.unregister()
    assert "/vrpn_client_node/ardrone2/pose: no pose within" in line
    assert "expected mocap body 'ardrone2'" in line
    h.stop()
    received = h.summary()["received"]
    assert not any(k.endswith(("cmd_vel", "takeoff", "land", "reset")) for k in received)


def test_no_master_is_one_line(ros_env: dict[str, str], tmp_path: Path) -> None:
    env = {**ros_env, "ROS_MASTER_URI": f"http://127.0.0.1:{free_port()}/"}
    line = one_line(trial(env, tmp_path / "t"))
    assert "no ROS master answers" in line and env["ROS_MASTER_URI"] in line


def test_a_missing_topic_is_one_line_naming_it(ros_env: dict[str, str], tmp_path: Path) -> None:
    line = one_line(trial(ros_env, tmp_path / "t"))  # a master, but no lab on it
    assert line.endswith(
        "/vrpn_client_node/ardrone1/pose: no publisher; expected a publisher of "
        "geometry_msgs/PoseStamped"
    )
    assert not (tmp_path / "t").exists()  # refused before any work


def test_a_topic_of_the_wrong_type_is_one_line_naming_it(
    ros_env: dict[str, str], rospy_node: Any, tmp_path: Path
) -> None:
    std = import_ros_module("std_msgs.msg")
    pub = rospy_node.Publisher("/vrpn_client_node/ardrone1/pose", std.String, queue_size=1)
    try:
        line = one_line(trial(ros_env, tmp_path / "t"))
    finally:
        pub.unregister()
    assert "/vrpn_client_node/ardrone1/pose: type std_msgs/String" in line
    assert line.endswith("expected a publisher of geometry_msgs/PoseStamped")


def test_ros_flags_without_the_ros_plant_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # In this process: the refusal comes from the arguments, before any ROS or simulation.
    for k in [k for k in os.environ if k.startswith("ROS_")]:
        monkeypatch.delenv(k)
    argv = ["trial", "lab_2drone", "--dry-run", "--out", str(tmp_path / "t")]
    code = main(argv)
    p = subprocess.CompletedProcess(argv, code, *capsys.readouterr())
    assert one_line(p).endswith("--dry-run: a flag of the ROS plant; expected --plant ros with it")
    assert not (tmp_path / "t").exists()
