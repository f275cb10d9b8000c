"""Safety of ``trial --plant ros`` against ``testbed serve`` (real roscore, rospy, subprocesses):
one drone's mocap silenced in flight -> it hovers, then lands, and the trial ends failed with
the rule; serve killed in flight -> the trial ends failed with the reason, its bag readable.

The trials fly the session's lab_2drone policy (``policy``, tests/testbed/conftest.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from mocap.bags import open_bag, read_recorded
from scenarios import load_scenario
from testbed.ros.environment import import_ros_module
from testbed.ros.navdata import navdata_class

# The served world at 4x real time on sim time (as the plant trial flies): the rules and
# stamps are in plant seconds, so a faster clock only shortens the wall time.
FACTOR = 4.0
AIRBORNE = (3, 4)  # navdata flying, hovering
LANDING, LANDED = 8, 2
S = load_scenario("lab_2drone")


class NavdataLog:
    """Every (stamp s, state) of one drone's navdata, heard by the test's own node."""

    def __init__(self, rospy: Any, topic: str) -> None:
        self.rows: list[tuple[float, int]] = []
        self.lock = threading.Lock()
        self.sub = rospy.Subscriber(topic, navdata_class(), self._on)

    def _on(self, msg: Any) -> None:
        with self.lock:
            self.rows.append((msg.header.stamp.to_sec(), int(msg.state)))

    def last(self) -> tuple[float, int]:
        with self.lock:
            return self.rows[-1] if self.rows else (0.0, -1)

    def wait_state(self, states: tuple[int, ...], timeout_s: float) -> float:
        """The stamp at which the drone first reports one of ``states`` from now."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            t, st = self.last()
            if st in states:
                return t
            time.sleep(0.02)
        raise AssertionError(f"navdata state not in {states} within {timeout_s} s: {self.last()}")

    def after(self, t_s: float) -> list[tuple[float, int]]:
        with self.lock:
            return [r for r in self.rows if r[0] >= t_s]


def fly_for(plant_s: float) -> None:
    """Let the trial fly about ``plant_s`` simulated seconds (served at :data:`FACTOR`)."""
    time.sleep(plant_s / FACTOR)


def start_trial(env: dict[str, str], out: Path, policy: Path) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "testbed", "trial", "lab_2drone", "--plant", "ros"]
    argv += ["--policy", str(policy), "--episodes", "1", "--no-learn", "--greedy", "--quiet"]
    argv += ["--out", str(out)]
    return subprocess.Popen(
        argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def summary(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return data


def test_silencing_one_drones_mocap_makes_it_hover_then_land(
    serve: Any, ros_env: dict[str, str], rospy_node: Any, tmp_path: Path, policy: Path
) -> None:
    rospy = rospy_node
    std = import_ros_module("std_msgs.msg")
    serve("lab_2drone", sim_time=True, factor=FACTOR)
    nav = NavdataLog(rospy, "/ardrone2/ardrone/navdata")
    silence = rospy.Publisher("/testbed_serve/silence_mocap", std.String, queue_size=1, latch=True)
    trial = start_trial(ros_env, tmp_path / "trial", policy)
    try:
        nav.wait_state(AIRBORNE, timeout_s=120)
        fly_for(3.0)
        t_silent, state = nav.last()
        assert state in AIRBORNE
        silence.publish(std.String(data="ardrone2"))
        _out, err = trial.communicate(timeout=180)
    finally:
        if trial.poll() is None:
            trial.kill()
        silence.publish(std.String(data=""))
        nav.sub.unregister()
        silence.unregister()
    assert trial.returncode == 1, err
    s = summary(tmp_path / "trial")
    assert s["status"] == "failed"
    assert s["reason"].startswith(
        "safety: ardrone2: no mocap pose on /vrpn_client_node/ardrone2/pose"
    )
    assert len(s["safety_events"]) == 1 and s["landed"]
    assert err.strip().splitlines()[-1].startswith("testbed trial: failed: safety: ardrone2")
    # ardrone2 hovered (airborne, no land) for at least the silence limit and the hover time,
    # then landed.
    rows = nav.after(t_silent)
    t_landing = next(t for t, st in rows if st == LANDING)
    assert all(st in AIRBORNE for t, st in rows if t < t_landing)
    held = S.trial.mocap_silence_s + S.trial.silence_hover_s
    assert t_landing - t_silent >= held - 0.1
    assert rows[-1][1] == LANDED


def test_killing_serve_in_flight_fails_the_trial_with_the_reason_and_a_readable_bag(
    serve: Any, ros_env: dict[str, str], rospy_node: Any, tmp_path: Path, policy: Path
) -> None:
    h = serve("lab_2drone", sim_time=True, factor=FACTOR)
    nav = NavdataLog(rospy_node, "/ardrone1/ardrone/navdata")
    trial = start_trial(ros_env, tmp_path / "trial", policy)
    try:
        nav.wait_state(AIRBORNE, timeout_s=120)
        fly_for(6.0)
        h.proc.send_signal(signal.SIGKILL)
        h.proc.wait(timeout=30)
        _out, err = trial.communicate(timeout=120)
    finally:
        if trial.poll() is None:
            trial.kill()
        nav.sub.unregister()
    assert trial.returncode == 1, err
    s = summary(tmp_path / "trial")
    assert s["status"] == "failed"
    assert s["reason"].startswith("plant lost: /clock: stood still")
    assert not s["landed"]
    with open_bag(tmp_path / "trial" / s["bag"]) as bag:
        rec = read_recorded(bag)
    for body in ("ardrone1", "ardrone2"):
        b = rec.body(body)
        assert len(b.frames) > 0 and len(b.commands.t_s) > 0
        assert "takeoff" in b.requests.kinds


def test_sigterm_lands_every_drone_closes_the_bag_and_says_interrupted(
    serve: Any, ros_env: dict[str, str], rospy_node: Any, tmp_path: Path, policy: Path
) -> None:
    serve("lab_2drone", sim_time=True, factor=FACTOR)
    navs = [NavdataLog(rospy_node, f"/{n}/ardrone/navdata") for n in ("ardrone1", "ardrone2")]
    trial = start_trial(ros_env, tmp_path / "trial", policy)
    try:
        for nav in navs:
            nav.wait_state(AIRBORNE, timeout_s=120)
        fly_for(3.0)
        trial.send_signal(signal.SIGTERM)
        _out, err = trial.communicate(timeout=120)
        time.sleep(0.5)  # the last navdata of the landed drones
    finally:
        if trial.poll() is None:
            trial.kill()
        for nav in navs:
            nav.sub.unregister()
    assert trial.returncode == 130, err
    s = summary(tmp_path / "trial")
    assert s["status"] == "interrupted" and s["landed"]
    assert all(nav.last()[1] == LANDED for nav in navs)
    with open_bag(tmp_path / "trial" / s["bag"]) as bag:
        rec = read_recorded(bag)
    for body in ("ardrone1", "ardrone2"):
        assert rec.body(body).requests.kinds[-1] == "land"
