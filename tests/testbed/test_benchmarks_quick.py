"""Every ``testbed bench NAME --quick`` runs end to end and writes its figures (no timing asserted).

``physics``, ``mocap`` and ``trial`` have their smoke tests beside their subsystems
(``test_drone_bench.py``, ``tests/mocap/test_filter_benchmark.py``, ``test_trial_bench.py``),
``fit`` in ``test_fit_kernels.py`` (on a short bag it records);
the others are here. Each checks a required subset of the figures' keys (benchmarks may add
more), that the figures are finite numbers, and the run folder's summary.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from testbed.cli import main
from testbed.commands.bench import benchmark_modules

# Smoke tests elsewhere (see the module doc).
TESTED_ELSEWHERE = frozenset({"physics", "mocap", "trial", "fit"})

# Per benchmark: options beyond --quick that keep the smoke run short, and the figures it must
# write. None-valued figures are allowed only where listed in OPTIONAL_NONE.
QUICK: dict[str, tuple[list[str], frozenset[str]]] = {
    "agents": (
        [],
        frozenset(
            {
                "rounds_per_s_inprocess",
                "rounds_per_s_processes",
                "ratio_inprocess_to_processes",
                "agent_startup_s",
                "same_decisions",
            }
        ),
    ),
    "bags": (
        ["--bags-seconds", "1"],
        frozenset(
            {
                "write_msgs_per_s_mcap",
                "read_msgs_per_s_mcap",
                "write_msgs_per_s_sqlite3",
                "read_msgs_per_s_sqlite3",
                "write_msgs_per_s_ros1",
                "read_msgs_per_s_ros1",
                "messages_per_sim_s",
                "recording_ms_per_sim_s_inline",
                "recording_ms_per_sim_s_process",
                "writer_process_cpu_ms_per_sim_s",
                "simulated_s",
            }
        ),
    ),
    "learner": (
        [],
        frozenset(
            {
                "steps_per_s_lab_2drone",
                "steps_per_s_paper_sim_3uav",
                "steps_per_s_lab_2drone_compiled",
                "steps_per_s_paper_sim_3uav_compiled",
                "speedup_compiled_lab_2drone",
                "theta_bytes_per_agent_paper_sim_3uav_rbf_paper",
                "steps_per_s_paper_sim_3uav_lp",
                "lps_per_step_paper_sim_3uav_lp",
                "steps_per_s_paper_sim_3uav_lp_cached",
                "ce_us_simplex_fresh",
                "ce_us_highspy_fresh",
                "ce_us_closed_form",
                "ce_us_highspy",
                "ce_us_cvxpy",
                "ce_us_osqp",
                "ratio_highspy_over_closed_form",
                "theta_bytes_per_agent_lab_2drone",
                "theta_bytes_per_agent_paper_sim_3uav",
            }
        ),
    ),
    "sweep": (
        [],
        frozenset(
            {
                "runs",
                "runs_per_min_local_1",
                "runs_per_min_local_2",
                "speedup_local",
                "runs_per_min_ray_2",
                "ray_startup_s",
                "same_table",
            }
        ),
    ),
    "tune": (
        [],
        frozenset(
            {
                "tune_wall_s_warm",
                "tune_cpu_s_warm",
                "design_s_serial",
                "design_s_pool",
                "pool_start_s_spawn",
                "pool_start_s_fork",
                "candidates_flown",
                "candidates_per_s",
                "candidates_per_s_1_worker",
                "speedup_2_workers",
                "cpu_s_per_candidate",
                "numpy_candidates_per_s",
                "step_info_candidates_per_s",
            }
        ),
    ),
    "serve": (
        ["--serve-seconds", "2"],
        frozenset(
            {
                "cpu_share_real_time_2_drones",
                "cpu_share_serve_process",
                "cpu_share_bag_writer",
                "unpaced_real_time_factor",
                "load_avg_1min",
            }
        ),
    ),
}
# Ray is not measured by a --quick sweep (the Ray path has its own tests).
OPTIONAL_NONE = frozenset({"runs_per_min_ray_2", "ray_startup_s"})
# Figures that are counts or flags: >= 0, not necessarily > 0.
MAY_BE_ZERO = frozenset({"ray_startup_s"})


def test_every_benchmark_has_a_smoke_test() -> None:
    registered = set(benchmark_modules())
    assert registered - TESTED_ELSEWHERE - set(QUICK) == set()


def _figures(name: str, tmp_path: Path) -> dict[str, Any]:
    if name not in benchmark_modules():
        pytest.skip(f"bench {name} is not in this tree")
    out = tmp_path / f"{name}.json"
    options = QUICK[name][0]
    argv = ["bench", name, "--quick", *options, "--json", str(out), "--out", str(tmp_path / "r")]
    assert main(argv) == 0
    figures: dict[str, Any] = json.loads(out.read_text())
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["figures"] == figures
    missing = QUICK[name][1] - set(figures)
    assert not missing, f"bench {name}: figures missing: {sorted(missing)}"
    for key in QUICK[name][1]:
        value = figures[key]
        if value is None:
            assert key in OPTIONAL_NONE, key
            continue
        assert isinstance(value, int | float) and math.isfinite(value), (key, value)
        assert value >= 0 if key in MAY_BE_ZERO else value > 0, (key, value)
    return figures


def test_bench_agents_quick(tmp_path: Path) -> None:
    f = _figures("agents", tmp_path)
    assert f["same_decisions"] == 1.0  # both teams took exactly the same steps


def test_bench_bags_quick(tmp_path: Path) -> None:
    f = _figures("bags", tmp_path)
    assert f["simulated_s"] == 1.0


def test_bench_learner_quick(tmp_path: Path) -> None:
    f = _figures("learner", tmp_path)
    for solver in ("closed_form", "highspy"):
        assert f[f"ce_{solver}_failures"] == 0, solver  # exact solvers never refuse
    assert f["lps_per_step_paper_sim_3uav_lp"] >= 0.95  # a fresh LP every step


def test_bench_sweep_quick(tmp_path: Path) -> None:
    f = _figures("sweep", tmp_path)
    assert f["same_table"] == 1.0  # 1 and 2 workers give the same table
    assert f["runs_per_min_ray_2"] is None  # not measured by a smoke run


def test_bench_tune_quick(tmp_path: Path) -> None:
    f = _figures("tune", tmp_path)
    assert f["candidates_flown"] >= 2


def test_bench_serve_quick(tmp_path: Path) -> None:
    f = _figures("serve", tmp_path)
    assert f["serve_sim_s"] == 2.0
    assert 0 < f["cpu_share_real_time_2_drones"] < 2.0
    assert f["cpu_share_target"] == 0.25
