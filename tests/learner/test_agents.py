"""Agents talk only through messages; independent decisions agree; messages serialise."""

from __future__ import annotations

import numpy as np
import pytest

from learner.agents import CeqAgent, SharedStream, Team
from learner.game import CoverageGame
from learner.messaging import (
    InProcessHub,
    Message,
    MessageError,
    MessageTimeout,
    Transport,
    from_frames,
    make_message,
    to_frames,
)
from learner.train import random_start, run_episode
from scenarios import load_scenario


@pytest.fixture(scope="module")
def lab() -> CoverageGame:
    return CoverageGame(load_scenario("lab_2drone"))


def test_frames_round_trip() -> None:
    msg = make_message("q", "uav1", 12, q=np.arange(5.0), rank=2, name="x", ok=True, f=0.5)
    back = from_frames(to_frames(msg))
    assert back.kind == "q" and back.sender == "uav1" and back.step == 12
    assert np.array_equal(back.payload["q"], msg.payload["q"])
    assert back.payload["rank"] == 2 and back.payload["name"] == "x" and back.payload["f"] == 0.5
    with pytest.raises(MessageError):
        make_message("q", "a", 0, bad=[1, 2])
    with pytest.raises(MessageError):
        Message("nope", "a", 0)
    with pytest.raises(MessageError):
        from_frames([b"{not json"])


def test_in_process_hub_order_and_missing() -> None:
    hub = InProcessHub(["a", "b", "c"])
    ta, tb = hub.endpoint("a"), hub.endpoint("b")
    assert isinstance(ta, Transport)
    assert ta.peers == ("b", "c")
    ta.broadcast(Message("state", "a", 0, {"cell": np.array([1, 2, 3])}))
    ta.send("b", Message("state", "a", 0, {"cell": np.array([4, 5, 6])}))
    assert tb.receive("state", "a", 0).payload["cell"].tolist() == [1, 2, 3]
    assert tb.receive("state", "a", 0).payload["cell"].tolist() == [4, 5, 6]
    with pytest.raises(MessageTimeout):
        tb.receive("state", "a", 0)
    assert hub.pending("c") == 1


def test_shared_stream_identical_on_every_agent() -> None:
    a, b = SharedStream(42, 5), SharedStream(42, 5)
    for _ in range(3000):
        assert a.next() == b.next()


def test_agents_agree_on_one_joint_action(lab: CoverageGame) -> None:
    """Every agent decides on its own (own CE, own stream); the joint actions agree."""
    team = Team(lab, "fsr", 3)
    rng = np.random.default_rng(0)
    state = random_start(lab, rng)
    for _ in range(300):
        eps = 0.3
        actions = team.act(state, eps)
        nxt = lab.step_cells(state, actions)
        done = lab.success(nxt)
        team.observe(0.1 if done else 0.0, done)
        joints = {a.joint for a in team.agents}
        assert len(joints) == 1 and joints == {lab.joint_index(actions)}
        greedy = [a for a in team.agents if a.last_path != "explore"]
        if len(greedy) == len(team.agents):
            pures = [tuple(a._ce_cache[1].pure.tolist()) for a in team.agents]
            assert len(set(pures)) == 1  # the same optimal set on every agent
            assert lab.joint_index(actions) in pures[0]
        assert {a.last_path for a in team.agents} == {team.agents[0].last_path}
        state = random_start(lab, rng) if done else nxt
    assert all(team.hub.pending(n) == 0 for n in lab.names)  # nothing left unread


def test_agents_learn_only_from_messages(lab: CoverageGame) -> None:
    """Serialising every message (as a network would) changes nothing."""
    out = []
    for serialise in (False, True):
        team = Team(lab, "fsr", 5, serialise=serialise)
        rng = np.random.default_rng(1)
        steps = [run_episode(lab, team, random_start(lab, rng), 0.5, 200)[0] for _ in range(5)]
        out.append((steps, [a.theta.copy() for a in team.agents], team.hub.count))
    assert out[0][0] == out[1][0]
    assert all(np.array_equal(x, y) for x, y in zip(out[0][1], out[1][1], strict=True))
    assert out[0][2] == out[1][2] > 0


def test_agents_have_their_own_theta(lab: CoverageGame) -> None:
    team = Team(lab, "fsr", 5)
    rng = np.random.default_rng(2)
    for _ in range(3):
        run_episode(lab, team, random_start(lab, rng), 0.5, 200)
    a, b = team.agents
    assert a.theta is not b.theta and a.theta.shape == b.theta.shape
    assert isinstance(a, CeqAgent)
    # Shared reward, same features, same updates: the Q_i coincide and the closed form ran.
    assert np.array_equal(a.theta, b.theta)
    assert a.solver.counts.get("closed", 0) > 0 and "highspy" not in a.solver.counts


def test_general_sum_uses_the_lp_and_still_agrees(lab: CoverageGame) -> None:
    team = Team(lab, "fsr", 5)
    rng = np.random.default_rng(3)
    for a in team.agents:
        a.theta[:] = rng.normal(scale=0.05, size=a.theta.shape)
        a.learning = False
    state = random_start(lab, rng)
    for _ in range(15):
        actions = team.act(state, 0.0)
        team.observe(0.0, False)
        assert len({a.joint for a in team.agents}) == 1
        state = lab.step_cells(state, actions)
    assert team.agents[0].solver.counts.get("simplex", 0) == 15  # auto: the compiled LP


def test_three_uavs_agree_with_ties() -> None:
    g = CoverageGame(load_scenario("paper_sim_3uav"))
    team = Team(g, "fsr", 1, admissible_only=True)
    rng = np.random.default_rng(4)
    state = random_start(g, rng)
    for _ in range(60):  # all-zero theta: every joint action ties, the convention decides
        actions = team.act(state, 0.0)
        team.observe(0.0, False)
        assert len({a.joint for a in team.agents}) == 1
        nxt = g.step_cells(state, actions)
        assert (nxt != state).any(1).all()  # admissible: every UAV moves as intended
        state = nxt


def test_baseline_agents_independent(lab: CoverageGame) -> None:
    team = Team(lab, "baseline", 2)
    rng = np.random.default_rng(5)
    n, _ = run_episode(lab, team, random_start(lab, rng), 0.5, 300)
    assert n > 0
    assert team.agents[0].theta.shape == (team.features.n_features, 6)
    assert not np.array_equal(team.agents[0].theta, team.agents[1].theta)
