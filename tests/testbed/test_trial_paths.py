"""The trial's safe move order: paths that come too close are flown one after the other, in rank order."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.trial.paths import NoSafePathError, schedule_moves, segment_distance

HULL = 0.515
CLEAR = 0.815  # world.min_separation_m 0.3 + hull 0.515 (lab_2drone)
# Cell centres of a 0.6 m grid on two levels: where a drone may step aside.
LATTICE = np.array(
    [[x, y, z] for x in np.arange(-3, 4) * 0.6 for y in np.arange(-3, 4) * 0.6 for z in (1.0, 1.62)]
)


def _sampled_distance(p0, p1, q0, q1, k=401):
    s = np.linspace(0, 1, k)[:, None]
    a = p0 + s * (p1 - p0)
    b = q0 + s * (q1 - q0)
    return np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2))


def test_segment_distance_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(40):
        p0, p1, q0, q1 = rng.uniform(-2, 2, (4, 3))
        assert segment_distance(p0, p1, q0, q1) == pytest.approx(
            _sampled_distance(p0, p1, q0, q1), abs=5e-3
        )
    # Degenerate cases: points, and parallel segments.
    z = np.zeros(3)
    e = np.array([1.0, 0.0, 0.0])
    assert segment_distance(z, z, e, e) == pytest.approx(1.0)
    up = np.array([0.0, 0.6, 0.0])
    assert segment_distance(z, e, z + up, e + up) == pytest.approx(0.6)
    assert segment_distance(z, e, e * 2, e * 2) == pytest.approx(1.0)


def test_a_swap_of_neighbours_steps_aside_in_rank_order():
    a = np.array([0.0, 0.0, 1.0])
    b = np.array([0.6, 0.0, 1.0])
    start = np.stack([a, b])
    goal = np.stack([b, a])
    # Rank order: drone 1 first. A straight swap cannot be made safe by order alone
    # (each would end where the other hovers), so drone 1 first steps aside.
    waves = schedule_moves(start, goal, [1, 0], CLEAR, via_points_m=LATTICE, floor_m=HULL)
    assert len(waves) >= 3  # aside, across, back
    assert waves, "a swap needs at least one wave"
    assert 1 in waves[0].movers and 0 not in waves[0].movers
    _assert_safe(start, waves)
    np.testing.assert_allclose(waves[-1].targets, goal)


def test_crossing_paths_are_sequential_and_far_apart_paths_simultaneous():
    start = np.array([[-1.0, 0.0, 1.0], [0.0, -1.0, 1.0]])
    goal = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])  # they cross at the origin
    waves = schedule_moves(start, goal, [0, 1], CLEAR, floor_m=HULL)
    assert waves[0].movers == (0,)
    _assert_safe(start, waves)
    far_start = np.array([[-2.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    far_goal = far_start + np.array([0.0, 0.6, 0.0])
    waves = schedule_moves(far_start, far_goal, [0, 1], CLEAR, floor_m=HULL)
    assert len(waves) == 1 and set(waves[0].movers) == {0, 1}


def test_a_one_cell_move_next_to_a_hovering_drone_is_allowed():
    # Adjacent cells (0.6 m, closer than the clearance) are allowed at rest: the grid's rule.
    start = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 1.0]])
    goal = np.array([[0.6, 0.0, 1.0], [0.0, 0.6, 1.0]])
    waves = schedule_moves(start, goal, [0, 1], CLEAR, floor_m=HULL)
    assert len(waves) == 1 and waves[0].movers == (0,)


def test_a_move_onto_a_hovering_drone_is_never_allowed():
    start = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 1.0]])
    goal = np.array([[0.6, 0.0, 1.0], [0.6, 0.0, 1.0]])  # drone 1 stays where drone 0 goes
    with pytest.raises(NoSafePathError, match="nor step aside"):
        schedule_moves(start, goal, [0, 1], CLEAR, floor_m=HULL)


def test_a_path_through_a_hovering_drone_takes_a_detour():
    start = np.array([[-1.5, 0.0, 1.0], [0.0, 0.0, 1.0]])
    goal = np.array([[1.5, 0.0, 1.0], [0.0, 0.0, 1.0]])  # drone 1 hovers on the way
    via = np.array([[x, y, z] for x in (-1.5, 0, 1.5) for y in (-1.2, 0, 1.2) for z in (1.0, 2.0)])
    waves = schedule_moves(start, goal, [0, 1], CLEAR, via_points_m=via, floor_m=HULL)
    assert len(waves) == 2 and all(w.movers == (0,) for w in waves)
    _assert_safe(start, waves)
    np.testing.assert_allclose(waves[-1].targets, goal)


def test_no_safe_path_is_refused_with_the_drones_named():
    start = np.array([[-1.5, 0.0, 1.0], [0.0, 0.0, 1.0]])
    goal = np.array([[1.5, 0.0, 1.0], [0.0, 0.0, 1.0]])
    with pytest.raises(NoSafePathError, match="alpha .* to beta"):
        # A tall enough clearance leaves no corner to go around.
        schedule_moves(start, goal, [0, 1], 5.0, names=["alpha", "beta"])


def _assert_safe(start, waves):
    """Flying the waves as planned keeps moving pairs apart and passes hovering drones no
    closer than they are at the ends of the move."""
    cur = np.array(start)
    for w in waves:
        for i in w.movers:
            for j in range(len(cur)):
                if j == i:
                    continue
                if j in w.movers:
                    d = segment_distance(cur[i], w.targets[i], cur[j], w.targets[j])
                    assert d >= CLEAR - 1e-9
                else:
                    d = segment_distance(cur[i], w.targets[i], cur[j], cur[j])
                    ends = min(
                        np.linalg.norm(cur[i] - cur[j]), np.linalg.norm(w.targets[i] - cur[j])
                    )
                    assert d >= max(min(CLEAR, ends), HULL) - 1e-9
        cur = w.targets


def test_slanted_moves_climb_first_and_descend_last():
    start = np.array([[0.0, 0.0, 0.62], [3.0, 0.0, 2.48]])
    goal = np.array([[1.2, 1.2, 1.86], [3.0, 2.4, 0.62]])
    waves = schedule_moves(start, goal, [0, 1], CLEAR, floor_m=HULL, split_vertical=True)
    path0 = [start[0]] + [w.targets[0] for w in waves]
    path1 = [start[1]] + [w.targets[1] for w in waves]
    # Drone 0 climbs on the spot first; drone 1 flies level first and then descends.
    corner0 = next(p for p in path0 if p[2] == goal[0, 2])
    np.testing.assert_allclose(corner0[:2], start[0, :2])
    corner1 = next(p for p in path1 if np.allclose(p[:2], goal[1, :2]))
    assert corner1[2] == start[1, 2]
    np.testing.assert_allclose(waves[-1].targets, goal)
    _assert_safe(start, waves)


def test_random_joint_moves_of_the_lab_grid_are_all_planned_safely():
    from learner.game import CoverageGame
    from scenarios import load_scenario

    game = CoverageGame(load_scenario("lab_2drone"))
    via = game.geo.cell_to_m(game.cells)
    pads = np.array([[-0.6, -2.4, 0.8], [0.6, -2.4, 0.8]])
    rng = np.random.default_rng(11)
    for k in range(300):
        goal = game.geo.cell_to_m(game.random_state(rng))
        start = pads if k % 3 == 0 else game.geo.cell_to_m(game.random_state(rng))
        start = start + rng.uniform(-0.03, 0.03, start.shape)  # settled, not exactly there
        waves = schedule_moves(
            start, goal, game.rank_order, CLEAR, game.names, via, floor_m=HULL, split_vertical=True
        )
        _assert_safe(start, waves)
        np.testing.assert_allclose(waves[-1].targets, goal)
        for w in waves:  # every leg flown is vertical or level
            moved = np.abs(w.targets - start) > 1e-6
            assert not (moved[:, :2].any(axis=1) & moved[:, 2]).any()
            start = w.targets
