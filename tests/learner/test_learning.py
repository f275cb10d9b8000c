"""Learning: the greedy target on lab_2drone, determinism, checkpoints, the trial-facing API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from learner.agents import Team
from learner.game import CoverageGame
from learner.policy import TeamPolicy
from learner.train import evaluate_greedy, load_policy, save_policy, train
from scenarios import InputError, load_scenario, with_overrides
from testbed.learning.run import learn_run

TIMING_KEYS = {"wall_s", "train_wall_s", "steps_per_s", "started_utc", "argv"}


def test_greedy_success_on_lab_2drone() -> None:
    """Within a test-sized budget (1000 episodes, 2 to 3 s) the greedy policy from 200
    random starts reaches full coverage without overlap in at most 100 steps. (The greedy
    rate plateaus at 0.94 to 0.995 depending on the seed: see the README.)"""
    s = load_scenario("lab_2drone")
    g = CoverageGame(s)
    team = Team(g, "fsr", s.seed)
    res = train(g, team, 1000, seed=s.seed)
    assert sum(res.steps_per_episode[:50]) > 4 * sum(res.steps_per_episode[-50:])
    ev = evaluate_greedy(g, team, starts=200, max_steps=100, seed=s.seed)
    assert ev["greedy_success_rate"] >= 0.95, ev


def _quick():
    """lab_2drone with a short greedy evaluation (20 starts of at most 30 steps)."""
    return with_overrides(
        load_scenario("lab_2drone"), {"learner.eval_starts": 20, "learner.eval_max_steps": 30}
    )


def test_same_seed_same_summary(tmp_path: Path) -> None:
    s = _quick()
    a = learn_run(s, "fsr", 40, tmp_path / "a")
    b = learn_run(s, "fsr", 40, tmp_path / "b")
    strip = lambda d: {k: v for k, v in d.items() if k not in TIMING_KEYS}  # noqa: E731
    assert strip(a) == strip(b)
    for name in ("summary.json", "steps_per_episode.csv", "steps_per_episode.png",
                 "policy.npz", "scenario.toml"):  # fmt: skip
        assert (tmp_path / "a" / name).is_file()
    assert (tmp_path / "a" / "steps_per_episode.csv").read_text() == (
        tmp_path / "b" / "steps_per_episode.csv"
    ).read_text()
    for key in ("scenario", "approx", "episodes", "steps_per_episode", "wall_s", "steps_per_s",
                "greedy_success_rate", "greedy_mean_steps"):  # fmt: skip
        assert key in a
    assert len(a["steps_per_episode"]) == 40


def test_checkpoint_round_trip_and_resume(tmp_path: Path) -> None:
    s = _quick()
    g = CoverageGame(s)
    team = Team(g, "fsr", 1)
    train(g, team, 30, seed=1)
    path = tmp_path / "policy.npz"
    save_policy(path, s, team, episodes_done=30)
    ck = load_policy(path)
    assert ck.approx == "fsr" and ck.meta["episodes_done"] == 30
    assert ck.scenario == s
    assert all(np.array_equal(x, a.theta) for x, a in zip(ck.thetas, team.agents, strict=True))
    # Resuming continues from the saved theta and episode count.
    summary = learn_run(s, "fsr", 10, tmp_path / "resumed", resume=path)
    assert summary["first_episode"] == 30
    assert load_policy(tmp_path / "resumed" / "policy.npz").meta["episodes_done"] == 40
    with pytest.raises(InputError):
        learn_run(s, "rbf", 10, tmp_path / "bad", resume=path)
    with pytest.raises(InputError):
        load_policy(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError):
        load_policy(tmp_path / "junk.npz")


def test_rbf_and_baseline_train() -> None:
    s = load_scenario("lab_2drone")
    g = CoverageGame(s)
    for approx in ("rbf", "baseline"):
        team = Team(g, approx, 2)
        res = train(g, team, 5, seed=2, max_steps=300)
        assert len(res.steps_per_episode) == 5
        assert np.abs(team.agents[0].theta).sum() > 0


def test_team_policy_api(tmp_path: Path) -> None:
    s = load_scenario("lab_2drone")
    g = CoverageGame(s)
    team = Team(g, "fsr", s.seed)
    # 1000 episodes as the trial trains (greedy success about 0.97 on the lab field; 0.85 at 300).
    train(g, team, 1000, seed=s.seed)
    save_policy(tmp_path / "p.npz", s, team, episodes_done=1000)
    pol = TeamPolicy.load(tmp_path / "p.npz")
    rng = np.random.default_rng(0)
    cells = g.random_state(rng)
    est = pol.cell_to_m(cells) + rng.normal(scale=0.02, size=(2, 3))
    assert (pol.snap(est) == cells).all()
    for _ in range(100):
        actions, targets = pol.decide(pol.snap(est))
        assert actions.shape == (2,) and targets.shape == (2, 3)
        wp = pol.cell_to_m(targets)
        r, done = pol.observe(targets)
        # the continuous rule at the waypoints agrees with the discrete game
        assert pol.reward_of(wp) == (r, done)
        est = wp
        if done:
            break
    assert done
    with pytest.raises(RuntimeError):
        pol.observe(targets)
    # Online learning changes theta; greedy playing does not.
    before = [a.theta.copy() for a in pol.team.agents]
    pol.decide(g.random_state(rng))
    pol.observe(g.random_state(rng))
    assert all(np.array_equal(b, a.theta) for b, a in zip(before, pol.team.agents, strict=True))
    learner = TeamPolicy.load(tmp_path / "p.npz", learning=True)
    c = g.random_state(rng)
    _, t = learner.decide(c, epsilon=0.0)
    learner.observe(t, reward=0.1, done=True)
    assert any(
        not np.array_equal(b, a.theta) for b, a in zip(before, learner.team.agents, strict=True)
    )


@pytest.mark.parametrize(("backup", "objective"), [("ce", "uCE"), ("max", "eCE"), ("ce", "rCE")])
def test_backup_and_objective_options(backup: str, objective: str) -> None:
    """With the shared reward every Q_i coincides, so only the closed form runs here (it is
    exact then); :func:`test_general_sum_learning_reaches_the_lp` drives the LP."""
    s = with_overrides(
        load_scenario("lab_2drone"), {"learner.backup": backup, "learner.ce": objective}
    )
    g = CoverageGame(s)
    team = Team(g, "fsr", 4)
    res = train(g, team, 20, seed=4, max_steps=200)
    assert len(res.steps_per_episode) == 20 and res.ce_paths.get("closed", 0) > 0
    assert team.agents[0].backup == backup and team.agents[0].solver.objective == objective


def _learn_own_rewards(objective: str, seed: int) -> Team:
    """A few episodes on lab_2drone where each UAV learns from its own reward (general sum):
    the agents' Q differ, so each decision and backup is a CE LP (highspy)."""
    s = with_overrides(load_scenario("lab_2drone"), {"learner.ce": objective})
    g = CoverageGame(s)
    team = Team(g, "fsr", seed)
    team.set_learning(True)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        state = g.random_state(rng)
        for _ in range(25):
            nxt = g.step_cells(state, team.act(state, 0.2))
            goal = g.success_flat([g.flat(c) for c in nxt.tolist()])
            team.observe(g.rewards(nxt, goal, own=True), goal)
            state = nxt
            if goal:
                break
        else:
            team.finish(state)
    return team


@pytest.mark.parametrize("objective", ["uCE", "eCE", "rCE"])
def test_general_sum_learning_reaches_the_lp(objective: str) -> None:
    from learner.ce import CeSolver, coincide, pure_equilibria

    team = _learn_own_rewards(objective, 4)
    counts = team.agents[0].solver.counts
    lp = "highspy" if objective == "eCE" else "simplex"  # auto's general-sum path
    assert counts.get(lp, 0) > 10, counts  # the LP decided and backed up
    a, b = (ag.theta for ag in team.agents)
    assert not np.array_equal(a, b) and np.isfinite(a).all() and np.isfinite(b).all()
    # The learned Q of the last state seen differ between the agents: the LP, not the closed
    # form; any pure optimum it names is an equilibrium of that stage game.
    qs = np.vstack(team.agents[0].qs)
    assert not coincide(qs)
    res = CeSolver(2, objective, "highspy").solve(qs)
    if res.pure is not None:
        assert pure_equilibria(qs)[res.pure].all()
    again = _learn_own_rewards(objective, 4)  # deterministic through the LP path
    assert all(
        np.array_equal(x.theta, y.theta) for x, y in zip(team.agents, again.agents, strict=True)
    )
