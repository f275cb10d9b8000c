"""``testbed bench serve --quick``: a smoke run writing the issue's figures."""

from __future__ import annotations

import json
import os

import pytest

from testbed.cli import main
from testbed.ros.environment import ros_available


def test_bench_serve_quick_writes_its_keys(tmp_path, capsys):
    if not ros_available():
        if os.environ.get("CI"):
            pytest.fail("ROS 1 is missing in CI (`make ros`)")
        pytest.skip("ROS 1 not installed (`make ros`)")
    out = tmp_path / "figures.json"
    code = main(
        [
            "bench",
            "serve",
            "--quick",
            "--serve-seconds",
            "2",
            "--json",
            str(out),
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert code == 0, capsys.readouterr().err
    figures = json.loads(out.read_text())
    for key in ("cpu_share_real_time_2_drones", "max_real_time_factor", "load_avg_1min"):
        assert isinstance(figures[key], float), key
    assert 0 < figures["cpu_share_real_time_2_drones"] < 2.0
    assert figures["max_real_time_factor"] > 0
    assert figures["cpu_share_target"] == 0.25
