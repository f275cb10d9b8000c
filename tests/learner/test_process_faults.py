"""Agents as OS processes under injected message loss and delay: real processes, real sockets.

- a message lost in the bootstrap round of an episode cut at the step limit (``finish``) is
  still repeated on request: the driver waits for every agent's reply to it, so no agent has
  moved on to the next round and forgotten what it sent (before, it had no reply). With loss and delay (and
  no real timeout), the process team then learns exactly what the in-process team learns;
- the loss of a message is a pure function of the seed and the message's identity (sender,
  receiver, kind, step, attempt), not of the timing: two ``testbed learn`` runs with loss and
  delay give the same summary and policy apart from wall times; without repeats, the same
  rounds fall back;
- an agent killed in the middle of an episode, under loss and delay: the driver still holds
  its theta as of its last report (the end of an episode), the survivor answers with its
  current one, and each is what the in-process team had after the episodes it says.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from learner.agents import Team
from learner.game import CoverageGame
from learner.process_team import AgentDead, ProcessTeam
from learner.train import evaluate_greedy, train
from learner.transport_zmq import loss_draw
from scenarios import Scenario, load_scenario, to_toml, with_overrides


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


def test_two_learn_runs_with_loss_and_delay_give_the_same_summary(tmp_path: Path) -> None:
    s = with_overrides(
        load_scenario("lab_2drone"),
        {
            "learner.max_steps": 30,
            "learner.eval_starts": 3,
            "learner.eval_max_steps": 10,
            "agents.message_loss_prob": 0.1,
            "agents.message_delay_s": 0.002,
        },
    )
    path = tmp_path / "s.toml"
    path.write_text(to_toml(s))
    # Messages of the first rounds are lost (their first attempt), so repeats are exercised.
    firsts = [
        loss_draw(s.seed, a, b, kind, k, 0, 0)
        for a, b in (("ardrone1", "ardrone2"), ("ardrone2", "ardrone1"))
        for kind in ("state", "q", "action")
        for k in range(10)
    ]
    assert sum(d < 0.1 for d in firsts) >= 2
    cmd = [sys.executable, "-m", "testbed", "learn", str(path), "--episodes", "5", "--quiet"]
    # Both at once, on a shared machine: their timing differs, their results must not.
    procs = [
        subprocess.Popen(
            [*cmd, "--agents", "processes", "--out", str(tmp_path / name)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name in ("one", "two")
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-2000:]
    one, two = (json.loads((tmp_path / n / "summary.json").read_text()) for n in ("one", "two"))
    varying = {"wall_s", "train_wall_s", "steps_per_s", "started_utc", "argv"}
    assert {k: v for k, v in one.items() if k not in varying} == {
        k: v for k, v in two.items() if k not in varying
    }
    assert one["agent_fallbacks"] == 0 and one["agent_bootstrap_failures"] == 0
    assert one["agent_rounds"] > 50
    with (
        np.load(tmp_path / "one" / "policy.npz") as a,
        np.load(tmp_path / "two" / "policy.npz") as b,
    ):
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            assert np.array_equal(a[key], b[key]), key


def test_without_repeats_the_same_messages_are_lost_and_the_same_rounds_fall_back() -> None:
    s = faulty(
        **{
            "learner.max_steps": 15,
            "agents.message_loss_prob": 0.05,
            "agents.resend_after_s": 0.0,
            # Far above a round's computing (ms) and a busy machine's scheduling delays (0.3 s
            # was not, at load 12 on 2 cores), so only lost messages make rounds time out.
            "agents.round_timeout_s": 1.0,
            "agents.dead_after_s": 3.0,
        }
    )
    runs = []
    for _ in range(2):
        game = CoverageGame(s)
        with ProcessTeam(game) as pt:
            got = train(game, pt, 4, seed=s.seed)
            runs.append((got.steps_per_episode, pt.stats, [t.copy() for t in pt.thetas]))
    (steps_a, stats_a, thetas_a), (steps_b, stats_b, thetas_b) = runs
    # A lost message costs its round: a good share of rounds fall back, the same ones.
    assert stats_a.fallbacks > 5
    assert steps_a == steps_b
    assert (stats_a.rounds, stats_a.fallbacks, stats_a.reasons) == (
        stats_b.rounds,
        stats_b.fallbacks,
        stats_b.reasons,
    )
    assert stats_a.bootstrap_failures == stats_b.bootstrap_failures
    for a, b in zip(thetas_a, thetas_b, strict=True):
        assert np.array_equal(a, b)


def test_a_killed_agent_keeps_its_last_reported_theta_and_the_survivor_its_current_one() -> None:
    s = faulty(**{"learner.max_steps": 30, "agents.dead_after_s": 1.5})
    game = CoverageGame(s)
    team = Team(game)
    ref = [[t.copy() for t in team.thetas]]
    # batch=1: the thetas right after each episode (the batch does not change the starts).
    res = train(
        game, team, 13, seed=s.seed, batch=1,
        on_episode=lambda e, steps, ok: ref.append([t.copy() for t in team.thetas]),
    )  # fmt: skip
    n = 12
    assert not np.array_equal(ref[n][1], ref[n - 1][1])  # the possible reports differ
    kill = sum(res.steps_per_episode[:n]) + 5  # in the 6th round of episode n + 1
    killed = with_overrides(s, {"agents.kill_agent": "ardrone2", "agents.kill_at_step": kill})
    kgame = CoverageGame(killed)
    with ProcessTeam(kgame) as pt:
        with pytest.raises(AgentDead, match="agent 'ardrone2' is dead.*SIGKILL"):
            train(kgame, pt, 20, seed=s.seed)
        assert pt.episodes_ended == n
        kept = pt.salvage()
        assert kept.sources["ardrone1"].current and kept.sources["ardrone1"].episodes == n
        last = kept.sources["ardrone2"]
        assert not last.current and last.episodes in (n - 1, n)
        assert np.array_equal(last.theta, ref[last.episodes][1])
        assert kept.describe(first_episode=100)["ardrone2"] == {
            "episodes_done": 100 + last.episodes,
            "theta": "last report",
        }
        # The team answers with what it kept, also once closed.
        assert np.array_equal(pt.thetas[1], last.theta)
    assert [a.name for a in pt.agents] == ["ardrone1", "ardrone2"]
    for got, want in zip(pt.thetas, (kept.sources["ardrone1"].theta, last.theta), strict=True):
        assert np.array_equal(got, want)
    assert all(p.poll() is not None for p in pt._procs.values())  # the survivor said bye
