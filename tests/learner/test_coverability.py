"""The field check: full covers, solo cover cells and the smallest team, against brute force."""

from __future__ import annotations

import itertools
import logging

import pytest

from learner.coverability import can_cover_with, cover_check, log_cover, min_team_size
from learner.game import CoverageGame
from scenarios import ScenarioError, load_scenario, with_overrides

# The field lab_2drone shipped first: its 13 markers fit in one top-level 5 x 5 footprint.
ONE_DRONE_FIELD = [".......", ".###...", ".###...", "..#.##.", "...###.", "....#..", "......."]


@pytest.mark.parametrize("name", ["lab_2drone", "lab_2drone_faults"])
def test_lab_field_needs_both_drones(name: str) -> None:
    """By brute force over every cell and every pair of cells: no UAV covers the field alone,
    and in every goal configuration each of the two drones covers part of the field."""
    g = CoverageGame(load_scenario(name))
    for k in range(g.n_cells):
        assert int(g.cover_table[k].sum()) < g.n_points, f"one UAV covers all from {g.cells[k]}"
    goals = []
    for a, b in itertools.combinations(range(g.n_cells), 2):
        state = g.cells[[a, b]]
        if g.success(state):
            f, _ = g.counts(state)
            assert (f > 0).all(), f"one drone covers nothing at {state.tolist()}"
            goals.append((a, b))
    assert set(goals) == set(g.full_cover_configurations())
    # Enough goal configurations to learn (the trial reaches its goal within 60 steps).
    assert len(goals) >= 40
    cover = cover_check(g, name)
    assert cover["cover_configurations"] == len(goals)
    assert cover["solo_cover_cells"] == [] and cover["solo_cover_configurations"] == 0
    assert cover["idle_uav_configurations"] == 0
    assert cover["min_team_size"] == 2 and cover["fewer_uavs_can_cover"] is False


def test_one_drone_field_reported() -> None:
    s = with_overrides(load_scenario("lab_2drone"), {"field.mask": ONE_DRONE_FIELD})
    g = CoverageGame(s)
    cover = cover_check(g, "old")
    assert cover["solo_cover_cells"] == [[3, 3, 3]]
    solo_flat = g.flat((3, 3, 3))
    brute = [c for c in g.full_cover_configurations() if solo_flat in c]
    assert cover["solo_cover_configurations"] == len(brute) > 0
    # With two UAVs, one idle UAV means the other covers everything.
    assert cover["idle_uav_configurations"] == len(brute)
    assert cover["min_team_size"] == 1 and cover["fewer_uavs_can_cover"] is True


def test_min_team_size_by_brute_force() -> None:
    """can_cover_with against enumerating every set of k cells (three UAVs, a small grid)."""
    base = load_scenario("paper_sim_3uav")
    mask = ["##.....", "##.....", ".......", ".......", ".......", ".....##", ".....##"]
    s = with_overrides(base, {"field.mask": mask, "grid.nz": 2})
    g = CoverageGame(s)
    brute = {
        k: any(g.success_flat(list(c)) for c in itertools.combinations(range(g.n_cells), k))
        for k in (1, 2, 3)
    }
    for k, ok in brute.items():
        assert can_cover_with(g, k) == ok
    assert min_team_size(g) == min(k for k, ok in brute.items() if ok)
    assert brute[3]
    cover = cover_check(g, "corners")
    idle = sum(1 for cfg in g.full_cover_configurations() if (g.f_counts[list(cfg)] == 0).any())
    assert cover["idle_uav_configurations"] == idle > 0
    assert cover["fewer_uavs_can_cover"] is True


def test_warning_is_one_line(caplog: pytest.LogCaptureFixture) -> None:
    s = with_overrides(load_scenario("lab_2drone"), {"field.mask": ONE_DRONE_FIELD})
    g = CoverageGame(s)
    with caplog.at_level(logging.INFO, logger="learner.coverability"):
        log_cover(cover_check(g, "old.toml"), g.m, "old.toml")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert warnings[0].startswith("old.toml: field.mask: 1 UAV(s) suffice")
    caplog.clear()
    lab = CoverageGame(load_scenario("lab_2drone"))
    with caplog.at_level(logging.INFO, logger="learner.coverability"):
        log_cover(cover_check(lab, "lab"), lab.m, "lab")
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def test_uncoverable_field_refused() -> None:
    wide = ["#######", "#.....#", ".......", ".......", ".......", "#.....#", "#######"]
    g = CoverageGame(with_overrides(load_scenario("lab_2drone"), {"field.mask": wide}))
    with pytest.raises(ScenarioError, match="field.mask"):
        cover_check(g, "wide")
