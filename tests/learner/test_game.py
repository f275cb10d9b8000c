"""The coverage game: FOV rule at its boundaries, moves, collisions, f, o, GR, brute force."""

from __future__ import annotations

import numpy as np
import pytest

from learner.game import CoverageGame, GridGeometry, coverage_counts
from scenarios import load_scenario, with_overrides


@pytest.fixture(scope="module")
def lab() -> CoverageGame:
    return CoverageGame(load_scenario("lab_2drone"))


def test_coverage_rule_boundaries() -> None:
    tan = np.tan(np.radians([30.0, 30.0]))
    z = 1.0
    h = z * tan[0]
    pos = np.array([[0.0, 0.0, z]])
    pts = np.array([[h, 0.0], [h + 1e-6, 0.0], [-h, h], [0.0, -h - 1e-6], [h, h], [-h - 1e-6, -h]])
    f, o, mask = coverage_counts(pos, pts, tan)
    # |q - c| <= z tan(theta) on each axis, edges included (square FOV).
    assert mask[0].tolist() == [True, False, True, False, True, False]
    assert f.tolist() == [3] and o.tolist() == [0]


def test_coverage_per_axis_angles_and_altitude() -> None:
    tan = np.tan(np.radians([10.0, 40.0]))
    pos = np.array([[1.0, 2.0, 2.0]])
    pts = np.array(
        [
            [1.0 + 2 * tan[0] * 0.999, 2.0],  # inside along x (theta_1)
            [1.0, 2.0 + 2 * tan[1] * 0.999],  # inside along y (theta_2)
            [1.0 + 2 * tan[0] * 1.5, 2.0],  # outside along x, though inside theta_2's width
        ]
    )
    _, _, mask = coverage_counts(pos, pts, tan)
    assert mask[0].tolist() == [True, True, False]
    # Higher is wider: the last point is covered from twice the altitude.
    _, _, mask2 = coverage_counts(np.array([[1.0, 2.0, 4.0]]), pts[2:], tan)
    assert mask2[0, 0]


def test_overlap_counts_field_and_cells() -> None:
    tan = np.array([1.0, 1.0])
    pos = np.array([[0.0, 0.0, 1.0], [1.5, 0.0, 1.0], [10.0, 10.0, 1.0]])
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.0]])
    f, o, _ = coverage_counts(pos, pts, tan)
    assert f.tolist() == [3, 2, 0]
    assert o.tolist() == [2, 2, 0]  # (1, 0) and (0.5, 0) are seen by both
    grid = np.array([[0.75, 0.5], [5.0, 5.0]])
    _, o2, _ = coverage_counts(pos, pts, tan, overlap_points_m=grid)
    assert o2.tolist() == [1, 1, 0]


def test_discrete_table_matches_continuous_rule(lab: CoverageGame) -> None:
    pos = lab.geo.cell_to_m(lab.cells)
    for k in range(0, lab.n_cells, 7):
        f, _, mask = coverage_counts(pos[k : k + 1], lab.points_m, lab.tan_half)
        assert int(f[0]) == int(lab.f_counts[k])
        assert (mask[0] == lab.cover_table[k]).all()


def test_cell_metres_round_trip(lab: CoverageGame) -> None:
    geo = lab.geo
    m = geo.cell_to_m(lab.cells)
    assert (geo.snap(m) == lab.cells).all()
    g = lab.scenario.grid
    assert np.allclose(
        m[0],
        [
            g.origin_m[0] + 0.5 * g.cell_size_m,
            g.origin_m[1] + 0.5 * g.cell_size_m,
            g.level_height_m,
        ],
    )
    noisy = m + np.array([0.3 * g.cell_size_m, -0.3 * g.cell_size_m, 0.3 * g.level_height_m])
    assert (geo.snap(noisy) == lab.cells).all()
    far = geo.snap(np.array([[-100.0, 100.0, -5.0]]))
    assert far.tolist() == [[0, g.ny - 1, 0]]
    assert isinstance(GridGeometry.from_scenario(lab.scenario), GridGeometry)


def test_moves_and_borders(lab: CoverageGame) -> None:
    nx, ny, nz = lab.shape
    state = np.array([[0, 0, 0], [nx - 1, ny - 1, nz - 1]])
    # S, W and down take UAV 0 out of the space: it stays; N, E, up for UAV 1 likewise.
    for a0, a1 in ((1, 0), (3, 2), (5, 4)):
        assert (lab.step_cells(state, [a0, a1]) == state).all()
    nxt = lab.step_cells(state, [0, 1])  # N and S: both move
    assert nxt.tolist() == [[0, 1, 0], [nx - 1, ny - 2, nz - 1]]
    nxt = lab.step_cells(state, [4, 5])
    assert nxt.tolist() == [[0, 0, 1], [nx - 1, ny - 1, nz - 2]]


def test_collisions_never_share_a_cell(lab: CoverageGame) -> None:
    # Both aim at the same cell: the higher rank (UAV 0, rank 1) gets it, the other stays.
    state = np.array([[2, 2, 1], [4, 2, 1]])
    assert lab.step_cells(state, [2, 3]).tolist() == [[3, 2, 1], [4, 2, 1]]
    # Swapping through each other is refused.
    state = np.array([[2, 2, 1], [3, 2, 1]])
    assert lab.step_cells(state, [2, 3]).tolist() == state.tolist()
    # Moving into a cell being vacated by a lower rank that has not moved yet is refused too.
    assert lab.step_cells(state, [2, 2]).tolist() == [[2, 2, 1], [4, 2, 1]]
    rng = np.random.default_rng(0)
    for _ in range(300):
        s = lab.random_state(rng)
        n = lab.step_cells(s, rng.integers(0, 6, size=2))
        assert len({tuple(c) for c in n.tolist()}) == 2


def test_rank_order_decides_collisions() -> None:
    s = load_scenario("lab_2drone")
    data = s.model_dump(mode="json", exclude_none=True)
    data["uavs"][0]["rank"], data["uavs"][1]["rank"] = 2, 1
    from scenarios import scenario_from_dict

    g = CoverageGame(scenario_from_dict(data))
    state = np.array([[2, 2, 1], [4, 2, 1]])
    assert g.step_cells(state, [2, 3]).tolist() == [[2, 2, 1], [3, 2, 1]]


def test_global_reward_and_counts(lab: CoverageGame) -> None:
    covers = lab.full_cover_configurations()
    a, b = covers[0]
    good = lab.cells[[a, b]]
    f, o = lab.counts(good)
    assert f.sum() == lab.n_points and o.sum() == 0
    assert lab.global_reward(good) == pytest.approx(0.1)
    assert lab.success_flat([a, b])
    top = lab.shape[2] - 1
    overlap = np.array([[3, 3, top], [3, 4, top]])  # both high over the middle
    f, o = lab.counts(overlap)
    assert o.sum() > 0 and o[0] == o[1]
    assert lab.global_reward(overlap) == 0.0
    miss = np.array([[0, 0, 0], [6, 6, 0]])  # low in the corners: nothing covered
    f, o = lab.counts(miss)
    assert f.sum() == 0 and lab.global_reward(miss) == 0.0
    # fb below the field: partial coverage is enough.
    partial = CoverageGame(lab.scenario, coverage_bound=1)
    one = lab.cells[[int(np.flatnonzero(lab.f_counts == 1)[0]), 0]]
    if partial.counts(one)[1].sum() == 0:
        assert partial.global_reward(one) == pytest.approx(0.1)


def test_overlap_on_cells_is_stricter() -> None:
    s = load_scenario("lab_2drone")
    field = CoverageGame(s)
    cells = CoverageGame(s, overlap_on="cells")
    a = set(field.full_cover_configurations())
    b = set(cells.full_cover_configurations())
    assert b <= a


@pytest.mark.parametrize("name", ["lab_2drone", "paper_sim_3uav"])
def test_shipped_fields_coverable_without_overlap(name: str) -> None:
    g = CoverageGame(load_scenario(name))
    covers = g.full_cover_configurations()
    assert covers, g.describe_cover()
    for cfg in covers[:: max(1, len(covers) // 50)]:
        state = g.cells[list(cfg)]
        f, o = g.counts(state)
        assert f.sum() >= g.fb and o.sum() == 0


def test_brute_force_against_exhaustive_pairs() -> None:
    g = CoverageGame(load_scenario("lab_2drone"))
    brute = set()
    for a in range(g.n_cells):
        for b in range(a + 1, g.n_cells):
            if g.success(g.cells[[a, b]]):
                brute.add((a, b))
    assert brute == set(g.full_cover_configurations())


def test_uncoverable_field_detected() -> None:
    s = load_scenario("lab_2drone")
    wide = ["#######", "#.....#", ".......", ".......", ".......", "#.....#", "#######"]
    g = CoverageGame(with_overrides(s, {"field.mask": wide}))
    assert not g.coverable()
    assert "no configuration" in g.describe_cover()
