"""``testbed bench tune --quick`` runs and writes the figures under their names."""

from __future__ import annotations

import json

from testbed.cli import main


def test_bench_tune_quick_writes_its_figures(tmp_path) -> None:
    out = tmp_path / "figures.json"
    assert main(["bench", "tune", "--quick", "--json", str(out), "--out", str(tmp_path / "r")]) == 0
    fig = json.loads(out.read_text())
    assert {
        "tune_wall_s_warm",
        "tune_cpu_s_warm",
        "design_s_serial",
        "design_s_pool",
        "speedup_design_pool",
        "pool_start_s_spawn",
        "pool_start_s_fork",
        "candidates_per_s",
        "speedup_2_workers",
        "numpy_candidates_per_s",
    } <= set(fig)
    assert fig["candidates_flown"] == 4
    assert all(fig[k] > 0 for k in ("tune_wall_s_warm", "design_s_pool", "pool_start_s_fork"))
