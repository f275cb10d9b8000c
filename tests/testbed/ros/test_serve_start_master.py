"""``testbed serve --start-master --duration S``: its own roscore, completed after S seconds."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mocap.bags import open_bag, read_recorded
from mocap.bags.messages import SCENARIO_TOPIC
from testbed.ros.environment import ros_available
from testbed.ros.master import master_answers


def test_private_master_duration_and_silenced_mocap(tmp_path):
    if not ros_available():
        if os.environ.get("CI"):
            pytest.fail("ROS 1 is missing in CI (`make ros`)")
        pytest.skip("ROS 1 not installed (`make ros`)")
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "testbed", "serve", "lab_2drone", "--start-master"]
    argv += ["--duration", "1.5", "--silence-mocap", "ardrone2@0.5"]
    argv += ["--quiet", "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["ended_by"] == "duration"
    assert s["master_uri"] in done.stdout
    assert not master_answers(s["master_uri"])  # stopped with serve
    with open_bag(s["bag"]) as bag:
        rec = read_recorded(bag)
        # The resolved scenario is stamped at the run's t = 0 (the bag's epoch clock).
        (start,) = list(bag.messages([SCENARIO_TOPIC]))
    t0 = start.stamp_ns / 1e9
    frames = {b.body: b.frames for b in rec.bodies}
    assert frames["ardrone1"].capture_time_s.max() - t0 > 1.4
    assert 0.4 < frames["ardrone2"].capture_time_s.max() - t0 < 0.5  # silent from 0.5 s
    assert np.all(np.diff(frames["ardrone1"].capture_time_s) > 0)
