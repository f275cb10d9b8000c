"""A stop signal never splits a compiled batch from its count.

SIGINT sent while the compiled kernel runs a batch takes effect when the batch ends: the
team's ``episodes_ended`` then includes the batch, and its weights are those of a team that
ran the same batch without a signal. (Without the deferral, KeyboardInterrupt would be
raised between the kernel's return and the count.)
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from learner.agents import Team
from learner.compiled import CompiledTeam, compiled_team
from learner.game import CoverageGame
from learner.train import random_start
from scenarios import load_scenario, streams

EPISODES = 400  # long enough (epsilon 1, up to 2,000 steps each) to be inside the kernel


def _team() -> tuple[CoverageGame, CompiledTeam]:
    s = load_scenario("paper_sim_3uav")
    game = CoverageGame(s)
    team = compiled_team(Team(game, "fsr", s.seed))
    assert team is not None
    return game, team


def _starts(game: CoverageGame) -> np.ndarray:
    rng = streams.rng(0, streams.Stream.TRAIN, 0)
    return np.stack([random_start(game, rng) for _ in range(EPISODES)])


def test_sigint_inside_a_batch_takes_effect_after_it_with_the_batch_counted() -> None:
    game, team = _team()
    starts, eps = _starts(game), np.ones(EPISODES)
    team.run_episodes(starts[:1], eps[:1], 5)  # compiled and warm before the timed call
    _, ref = _team()
    ref.run_episodes(starts[:1], eps[:1], 5)
    ref.run_episodes(starts, eps, 2000)

    timer = threading.Timer(0.02, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            team.run_episodes(starts, eps, 2000)
    finally:
        timer.cancel()
    assert team.episodes_ended == 1 + EPISODES
    assert all(np.array_equal(a, b) for a, b in zip(team.thetas, ref.thetas, strict=True))


def test_evaluation_episodes_are_not_counted() -> None:
    game, team = _team()
    team.set_learning(False)
    team.run_episodes(_starts(game)[:3], np.zeros(3), 5)
    assert team.episodes_ended == 0
