"""The ROS plant's battery and take-off rules end to end: ``trial --plant ros`` against a served
lab with a rehearsal fault (real roscore, ``testbed serve`` and the trial as subprocesses).

- ``serve --battery 14`` (below the scenario's 15 % landing limit): the drones land as soon as
  they are airborne, and the trial ends failed naming the rule;
- ``serve --ignore-takeoff ardrone2``: ardrone2 never leaves its pad, the trial aborts after
  ``takeoff_answer_s`` and lands every drone; serve counts the take-offs it ignored.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from scenarios import load_scenario
from testbed.ros.navdata import navdata_class
from testbed.trial.run import prepare_team

FACTOR = 3.0
TAKING_OFF, FLYING, HOVERING, LANDED = 6, 3, 4, 2
S = load_scenario("lab_2drone")


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("policy")
    prepare_team(S, None, out)
    return out / "policy.npz"


class States:
    """Every navdata state of one drone, in the order heard (the test's own subscriber)."""

    def __init__(self, rospy: Any, drone: str) -> None:
        self.seen: list[int] = []
        self.lock = threading.Lock()
        self.sub = rospy.Subscriber(f"/{drone}/ardrone/navdata", navdata_class(), self._on)

    def _on(self, msg: Any) -> None:
        with self.lock:
            if not self.seen or self.seen[-1] != msg.state:
                self.seen.append(int(msg.state))

    def changes(self) -> list[int]:
        with self.lock:
            return list(self.seen)


def run_trial(env: dict[str, str], out: Path, policy: Path) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "testbed", "trial", "lab_2drone", "--plant", "ros"]
    argv += ["--policy", str(policy), "--episodes", "1", "--no-learn", "--greedy", "--quiet"]
    argv += ["--out", str(out)]
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)


def summary(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return data


def settle(states: list[States], timeout_s: float = 30.0) -> None:
    """Until every drone reports landed again (the trial's last land requests)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(st.changes()[-1:] == [LANDED] for st in states):
            return
        time.sleep(0.05)


def test_low_battery_lands_the_drones_and_fails_the_trial_with_the_rule(
    serve: Any, ros_env: dict[str, str], rospy_node: Any, tmp_path: Path, policy: Path
) -> None:
    serve("lab_2drone", "--battery", "14", sim_time=True, factor=FACTOR)
    states = [States(rospy_node, d) for d in ("ardrone1", "ardrone2")]
    try:
        done = run_trial(ros_env, tmp_path / "trial", policy)
        settle(states)
    finally:
        for st in states:
            st.sub.unregister()
    assert done.returncode == 1, done.stderr
    s = summary(tmp_path / "trial")
    assert s["status"] == "failed" and s["landed"]
    limit = S.trial.battery_land_percent
    # The first drone whose navdata the rule sees names the stop (either, by arrival order).
    first = s["reason"].removeprefix("safety: ").split(":")[0]
    assert first in ("ardrone1", "ardrone2"), s["reason"]
    assert s["reason"] == f"safety: {first}: battery 14 % below {limit} %: landed"
    for d in ("ardrone1", "ardrone2"):
        assert any(f"{d}: battery 14 %" in e for e in s["safety_events"]), s["safety_events"]
    assert f"safety: {first}: battery 14 %" in done.stderr.strip().splitlines()[-1]
    for st in states:
        seen = st.changes()
        # Off the pad, then down at once (landed from the take-off): never a flight.
        assert seen[0] == LANDED and TAKING_OFF in seen and seen[-1] == LANDED, seen
        assert FLYING not in seen and HOVERING not in seen, seen


def test_a_drone_ignoring_take_off_aborts_the_trial_and_lands_every_drone(
    serve: Any, ros_env: dict[str, str], rospy_node: Any, tmp_path: Path, policy: Path
) -> None:
    h = serve("lab_2drone", "--ignore-takeoff", "ardrone2", sim_time=True, factor=FACTOR)
    states = {d: States(rospy_node, d) for d in ("ardrone1", "ardrone2")}
    try:
        done = run_trial(ros_env, tmp_path / "trial", policy)
        settle(list(states.values()))
    finally:
        for st in states.values():
            st.sub.unregister()
    assert done.returncode == 1, done.stderr
    s = summary(tmp_path / "trial")
    assert s["status"] == "failed" and s["landed"]
    wait = S.trial.takeoff_answer_s
    assert s["reason"] == (
        f"safety: ardrone2: did not answer take-off (navdata still landed {wait} s after "
        "the request): abort, landing every drone"
    )
    assert states["ardrone2"].changes() == [LANDED]
    one = states["ardrone1"].changes()
    assert TAKING_OFF in one and one[-1] == LANDED, one
    assert h.stop() == 130  # SIGTERM: serve lands, writes its summary and says interrupted
    assert h.summary()["ignored_takeoffs"]["ardrone2"] >= 1
    assert "ardrone1" not in h.summary()["ignored_takeoffs"]
