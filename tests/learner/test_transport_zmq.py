"""The ZeroMQ transport and agents as OS processes: real sockets, real processes.

- messages cross real TCP and IPC sockets intact and in order, time out, and a closed peer is
  found dead by its missing heartbeats;
- injected delay holds a message back, injected loss drops exactly the messages whose draw
  (a function of the seed and the message's identity) says so;
- one process per agent reaches exactly the in-process team's decisions (same seed), also
  with delayed messages, over IPC, for the baseline, and with an agent started by hand;
- with loss and delay, every round either agrees or makes every UAV stay, never two UAVs in
  one cell; a killed agent process is detected by heartbeat, also through ``testbed learn``.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from learner.agents import Team
from learner.game import CoverageGame
from learner.messaging import MessageTimeout, make_message
from learner.process_team import AgentDead, ProcessTeam, fallback_rules, team_for
from learner.train import evaluate_greedy, random_start, train
from learner.transport_zmq import LinkFaults, Liveness, PeerDead, ZmqTransport, loss_draw
from scenarios import Scenario, load_scenario, to_toml, with_overrides

FAST = Liveness(heartbeat_s=0.05, dead_after_s=0.6)


def pair(bind_a: str, bind_b: str, **kw: object) -> tuple[ZmqTransport, ZmqTransport]:
    a = ZmqTransport("a", bind_a, liveness=FAST)
    b = ZmqTransport("b", bind_b, liveness=FAST, **kw)  # type: ignore[arg-type]
    a.connect({"b": b.address})
    b.connect({"a": a.address})
    return a, b


@pytest.mark.parametrize("kind", ["tcp", "ipc"])
def test_messages_cross_real_sockets_intact_and_in_order(kind: str, tmp_path: Path) -> None:
    binds = (
        ("tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
        if kind == "tcp"
        else (f"ipc://{tmp_path}/a.ipc", f"ipc://{tmp_path}/b.ipc")
    )
    a, b = pair(*binds)
    try:
        assert a.address.startswith(f"{kind}://") and a.peers == ("b",)
        rng = np.random.default_rng(0)
        qs = [rng.normal(size=36) for _ in range(20)]
        for k, q in enumerate(qs):
            a.send("b", make_message("q", "a", k, q=q))
            a.send("b", make_message("action", "a", k, action=k % 6, rank=1))
        a.send("b", make_message("state", "a", 7, cell=np.array([1, 2, 3])))
        a.send("b", make_message("state", "a", 7, cell=np.array([4, 5, 6])))
        # Asked out of send order: each (kind, sender, step) is kept until asked for.
        for k in reversed(range(20)):
            assert b.receive("action", "a", k, timeout=5).payload["action"] == k % 6
            got = b.receive("q", "a", k, timeout=5).payload["q"]
            assert got.dtype == np.float64 and np.array_equal(got, qs[k])
        # Two messages under one key arrive in the order sent.
        assert b.receive("state", "a", 7, timeout=5).payload["cell"].tolist() == [1, 2, 3]
        assert b.receive("state", "a", 7, timeout=5).payload["cell"].tolist() == [4, 5, 6]
        b.broadcast(make_message("reward", "b", 0, reward=0.1))
        assert a.receive("reward", "b", 0, timeout=5).payload["reward"] == 0.1
    finally:
        a.close()
        b.close()


def test_a_silent_peer_times_out_then_is_found_dead() -> None:
    a, b = pair("tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
    try:
        with pytest.raises(MessageTimeout, match="no 'q' message from 'a' for step 3"):
            b.receive("q", "a", 3, timeout=0.1)
        assert b.dead_peers() == {}
        a.close()  # its heartbeats stop
        with pytest.raises(PeerDead, match="agent 'a' is dead: no heartbeat") as err:
            b.receive("q", "a", 3, timeout=30)
        assert err.value.peer == "a" and err.value.silent_s > FAST.dead_after_s
    finally:
        a.close()
        b.close()


def test_injected_delay_holds_a_message_back() -> None:
    a, b = pair("tcp://127.0.0.1:*", "tcp://127.0.0.1:*", faults=LinkFaults(delay_s=0.5))
    try:
        a.send("b", make_message("q", "a", 0, q=np.ones(3)))
        with pytest.raises(MessageTimeout):
            b.receive("q", "a", 0, timeout=0.1)
        assert b.receive("q", "a", 0, timeout=10).payload["q"].tolist() == [1, 1, 1]
    finally:
        a.close()
        b.close()


def test_injected_loss_drops_exactly_the_messages_whose_draw_says_so() -> None:
    a = ZmqTransport("a", "tcp://127.0.0.1:*", faults=LinkFaults(loss_prob=0.4), loss_seed=11)
    b = ZmqTransport("b", "tcp://127.0.0.1:*")
    try:
        a.connect({"b": b.address})
        # The draw is a function of the message's identity alone: asked in any order first.
        draws = [loss_draw(11, "a", "b", "state", k, 0, 0) for k in reversed(range(60))][::-1]
        for k in range(60):
            a.send("b", make_message("state", "a", k, cell=np.array([k, 0, 0])))
        expected = [k for k in range(60) if draws[k] >= 0.4]
        assert 10 < len(expected) < 50 and a.lost == 60 - len(expected)
        for k in expected:
            assert b.receive("state", "a", k, timeout=5).payload["cell"][0] == k
        # One sender's messages arrive in order: any other one sent before the last delivered
        # one would be there by now; the few after it get a moment to show up.
        for k in sorted(set(range(60)) - set(expected)):
            with pytest.raises(MessageTimeout):
                b.receive("state", "a", k, timeout=0.0 if k < expected[-1] else 0.2)
    finally:
        a.close()
        b.close()


def test_the_loss_of_a_message_does_not_depend_on_the_requests_sent_before() -> None:
    def arrived(requests_s: float) -> list[int]:
        faults = LinkFaults(loss_prob=0.3, resend_after_s=0.01)
        a = ZmqTransport("a", "tcp://127.0.0.1:*", faults=faults, loss_seed=3)
        b = ZmqTransport("b", "tcp://127.0.0.1:*", loss_seed=3)
        try:
            a.connect({"b": b.address})
            b.connect({"a": a.address})
            if requests_s:
                # a asks b again and again for a message b never sends (lossy requests too).
                with pytest.raises(MessageTimeout):
                    a.receive("q", "b", 999, timeout=requests_s)
            for k in range(40):
                a.send("b", make_message("state", "a", k, cell=np.array([k, 0, 0])))
            time.sleep(0.3)
            got = []
            for k in range(40):
                with contextlib.suppress(MessageTimeout):
                    got.append(int(b.receive("state", "a", k, timeout=0).payload["cell"][0]))
            return got
        finally:
            a.close()
            b.close()

    expected = [k for k in range(40) if loss_draw(3, "a", "b", "state", k, 0, 0) >= 0.3]
    assert 10 < len(expected) < 38
    assert arrived(0.0) == expected
    assert arrived(0.055) == expected  # after about five requests


# ---------------------------------------------------------------------- agents as processes
def small(name: str, **overrides: object) -> Scenario:
    base = {"learner.max_steps": 50, "agents.heartbeat_s": 0.05, "agents.dead_after_s": 1.0}
    return with_overrides(load_scenario(name), {**base, **overrides})


def run_both(scenario: Scenario, approx: str | None, episodes: int, *, learns: bool = True) -> None:
    """Train and evaluate in-process and with one process per agent; all must be equal."""
    game = CoverageGame(scenario)
    team = Team(game, approx)
    ref = train(game, team, episodes, seed=scenario.seed)
    ref_eval = evaluate_greedy(game, team, starts=5, max_steps=15, seed=scenario.seed)
    with ProcessTeam(game, approx) as pt:
        got = train(game, pt, episodes, seed=scenario.seed)
        got_eval = evaluate_greedy(game, pt, starts=5, max_steps=15, seed=scenario.seed)
        thetas = pt.thetas
        assert pt.stats.rounds > 100 and pt.stats.fallbacks == 0
    assert got.steps_per_episode == ref.steps_per_episode
    assert got.ce_paths == ref.ce_paths
    assert got_eval == ref_eval
    for mine, theirs in zip(thetas, team.thetas, strict=True):
        assert np.array_equal(mine, theirs)
    # Rewards came (theta moved), or none did and every decision was a tie (the convention).
    assert any(np.any(t != 0) for t in thetas) == learns


def test_processes_reach_the_in_process_decisions_over_tcp() -> None:
    run_both(small("lab_2drone"), None, 6)


def test_processes_reach_the_in_process_decisions_over_ipc_with_delay() -> None:
    s = small("paper_sim_3uav", **{"agents.transport": "ipc", "agents.message_delay_s": 0.002})
    run_both(s, None, 2, learns=False)


def test_baseline_agents_as_processes_match() -> None:
    run_both(small("lab_2drone", **{"learner.max_steps": 30}), "baseline", 4)


def test_a_trained_team_moved_into_processes_decides_as_it_would_have() -> None:
    s = small("lab_2drone")
    game = CoverageGame(s)
    ref, moved = Team(game), Team(game)
    train(game, ref, 3, seed=s.seed)
    train(game, moved, 3, seed=s.seed)
    more = train(game, ref, 3, seed=s.seed, first_episode=3)
    with ProcessTeam.from_team(moved) as pt:
        got = train(game, pt, 3, seed=s.seed, first_episode=3)
        thetas = pt.thetas
    assert got.steps_per_episode == more.steps_per_episode
    assert all(np.array_equal(a, b) for a, b in zip(thetas, ref.thetas, strict=True))


def test_an_agent_started_by_hand_joins_through_the_scenario_addresses(tmp_path: Path) -> None:
    with socket.socket() as probe:  # a free loopback port for the driver
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    s = small(
        "lab_2drone",
        **{"agents.external": ["ardrone2"], "agents.addresses": [f"driver=tcp://127.0.0.1:{port}"]},
    )
    cmd = [sys.executable, "-m", "learner.agent_process", "ardrone2"]
    hand = subprocess.Popen([*cmd, "--driver", f"tcp://127.0.0.1:{port}"])
    try:
        game = CoverageGame(s)
        with ProcessTeam(game) as pt:
            assert pt.t.address == f"tcp://127.0.0.1:{port}"
            got = train(game, pt, 3, seed=s.seed)
        ref = train(game, Team(game), 3, seed=s.seed)
        assert got.steps_per_episode == ref.steps_per_episode
        assert hand.wait(timeout=20) == 0  # it left on the driver's bye
    finally:
        if hand.poll() is None:
            hand.kill()


@pytest.mark.parametrize(
    ("loss", "resend_s", "rounds"),
    [(0.04, 0.0, 50), (0.1, 0.02, 30)],
    ids=["loss-no-repeats", "loss-with-repeats"],
)
def test_loss_and_delay_never_send_two_drones_into_one_cell(
    loss: float, resend_s: float, rounds: int
) -> None:
    s = small(
        "paper_sim_3uav",
        **{
            "agents.message_loss_prob": loss,
            "agents.message_delay_s": 0.003,
            "agents.resend_after_s": resend_s,
            "agents.round_timeout_s": 0.12 if resend_s == 0 else 1.0,
        },
    )
    game = CoverageGame(s)
    rng = np.random.default_rng(5)
    state = random_start(game, rng)
    agreed = fell_back = 0
    with team_for(game, mode="processes") as pt:
        assert isinstance(pt, ProcessTeam)
        rules = fallback_rules(game, pt)
        for _ in range(rounds):
            actions = pt.act(state, 0.3)
            nxt = rules.step_cells(state, actions)
            joints = set(pt.last_joints.values())
            if pt.fell_back:
                fell_back += 1
                assert np.array_equal(nxt, state)  # everybody stays
                assert len(joints) > 1 or -1 in joints
            else:
                agreed += 1
                assert joints == {game.joint_index(actions)}  # one joint action, taken by all
            assert len({tuple(c) for c in nxt}) == game.m  # never two UAVs in one cell
            pt.observe(0.0, False)
            state = nxt
        assert pt.stats.rounds == rounds and pt.stats.fallbacks == fell_back
    if resend_s == 0:
        # About 18 messages a round: many rounds lose one, and then everybody stays.
        assert agreed > 0 and fell_back > 0
    else:
        # Asking again recovers lost messages within the round's time.
        assert agreed >= 0.8 * rounds


def test_a_killed_agent_process_is_detected_by_heartbeat() -> None:
    s = small("paper_sim_3uav", **{"agents.kill_agent": "uav2", "agents.kill_at_step": 15})
    game = CoverageGame(s)
    pt = ProcessTeam(game)
    try:
        with pytest.raises(AgentDead) as err:
            train(game, pt, 5, seed=s.seed)
        message = str(err.value)
        assert "agent 'uav2' is dead: no heartbeat for" in message
        assert "SIGKILL" in message and "fault injection" in message
        assert pt.step == 15
        with pytest.raises(AgentDead):  # the team stays dead, at once
            pt.act(np.zeros((3, 3), np.int64), 0.0)
    finally:
        pt.close()
    assert all(p.poll() is not None for p in pt._procs.values())  # no agent left behind


def test_learn_command_with_agent_processes(tmp_path: Path) -> None:
    from testbed.cli import build_parser

    s = small("lab_2drone", **{"learner.eval_starts": 5, "learner.eval_max_steps": 15})
    path = tmp_path / "s.toml"
    path.write_text(to_toml(s))
    # The real command line, agents as processes...
    out = tmp_path / "processes"
    cmd = [sys.executable, "-m", "testbed", "learn", str(path), "--episodes", "3", "--quiet"]
    proc = subprocess.run(
        [*cmd, "--agents", "processes", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    b = json.loads((out / "summary.json").read_text())
    assert (out / "agent_ardrone1.log").is_file()
    assert b["agents_mode"] == "processes" and b["agent_fallbacks"] == 0

    def learn(*args: str | Path) -> int:
        ns = build_parser().parse_args(
            ["learn", str(path), "--episodes", "3", "--quiet", *map(str, args)]
        )
        return int(ns._run(ns))

    # ...against the same command in this process, agents in-process.
    assert learn("--out", tmp_path / "inprocess") == 0
    a = json.loads((tmp_path / "inprocess" / "summary.json").read_text())
    varying = {"wall_s", "train_wall_s", "steps_per_s", "started_utc", "argv"}
    agents = {
        "agents_mode",
        "engine",  # what stepped the team: compiled in process, the agents as processes
        "agent_rounds",
        "agent_fallbacks",
        "agent_fallback_reasons",
        "agent_bootstrap_failures",
    }
    assert {k: v for k, v in a.items() if k not in varying | agents} == {
        k: v for k, v in b.items() if k not in varying | agents
    }

    killed = tmp_path / "killed.toml"
    killed.write_text(
        to_toml(with_overrides(s, {"agents.kill_agent": "ardrone1", "agents.kill_at_step": 10}))
    )
    path = killed
    assert learn("--agents", "processes", "--out", tmp_path / "killed") == 1
    summary = json.loads((tmp_path / "killed" / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert "agent 'ardrone1' is dead: no heartbeat" in summary["reason"]
