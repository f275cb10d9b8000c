"""``testbed sweep --backend ray``: the same table as the local backend, on a real local Ray.

One local Ray instance with 2 CPUs serves the module (Ray's start-up is slow). The sweep runs
in this process against it, and once more from a separate ``testbed`` process joining it by
``--address``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# Read by ray at import: a local instance then binds loopback only (see testbed.sweep.backends).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
ray = pytest.importorskip(
    "ray", reason="the optional Ray extra is not installed (pip install .[ray])"
)

from scenarios import InputError  # noqa: E402
from testbed.cli import build_parser  # noqa: E402

SPEC = """\
command = "learn"
scenario = "lab_2drone"
args = ["--episodes", "2", "--quiet"]
seeds = [3, 4]
figures = ["greedy_success_rate", "greedy_mean_steps", "steps_per_episode"]

[set]
"learner.eval_starts" = 10
"learner.eval_max_steps" = 20

[[points]]
"learner.alpha" = 0.2
"learner.gamma" = 0.8
"""


@pytest.fixture(scope="module")
def local_ray() -> Iterator[str]:
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def sweep(*args: str | Path) -> int:
    ns = build_parser().parse_args(["sweep", *map(str, args)])
    return int(ns._run(ns))


def test_ray_backend_gives_the_local_table(local_ray: str, tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    assert sweep(spec, "--out", tmp_path / "local", "--workers", "2", "--quiet") == 0
    assert sweep(spec, "--backend", "ray", "--out", tmp_path / "ray", "--quiet") == 0
    local = (tmp_path / "local" / "table.csv").read_text()
    assert (tmp_path / "ray" / "table.csv").read_text() == local
    assert local.count("completed") == 2
    summary = json.loads((tmp_path / "ray" / "summary.json").read_text())
    assert summary["backend"] == "ray" and summary["status"] == "completed"
    assert summary["runs_completed"] == 2 and summary["runs_skipped"] == 0
    # Ray ran the real command: each run folder holds the learn run's own files.
    for run in (tmp_path / "ray" / "runs").iterdir():
        assert (run / "policy.npz").is_file()
        assert json.loads((run / "summary.json").read_text())["command"] == "learn"

    # A separate testbed process joins the running cluster by its address.
    joined = tmp_path / "joined"
    cmd = [sys.executable, "-m", "testbed", "sweep", str(spec), "--backend", "ray"]
    cmd += ["--address", local_ray, "--workers", "2", "--out", str(joined), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (joined / "table.csv").read_text() == local


def test_unreachable_ray_address_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    with pytest.raises(InputError, match=r"--address 127.0.0.1:9: cannot connect to a Ray cluster"):
        sweep(spec, "--backend", "ray", "--address", "127.0.0.1:9", "--out", tmp_path / "x")
