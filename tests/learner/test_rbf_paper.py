"""The paper's RBF: eight bells per UAV over its own cell, one weight per own action."""

from __future__ import annotations

import itertools

import numpy as np

from learner.agents import Team
from learner.features import RbfPaper, make_features
from learner.game import CoverageGame
from learner.train import train
from scenarios import load_scenario


def _paper() -> tuple[CoverageGame, RbfPaper]:
    s = load_scenario("paper_sim_3uav")
    g = CoverageGame(s)
    f = make_features("rbf_paper", g.shape, g.m, s.learner.rbf_centres, s.learner.rbf_width)
    assert isinstance(f, RbfPaper)
    return g, f


def test_the_papers_weight_count() -> None:
    g, f = _paper()
    team = Team(g, "rbf_paper", 1)
    # 3 UAVs x 8 bells x 6 own actions = 144 weights (the paper's count), per agent.
    assert team.agents[0].theta.shape == (24, 6)
    assert team.agents[0].theta.size == 144
    assert f.n_columns == 6


def test_joint_q_is_the_sum_of_the_own_qs() -> None:
    g, f = _paper()
    rng = np.random.default_rng(1)
    theta = rng.normal(size=(f.n_features, 6))
    state = g.random_state(rng)
    enc = f.encode(state)
    q = f.q_all(theta, enc)
    assert q.shape == (6**3,)
    for joint, acts in enumerate(itertools.product(range(6), repeat=3)):
        want = sum(
            float(np.dot(f.table[g.flat(state[j])], theta[8 * j : 8 * j + 8, acts[j]]))
            for j in range(3)
        )
        assert abs(q[joint] - want) < 1e-12
        if joint % 37 == 0:
            assert f.q_one(theta, enc, joint) == q[joint]


def test_td_update_is_the_linear_step_on_phi_s_a() -> None:
    """theta += alpha * delta * phi(S, A) with phi(S, A) the UAVs' bells in their own
    actions' slots: Q(S, A) moves by alpha * delta * |phi(S, A)|^2."""
    g, f = _paper()
    rng = np.random.default_rng(2)
    theta = rng.normal(size=(f.n_features, 6))
    state = g.random_state(rng)
    enc = f.encode(state)
    joint = 6 * 6 * 2 + 6 * 5 + 0  # own actions (2, 5, 0)
    before = theta.copy()
    q0 = f.q_one(theta, enc, joint)
    target, alpha = 1.5, 0.1
    f.td_update(theta, enc, joint, target, alpha)
    delta = target - q0
    phi_sa = np.zeros_like(theta)
    for j, a in enumerate((2, 5, 0)):
        phi_sa[8 * j : 8 * j + 8, a] = enc[8 * j : 8 * j + 8]
    np.testing.assert_allclose(theta - before, alpha * delta * phi_sa, atol=1e-14)
    q1 = f.q_one(theta, enc, joint)
    assert abs((q1 - q0) - alpha * delta * float((phi_sa**2).sum())) < 1e-12


def test_shared_reward_keeps_the_closed_form() -> None:
    """With the shared reward every agent holds the same 144 weights, so the CE is the closed
    form (no LP) at every decision."""
    s = load_scenario("lab_2drone")
    g = CoverageGame(s)
    team = Team(g, "rbf_paper", 5)
    res = train(g, team, 20, seed=5, max_steps=200)
    assert set(res.ce_paths) == {"closed"}
    assert all(np.array_equal(a.theta, team.agents[0].theta) for a in team.agents)
    assert np.abs(team.agents[0].theta).max() > 0
