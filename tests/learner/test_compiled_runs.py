"""Runs on the compiled learner: learn's engines agree, a process team is evaluated in
process, ``testbed paper`` and its FSR target on paper_sim_3uav."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from learner.agents import Team
from learner.compiled import compiled_team
from learner.game import CoverageGame
from learner.train import evaluate_greedy, load_policy, train
from scenarios import load_scenario, with_overrides
from testbed.cli import main
from testbed.learning.run import learn_run

VARYING = {"wall_s", "train_wall_s", "steps_per_s", "started_utc", "argv", "engine", "eval_engine"}


def _lab(**over: object) -> object:
    return with_overrides(
        load_scenario("lab_2drone"),
        {"learner.eval_starts": 20, "learner.eval_max_steps": 30, **over},
    )


def test_learn_engines_give_the_same_run(tmp_path: Path) -> None:
    s = _lab()
    fast = learn_run(s, "fsr", 60, tmp_path / "compiled")
    slow = learn_run(with_overrides(s, {"learner.engine": "agents"}), "fsr", 60, tmp_path / "a")
    assert fast["engine"] == "compiled" and slow["engine"] == "agents"
    assert {k: v for k, v in fast.items() if k not in VARYING} == {
        k: v for k, v in slow.items() if k not in VARYING
    }
    # The checkpoint of a batched (compiled) run holds the theta of its episode count.
    with (
        np.load(tmp_path / "compiled" / "policy.npz") as a,
        np.load(tmp_path / "a" / "policy.npz") as b,
    ):
        for key in a.files:
            if key.startswith("theta_"):
                np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-12)


def test_a_process_run_is_evaluated_in_process_on_its_thetas(tmp_path: Path) -> None:
    s = _lab(**{"agents.mode": "processes"})
    out = learn_run(s, "fsr", 6, tmp_path / "p")
    assert out["agents_mode"] == "processes" and out["engine"] == "processes"
    assert out["eval_engine"] == "compiled"
    # The same evaluation from the saved thetas, by the agent objects in this process.
    ck = load_policy(tmp_path / "p" / "policy.npz")
    g = CoverageGame(s)
    team = Team(g, "fsr", s.seed, thetas=ck.thetas)
    ev = evaluate_greedy(g, team, starts=20, max_steps=30, seed=s.seed)
    for key in ("greedy_success_rate", "greedy_mean_steps"):
        assert out[key] == ev[key]


def test_paper_command(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    argv = ["paper", "--seeds", "2", "--episodes", "15", "--jobs", "2", "--quiet"]
    argv += ["--methods", "fsr", "rbf_paper", "--rbf-widths", "1", "2", "--out", str(out)]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    methods = summary["methods"]
    assert set(methods) == {"fsr", "rbf_paper", "rbf_paper_w1"}
    assert sorted(summary["ranking"]) == sorted(methods)
    assert methods["rbf_paper_w1"]["rbf_width"] == 1.0
    assert methods["rbf_paper"]["rbf_width"] == 2.0
    for m in methods.values():
        assert len(m["steps_per_episode"]) == 15
        assert len(m["runs"]) == 2 and m["engine"] == ["compiled"]
        assert m["steps_per_episode_min"] <= m["steps_per_episode"] <= m["steps_per_episode_max"]
    # Width 1 and width 2 are different learners: their runs differ.
    assert methods["rbf_paper_w1"]["steps_per_episode"] != methods["rbf_paper"]["steps_per_episode"]
    assert (out / "steps_per_episode.png").is_file()
    assert (out / "rbf_paper_w1" / "seed1" / "summary.json").is_file()


def test_fsr_reaches_greedy_success_0_9_on_paper_sim_3uav() -> None:
    """The paper's FSR target on a reduced budget: 3 of the default 5 seeds, 2000 of the
    default 3000 episodes (about 1 s each compiled), the run's own greedy evaluation (200
    starts of at most 100 steps). Measured 0.945 on each of the three seeds."""
    base = load_scenario("paper_sim_3uav")
    rates = []
    for k in range(3):
        s = with_overrides(base, {"seed": base.seed + k})
        g = CoverageGame(s)
        team = compiled_team(Team(g, "fsr", s.seed))
        assert team is not None
        res = train(g, team, 2000, seed=s.seed)
        assert np.mean(res.steps_per_episode[-100:]) < 30  # converged, far below the cap
        lr = s.learner
        ev = evaluate_greedy(
            g, team, starts=lr.eval_starts, max_steps=lr.eval_max_steps, seed=s.seed
        )
        rates.append(ev["greedy_success_rate"])
    assert np.mean(rates) >= 0.9, rates


def test_the_paper_figure_averages_each_seed_over_a_window() -> None:
    from testbed.learning.plots import running_mean

    d = np.array([[2.0, 4.0, 6.0, 8.0], [1.0, 1.0, 1.0, 1.0]])
    np.testing.assert_allclose(running_mean(d, 2), [[2.0, 3.0, 5.0, 7.0], [1.0, 1.0, 1.0, 1.0]])
    np.testing.assert_array_equal(running_mean(d, 1), d)
