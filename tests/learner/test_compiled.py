"""The compiled team against its specification, the agent objects: same seed, same episodes.

Every approximation on both shipped scenarios: the same ``steps_per_episode``, thetas equal to
1e-12 (in practice bit for bit), the same greedy evaluation and CE path counts. Then the cases
where the closed form does not apply, which must fall back to the agents.
"""

from __future__ import annotations

import numpy as np
import pytest

from learner.agents import Team
from learner.compiled import (
    PAIRWISE_MAX,
    CompiledTeam,
    compiled_team,
    game_arrays,
    pairwise_sum,
    step_cells,
    success,
)
from learner.game import CoverageGame
from learner.train import evaluate_greedy, train
from scenarios import load_scenario, with_overrides
from testbed.learning.run import engine_team

# (scenario, approx, episodes, step cap): budgets of about a second on the agent path.
CASES = [
    ("lab_2drone", "fsr", 150, 300),
    ("lab_2drone", "rbf", 60, 300),
    ("lab_2drone", "rbf_paper", 60, 300),
    ("lab_2drone", "baseline", 6, 300),
    ("paper_sim_3uav", "fsr", 12, 300),
    ("paper_sim_3uav", "rbf", 8, 300),
    ("paper_sim_3uav", "rbf_paper", 8, 300),
    ("paper_sim_3uav", "baseline", 3, 300),
]


@pytest.mark.parametrize(("scenario", "approx", "episodes", "cap"), CASES)
def test_compiled_repeats_the_agents(scenario: str, approx: str, episodes: int, cap: int) -> None:
    s = load_scenario(scenario)
    g = CoverageGame(s)
    agents = Team(g, approx, s.seed)
    fast = compiled_team(Team(g, approx, s.seed))
    assert isinstance(fast, CompiledTeam)
    ra = train(g, agents, episodes, seed=s.seed, max_steps=cap)
    rc = train(g, fast, episodes, seed=s.seed, max_steps=cap)
    assert rc.steps_per_episode == ra.steps_per_episode
    # Some episodes must have ended at the goal and the thetas must have moved: else the
    # comparison would say little.
    assert any(rc.successes) or approx == "baseline"
    for a, c in zip(agents.thetas, fast.thetas, strict=True):
        assert c.shape == a.shape
        assert np.abs(a).max() > 0
        np.testing.assert_allclose(c, a, rtol=0, atol=1e-12)
    assert rc.ce_paths == ra.ce_paths
    ea = evaluate_greedy(g, agents, starts=20, max_steps=40, seed=s.seed)
    ec = evaluate_greedy(g, fast, starts=20, max_steps=40, seed=s.seed)
    assert ec == ea


def test_continues_a_checkpoint_with_equal_thetas() -> None:
    """Equal starting thetas (a CE-Q checkpoint) keep the closed form: compiled."""
    s = load_scenario("lab_2drone")
    g = CoverageGame(s)
    first = Team(g, "fsr", 1)
    train(g, first, 30, seed=1)
    agents = Team(g, "fsr", 2, thetas=first.thetas)
    fast = compiled_team(Team(g, "fsr", 2, thetas=first.thetas))
    assert fast is not None
    ra = train(g, agents, 20, seed=2, first_episode=30)
    rc = train(g, fast, 20, seed=2, first_episode=30)
    assert rc.steps_per_episode == ra.steps_per_episode
    np.testing.assert_allclose(fast.thetas[0], agents.thetas[0], rtol=0, atol=1e-12)


def test_falls_back_to_the_agents() -> None:
    s = load_scenario("lab_2drone")
    g = CoverageGame(s)
    rng = np.random.default_rng(0)
    n = Team(g, "fsr", 1).agents[0].theta.shape
    differ = [rng.normal(size=n), rng.normal(size=n)]
    # The agents' Q's differ: the CE is an LP, the closed form does not apply.
    assert compiled_team(Team(g, "fsr", 1, thetas=differ)) is None
    assert compiled_team(Team(g, "fsr", 1, solver="highspy")) is None
    assert compiled_team(Team(g, "fsr", 1, admissible_only=True)) is None
    stepped = Team(g, "fsr", 1)
    train(g, stepped, 1, seed=1)
    assert compiled_team(stepped) is None  # its shared stream has been drawn from
    # The run's choice: compiled by default, the agents when asked or when it cannot apply.
    assert isinstance(engine_team(Team(g, "fsr", 1), s), CompiledTeam)
    agents_only = with_overrides(s, {"learner.engine": "agents"})
    assert isinstance(engine_team(Team(g, "fsr", 1), agents_only), Team)
    assert isinstance(engine_team(Team(g, "fsr", 1, thetas=differ), s), Team)


def test_pairwise_sum_is_numpys() -> None:
    rng = np.random.default_rng(3)
    for n in range(1, PAIRWISE_MAX + 1):
        for _ in range(5):
            v = rng.normal(size=n) * 10.0 ** rng.integers(-6, 6, size=n)
            assert pairwise_sum(v, 0, n) == np.add.reduce(v), n


@pytest.mark.parametrize("scenario", ["lab_2drone", "paper_sim_3uav"])
def test_game_kernels_are_the_games(scenario: str) -> None:
    """step_cells and the goal test on flat cells against CoverageGame, on random states."""
    g = CoverageGame(load_scenario(scenario))
    arr = game_arrays(g)
    rng = np.random.default_rng(4)
    nxt = np.empty(g.m, dtype=np.int64)
    seen = np.empty(arr.bits.shape[1], dtype=np.uint64)
    goals = 0
    for _ in range(3000):
        state = g.random_state(rng)
        acts = rng.integers(0, 6, size=g.m)
        step_cells(g.flat_many(state), acts, arr.targets, arr.rank_order, nxt)
        assert np.array_equal(nxt, g.flat_many(g.step_cells(state, acts)))
        ok = success(g.flat_many(state), arr.bits, arr.f_counts, arr.fb, seen)
        assert ok == g.success(state)
        goals += ok
    # Goal states taken from the brute force: the kernel must accept them all.
    for cover in g.full_cover_configurations(limit=50):
        assert success(np.array(cover, dtype=np.int64), arr.bits, arr.f_counts, arr.fb, seen)
