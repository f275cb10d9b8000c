"""``testbed bench mocap --quick`` runs end to end and reports the issue's figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

from testbed.cli import main


def test_bench_mocap_quick_writes_the_issue_keys(tmp_path: Path) -> None:
    out = tmp_path / "figures.json"
    assert (
        main(["bench", "mocap", "--quick", "--json", str(out), "--out", str(tmp_path / "run")]) == 0
    )
    figures = json.loads(out.read_text())
    for key in ("us_per_frame_emulator", "us_per_frame_filter", "core_share_2_bodies_240hz"):
        assert math.isfinite(figures[key]) and figures[key] > 0
    assert figures["us_per_frame_batch_step_numpy"] > 0
    # The names say what is timed: no "numpy filter" (no backend runs numpy) and no
    # before/after reference emulator.
    assert not any("filter_numpy" in k or "reference" in k or "speedup" in k for k in figures)
    for name in ("lab_2drone", "lab_2drone_faults"):
        assert figures[f"ms_per_sim_s_emulator_{name}"] > 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["figures"]["core_share_2_bodies_240hz"] == figures["core_share_2_bodies_240hz"]
