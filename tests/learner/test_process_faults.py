"""Agents as OS processes under injected message loss and delay: real processes, real sockets.

- a message lost in the bootstrap round of an episode cut at the step limit (``finish``, a
  command without a reply) is still repeated on request: the driver waits for every agent to
  finish it, so no agent has moved on and forgotten what it sent. With loss and delay (and
  no real timeout), the process team then learns exactly what the in-process team learns;
- the loss of a message is a pure function of the seed and the message's identity (sender,
  receiver, kind, step, attempt), not of the timing: two ``testbed learn`` runs with loss and
  delay give the same summary and policy apart from wall times.
"""

from __future__ import annotations

import numpy as np

from learner.agents import Team
from learner.game import CoverageGame
from learner.process_team import ProcessTeam
from learner.train import evaluate_greedy, train
from scenarios import Scenario, load_scenario, with_overrides


def faulty(**overrides: object) -> Scenario:
    base = {
        "learner.max_steps": 8,
        "agents.heartbeat_s": 0.05,
        "agents.dead_after_s": 1.0,
        "agents.message_loss_prob": 0.2,
        "agents.message_delay_s": 0.002,
        "agents.resend_after_s": 0.02,
    }
    return with_overrides(load_scenario("lab_2drone"), {**base, **overrides})


def test_lost_messages_of_cut_episodes_are_repeated_so_processes_learn_as_in_process() -> None:
    s = faulty()
    game = CoverageGame(s)
    episodes = 12
    team = Team(game)
    ref = train(game, team, episodes, seed=s.seed)
    ref_eval = evaluate_greedy(game, team, starts=3, max_steps=8, seed=s.seed)
    # Most episodes are cut at 8 steps: each ends with a bootstrap round (finish).
    assert sum(n == 8 for n in ref.steps_per_episode) >= 6
    with ProcessTeam(game) as pt:
        got = train(game, pt, episodes, seed=s.seed)
        got_eval = evaluate_greedy(game, pt, starts=3, max_steps=8, seed=s.seed)
        thetas = pt.thetas
        stats = pt.stats
    # About 6 agent-to-agent messages a round, a fifth of them lost at first: every one is
    # recovered within its round, none of the bootstrap rounds loses its update.
    assert stats.rounds >= sum(ref.steps_per_episode)
    assert stats.fallbacks == 0, stats.reasons
    assert stats.bootstrap_failures == 0
    assert got.steps_per_episode == ref.steps_per_episode
    assert got_eval == ref_eval
    for mine, theirs in zip(thetas, team.thetas, strict=True):
        assert np.array_equal(mine, theirs)
