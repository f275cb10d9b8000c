"""``testbed bench trial --quick`` runs the trial cases and writes the issue's figures (no timing asserted)."""

from __future__ import annotations

import json

from testbed.cli import main


def test_bench_trial_quick_writes_the_figures(tmp_path, capsys) -> None:
    out = tmp_path / "trial.json"
    assert (
        main(["bench", "trial", "--quick", "--json", str(out), "--out", str(tmp_path / "r")]) == 0
    )
    f = json.loads(out.read_text())
    for key in ("rtf_trial_full", "rtf_trial_no_recording", "rtf_trial_filterpy_filters"):
        assert f[key] > 0
    # The cases fly the same flight (same policy, seed and episode) whatever they record.
    assert (
        f["sim_s_trial_full"] == f["sim_s_trial_no_recording"] == f["sim_s_trial_filterpy_filters"]
    )
    assert f["ratio_to_bare_physics"] == f["rtf_trial_full"] / f["rtf_bare_physics"]
    assert f["writer_cpu_ms_per_sim_s"] > 0  # the bag was written by its own process
    parts = [k for k in f if k.startswith("ms_per_sim_s_") and k != "ms_per_sim_s_instrumented"]
    assert {"ms_per_sim_s_world", "ms_per_sim_s_filters", "ms_per_sim_s_recorder"} <= set(parts)
    # The parts and the rest add up to the instrumented run's whole (the rest is clamped at 0).
    total = sum(f[k] for k in parts)
    whole = f["ms_per_sim_s_instrumented"]
    assert abs(total - whole) <= 1e-6 * whole or f["ms_per_sim_s_trial_loop_rest"] == 0.0
    assert "rtf_trial_full" in capsys.readouterr().out
