"""The PettingZoo ParallelEnv of the game."""

from __future__ import annotations

import numpy as np
from pettingzoo.test import parallel_api_test

from learner.env import CoverageParallelEnv


def test_parallel_api_lab() -> None:
    parallel_api_test(CoverageParallelEnv("lab_2drone", max_steps=40), num_cycles=200)


def test_parallel_api_paper_individual_rewards() -> None:
    env = CoverageParallelEnv("paper_sim_3uav", max_steps=40, reward="individual")
    parallel_api_test(env, num_cycles=100)


def _one_step_from_goal(env: CoverageParallelEnv) -> tuple[np.ndarray, list[int]]:
    g = env.game
    for cfg in g.full_cover_configurations():
        goal = g.cells[list(cfg)]
        for a0 in range(6):
            back = a0 ^ 1  # N<->S, E<->W, up<->down
            start = goal.copy()
            start[0] = g.target(goal[0], a0)
            if g.success(start) or any((start[0] == c).all() for c in goal[1:]):
                continue
            for a1 in range(6):
                if g.target(goal[1], a1) == tuple(goal[1]):  # stays (out of the space)
                    acts = [back, a1]
                    if np.array_equal(g.step_cells(start, acts), goal):
                        return start, acts
    raise AssertionError("no start one step from a goal")


def test_env_reaches_goal_and_terminates() -> None:
    env = CoverageParallelEnv("lab_2drone", max_steps=10, render_mode="ansi")
    start, acts = _one_step_from_goal(env)
    obs, _ = env.reset(seed=0, options={"cells": start})
    assert obs[env.possible_agents[0]].tolist() == start.ravel().tolist()
    _, rew, term, trunc, info = env.step(dict(zip(env.possible_agents, acts, strict=True)))
    assert all(term.values()) and not any(trunc.values())
    assert set(rew.values()) == {env.game.reward}
    assert sum(i["covered"] for i in info.values()) == env.game.n_points
    assert all(i["overlap"] == 0 for i in info.values())
    assert env.agents == []
    assert isinstance(env.render(), str)


def test_env_truncates() -> None:
    env = CoverageParallelEnv("lab_2drone", max_steps=3)
    env.reset(seed=1)
    for _ in range(3):
        if not env.agents:
            break
        _, _, term, trunc, _ = env.step({a: 1 for a in env.agents})
    assert env.agents == [] and (all(trunc.values()) or all(term.values()))
