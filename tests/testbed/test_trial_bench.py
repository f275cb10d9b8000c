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
    for key in (
        "rtf_trial_full",
        "rtf_trial_no_recording",
        "rtf_trial_filterpy_filters",
        "rtf_trial_live",
    ):
        assert f[key] > 0
    assert f["live_cost_fraction"] < 1.0
    # The cases fly the same flight (same policy, seed and episode) whatever they record.
    assert (
        f["sim_s_trial_full"] == f["sim_s_trial_no_recording"] == f["sim_s_trial_filterpy_filters"]
    )
    assert f["sim_s_trial_live"] == f["sim_s_trial_full"]
    assert 0 < f["ratio_to_bare_physics"] < float("inf")
    assert f["writer_cpu_ms_per_sim_s"] > 0  # the bag was written by its own process
    timed = ("world", "mocap_emulator", "filters", "controller", "recorder", "learner")
    # Every timed part ran (a part at 0 ms means its method was bypassed, and the breakdown
    # misattributes its time to the rest) ...
    for part in timed:
        assert f[f"ms_per_sim_s_{part}"] > 0, part
    # ... and the timed parts fit in the instrumented run's wall time with some left for the
    # trial loop itself: a part timed twice (one wrapped method inside another) would not.
    whole = f["ms_per_sim_s_instrumented"]
    assert sum(f[f"ms_per_sim_s_{part}"] for part in timed) < whole
    assert f["ms_per_sim_s_trial_loop_rest"] > 0
    assert "rtf_trial_full" in capsys.readouterr().out
