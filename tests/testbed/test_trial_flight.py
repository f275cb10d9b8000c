"""The trial's flight loop on its own (real PyBullet, mocap emulator, filterpy, PD control):
a swap of neighbours flown safely, coverage from estimates equal to the discrete game's."""

from __future__ import annotations

import numpy as np
import pytest

import controllers.kernels
import mocap.bags.wire_kernels
import mocap.filter_kernel
import testbed.trial.kernels
from learner.agents import Team
from learner.game import CoverageGame
from scenarios import load_scenario, with_overrides
from testbed.recorder import open_recorder
from testbed.trial.flight import FlightLog, FlightLoop
from testbed.trial.plots import footprint_steps
from testbed.trial.run import (
    counts_from_estimates,
    fly_moves,
    fly_to_cells,
    land_safely,
    rewards_from_counts,
)


def compiled_signatures() -> dict[str, int]:
    """How many specialisations each compiled kernel of the loop's side has (numba)."""
    out = {}
    kernels = (
        controllers.kernels,
        mocap.filter_kernel,
        mocap.bags.wire_kernels,
        testbed.trial.kernels,
    )
    for module in kernels:
        for name, f in vars(module).items():
            if hasattr(f, "signatures") and hasattr(f, "py_func"):
                out[f"{module.__name__}.{name}"] = len(f.signatures)
    return out


def test_two_drones_swapping_neighbouring_cells_never_come_close(tmp_path) -> None:
    s = load_scenario("lab_2drone")  # recorded: the recorder's kernels are warmed up too
    game = CoverageGame(s)
    a, b = np.array([[3, 3, 1], [4, 3, 1]])  # neighbours, 0.6 m apart
    with open_recorder(tmp_path, s) as rec, FlightLoop.create(s, rec) as loop:
        # The loop's warm-up loaded every kernel the flight calls, as the flight calls it: a
        # specialisation compiled in flight stalls a real-time plant (seconds, cold cache).
        warm = compiled_signatures()
        loop.takeoff()
        assert fly_to_cells(loop, game, np.stack([a, b]), 24.0)
        np.testing.assert_array_equal(game.geo.snap(loop.estimate.position_m), [a, b])
        # The swap: straight, they would fly through each other.
        start = game.geo.cell_to_m(np.stack([a, b]))
        goal = game.geo.cell_to_m(np.stack([b, a]))
        loop.min_separation_m = np.inf
        assert fly_moves(loop, game, start, goal, 16.0)
        np.testing.assert_array_equal(game.geo.snap(loop.estimate.position_m), [b, a])
        assert loop.min_separation_m > s.drone.hull_size_m
        assert not loop.world.crashed.any()
        assert loop.land()
        assert compiled_signatures() == warm
        assert loop.tracking_rmse_m() < 2 * s.trial.settle_position_tol_m
        assert loop.estimate_rmse_m() < 0.01


def test_coverage_from_poses_at_cell_centres_equals_the_discrete_game() -> None:
    s = load_scenario("lab_2drone")
    game = CoverageGame(s)
    team = Team(game)
    rng = np.random.default_rng(0)
    for _ in range(200):
        cells = game.random_state(rng)
        f, o, _ = counts_from_estimates(game, game.geo.cell_to_m(cells))
        f_game, o_game = game.counts(cells)
        np.testing.assert_array_equal(f, f_game)
        np.testing.assert_array_equal(o, o_game)
        reward, done = rewards_from_counts(game, team, f, o)
        assert done == game.success(cells)
        assert reward == pytest.approx(game.global_reward(cells))
    # A few centimetres of estimate error do not flip coverage (the lab's FOV margins).
    goal = np.array(game.cells[list(game.full_cover_configurations(limit=1)[0])])
    noisy = game.geo.cell_to_m(goal) + rng.normal(0.0, 0.02, (2, 3))
    f, o, _ = counts_from_estimates(game, noisy)
    assert f.sum() == game.n_points and o.sum() == 0


def test_baseline_team_gets_its_own_rewards() -> None:
    s = load_scenario("lab_2drone")
    game = CoverageGame(s)
    team = Team(game, "baseline")
    cells = game.random_state(np.random.default_rng(1))
    f, o, _ = counts_from_estimates(game, game.geo.cell_to_m(cells))
    reward, _ = rewards_from_counts(game, team, f, o)
    np.testing.assert_allclose(
        reward, game.baseline_rewards(cells, s.learner.baseline_overlap_penalty)
    )


@pytest.mark.parametrize(
    ("n", "expected"), [(0, []), (1, [1]), (3, [1, 2, 3]), (35, [1, 12, 24, 35]), (9, [1, 4, 6, 9])]
)
def test_footprint_panels_spread_over_the_episode(n, expected) -> None:
    assert footprint_steps(n) == expected


def test_drones_over_each_other_return_over_their_pads_before_landing(tmp_path) -> None:
    s = with_overrides(load_scenario("lab_2drone"), {"recording.enabled": False})
    game = CoverageGame(s)
    stacked = np.array([[3, 3, 0], [3, 3, 2]])  # one 1.24 m above the other
    with open_recorder(tmp_path, s) as rec, FlightLoop.create(s, rec) as loop:
        loop.takeoff()
        assert fly_to_cells(loop, game, stacked, 30.0)
        assert land_safely(loop, game)
        final = loop.world.state().position_m
        assert not loop.world.crashed.any()
        np.testing.assert_allclose(final[:, :2], loop.home_m[:, :2], atol=0.1)
        assert (final[:, 2] < 0.1).all()


def test_estimate_rmse_needs_ticks_with_every_estimate() -> None:
    """NaN before any control tick and while a drone has no estimate; else the RMS of the
    position errors over the ticks where every drone has one."""
    log = FlightLog()
    assert np.isnan(log.estimate_rmse_m())
    truth = np.zeros((2, 3))
    log.t_s += [0.0, 0.1]
    log.true_m += [truth, truth]
    log.estimate_m += [np.array([[np.nan] * 3, [1.0, 0, 0]]), np.array([[3.0, 4, 0], [0, 0, 0]])]
    log.waypoint_m += [truth, truth]
    # Only the second tick counts: errors 5 m and 0 m.
    assert log.estimate_rmse_m() == pytest.approx(np.sqrt(12.5))
