"""``[filter] backend``: "filterpy" or "compiled"; anything else is refused in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from scenarios import ScenarioError, load_scenario, with_overrides


@pytest.mark.parametrize("backend", ["numpy", "scipy"])
def test_other_backends_are_refused(backend: str) -> None:
    with pytest.raises(
        ScenarioError, match="filter.backend: Input should be 'filterpy' or 'compiled'"
    ):
        with_overrides(load_scenario("lab_2drone"), {"filter.backend": backend})


def test_a_scenario_file_naming_a_dropped_backend_is_one_line_exit_2(tmp_path: Path) -> None:
    f = tmp_path / "old.toml"
    f.write_text('extends = "lab_2drone"\n\n[filter]\nbackend = "numpy"\n')
    r = subprocess.run(
        [sys.executable, "-m", "testbed", "tune", str(f), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "old.toml" in lines[0] and "filter.backend" in lines[0], r.stderr
    assert "'filterpy' or 'compiled'" in lines[0] and "numpy" in lines[0]
