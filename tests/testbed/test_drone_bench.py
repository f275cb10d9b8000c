"""``testbed bench physics --quick`` runs and writes the issue's figures (no timing asserted)."""

from __future__ import annotations

import json

from testbed.cli import main


def test_bench_physics_quick_writes_the_figures(tmp_path, capsys) -> None:
    out = tmp_path / "physics.json"
    assert (
        main(["bench", "physics", "--quick", "--json", str(out), "--out", str(tmp_path / "r")]) == 0
    )
    figures = json.loads(out.read_text())
    for key in ("rtf_1_drone", "rtf_2_drones", "rtf_4_drones", "rtf_bare_2_drones"):
        assert figures[key] > 0
    assert figures["ratio_2_drones"] == figures["rtf_2_drones"] / figures["rtf_bare_2_drones"]
    assert "rtf_2_drones" in capsys.readouterr().out
