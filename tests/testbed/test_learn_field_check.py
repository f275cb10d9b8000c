"""``testbed learn``'s field check: a field one UAV covers is warned about and reported."""

from __future__ import annotations

import logging

import pytest

from scenarios import load_scenario, with_overrides
from testbed.learning.run import learn_run

# The field lab_2drone shipped first: its 13 markers fit in one top-level 5 x 5 footprint.
ONE_DRONE_FIELD = [".......", ".###...", ".###...", "..#.##.", "...###.", "....#..", "......."]


def test_learn_warns_and_its_summary_says_so(tmp_path, caplog: pytest.LogCaptureFixture) -> None:
    s = with_overrides(
        load_scenario("lab_2drone"),
        {"field.mask": ONE_DRONE_FIELD, "learner.eval_starts": 2, "learner.eval_max_steps": 5},
    )
    with caplog.at_level(logging.WARNING):
        summary = learn_run(s, "fsr", 2, tmp_path / "learn", source="one.toml")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and warnings[0].startswith("one.toml: field.mask: 1 UAV(s)")
    assert summary["fewer_uavs_can_cover"] is True and summary["min_team_size"] == 1
    assert summary["solo_cover_cells"] == [[3, 3, 3]]
