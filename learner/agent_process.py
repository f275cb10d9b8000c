"""One UAV's learner agent in its own OS process, over the ZeroMQ transport.

Started by the driver (:class:`learner.process_team.ProcessTeam`) or by hand on another host::

    python -m learner.agent_process NAME --driver tcp://HOST:PORT [--bind ADDR] [--advertise ADDR]

The process binds its own address, says ``hello`` to the driver with it, receives its set-up
(the resolved scenario, the learner options, its starting theta and every peer's address),
builds exactly the agent object the in-process :class:`learner.agents.Team` builds for its UAV
(same seeds, same shared stream) and then serves the driver's commands, numbered 1, 2, ...:

``act``      one decision round: share the own cell, the Q vector, decide by the CE and the
             social convention, collect the peers' announcements; reply the own action and
             the joint action this agent agreed (-1 when a peer's message did not arrive in the
             round's time: the driver then makes every UAV stay).
``observe``  the reward of the round (no reply); ``fallback`` drops the transition.
``finish``   the bootstrap phase of an episode cut at the step limit; reply whether it worked
             (the driver waits, so no agent runs ahead while a peer still asks again).
``learning`` learning on or off. ``theta`` / ``counts``: reply the parameters / CE path counts.
``bye``      exit.

The process exits by itself when the driver stops sending heartbeats.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from learner.agents import BaselineAgent, CeqAgent, Team
from learner.game import CoverageGame
from learner.messaging import Message, MessageError, MessageTimeout
from learner.transport_zmq import LinkFaults, Liveness, PeerDead, ZmqTransport
from scenarios import Scenario, scenario_from_dict

log = logging.getLogger(__name__)

DRIVER = "driver"
#: Command numbers start here; 0 is the hello and set-up exchange.
FIRST_COMMAND = 1
NO_JOINT = -1


class CountingStream:
    """An agent's shared stream that counts its draws.

    Wraps an agent's shared stream to count its draws, so a failed round can still
    consume exactly one step of draws and keep every agent's stream in step.
    """

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.per_step = stream.per_step
        self.count = 0

    def next(self) -> list[float]:
        """The next step's draws, counted."""
        self.count += 1
        return self._stream.next()


@dataclass(frozen=True)
class Setup:
    """What the driver tells an agent at start-up (the set-up message's payload, decoded)."""

    scenario: Scenario
    approx: str
    seed: int
    objective: str | None
    solver: str | None
    backup: str | None
    overlap_on: str
    coverage_bound: int
    reward: float
    addresses: dict[str, str]
    theta: np.ndarray | None
    draws_done: int = 0


def setup_payload(
    scenario_toml: str,
    *,
    approx: str,
    seed: int,
    game: CoverageGame,
    addresses: dict[str, str],
    objective: str | None = None,
    solver: str | None = None,
    backup: str | None = None,
    theta: np.ndarray | None = None,
    draws_done: int = 0,
) -> dict[str, Any]:
    """The set-up message's payload (plain values only, as the wire needs).

    ``draws_done``: steps of the shared stream an in-process team already used (a team moved
    into processes after training continues its stream where it was).
    """
    payload: dict[str, Any] = {
        "scenario_toml": scenario_toml,
        "approx": approx,
        "seed": int(seed),
        "objective": objective or "",
        "solver": solver or "",
        "backup": backup or "",
        "overlap_on": game.overlap_on,
        "coverage_bound": int(game.fb),
        "reward": float(game.reward),
        "draws_done": int(draws_done),
    }
    for name, address in addresses.items():
        payload[f"address:{name}"] = address
    if theta is not None:
        payload["theta"] = np.asarray(theta, dtype=float)
    return payload


def decode_setup(payload: dict[str, Any]) -> Setup:
    """The set-up message's payload as a :class:`Setup` (its scenario parsed from TOML)."""
    data = tomllib.loads(str(payload["scenario_toml"]))
    return Setup(
        scenario=scenario_from_dict(data, "<set-up from driver>"),
        approx=str(payload["approx"]),
        seed=int(payload["seed"]),
        objective=str(payload["objective"]) or None,
        solver=str(payload["solver"]) or None,
        backup=str(payload["backup"]) or None,
        overlap_on=str(payload["overlap_on"]),
        coverage_bound=int(payload["coverage_bound"]),
        reward=float(payload["reward"]),
        addresses={k[8:]: str(v) for k, v in payload.items() if k.startswith("address:")},
        theta=payload.get("theta"),
        draws_done=int(payload.get("draws_done", 0)),
    )


def build_agent(setup: Setup, name: str, transport: ZmqTransport) -> CeqAgent | BaselineAgent:
    """The agent the in-process :class:`Team` would build for ``name``, on ``transport``.

    Built through :class:`Team` itself so that seeds and options are derived identically.
    """
    game = CoverageGame(
        setup.scenario,
        overlap_on=setup.overlap_on,
        coverage_bound=setup.coverage_bound,
        reward=setup.reward,
    )
    i = game.names.index(name)
    thetas = None
    if setup.theta is not None:
        # Team wants one theta per agent; only this agent's is used here.
        thetas = [setup.theta] * game.m
    team = Team(
        game,
        setup.approx,
        setup.seed,
        objective=setup.objective,
        solver=setup.solver,
        backup=setup.backup,
        thetas=thetas,
    )
    agent = team.agents[i]
    agent.t = transport
    if isinstance(agent, CeqAgent):
        for _ in range(setup.draws_done):
            agent.stream.next()
        # A CountingStream is a SharedStream as the agent uses it (next()), and counts draws.
        agent.stream = CountingStream(agent.stream)  # type: ignore[assignment]
    return agent


class AgentServer:
    """Serves the driver's commands for one agent (see the module doc)."""

    def __init__(self, agent: CeqAgent | BaselineAgent, transport: ZmqTransport, setup: Setup):
        self.agent = agent
        self.t = transport
        self.round_timeout_s = setup.scenario.agents.round_timeout_s
        self.rounds = 0
        self.failed_rounds = 0

    def serve(self) -> None:
        """Answer the driver's commands until it says bye."""
        c = FIRST_COMMAND
        while True:
            try:
                cmd = self.t.receive("hello", DRIVER, c, timeout=3600.0)
            except MessageTimeout:
                continue
            op = str(cmd.payload.get("op"))
            if op == "bye":
                return
            reply = self.handle(op, cmd.payload)
            if reply is not None:
                self.t.send(DRIVER, Message("hello", self.t.name, c, reply))
            c += 1

    def handle(self, op: str, p: dict[str, Any]) -> dict[str, Any] | None:
        """One command ``op`` with payload ``p``: the reply's payload, or None for no reply."""
        a = self.agent
        if op == "act":
            return self.act(int(p["k"]), np.asarray(p["cell"]), float(p["epsilon"]))
        if op == "observe":
            if bool(p["fallback"]):
                a.drop_pending()
            else:
                a.observe(int(p["k"]), float(p["reward"]), bool(p["done"]))
            return None
        if op == "finish":
            return self.finish(int(p["k"]), np.asarray(p["cell"]))
        if op == "learning":
            a.learning = bool(p["on"])
            a.drop_pending()
            return None
        if op == "theta":
            return {"theta": np.asarray(a.theta, dtype=float)}
        if op == "counts":
            solver = getattr(a, "solver", None)
            counts = dict(solver.counts) if solver is not None else {}
            return {f"count:{k}": int(v) for k, v in counts.items()}
        raise MessageError(f"{self.t.name}: unknown command {op!r}")

    def _discard_before(self, k: int) -> None:
        # Only the peers' late messages: the driver's commands are numbered on their own.
        self.t.discard_before(k, senders=[n for n in self.t.peers if n != DRIVER])

    def _draws(self) -> int:
        stream = getattr(self.agent, "stream", None)
        return stream.count if isinstance(stream, CountingStream) else 0

    def _resync(self, before: int) -> None:
        # Every agent draws one step of the shared stream per round, whatever happened.
        stream = getattr(self.agent, "stream", None)
        if isinstance(stream, CountingStream) and stream.count == before:
            stream.next()

    def act(self, k: int, cell: np.ndarray, epsilon: float) -> dict[str, Any]:
        """One decision round; never raises for a missing or late peer message."""
        a = self.agent
        self.rounds += 1
        self._discard_before(k)
        before = self._draws()
        self.t.round_deadline = time.monotonic() + self.round_timeout_s
        try:
            a.share_state(k, cell)
            a.share_q(k)
            action = a.decide(k, epsilon)
            joint = a.agreed_joint(k) if isinstance(a, CeqAgent) else NO_JOINT
            return {"ok": True, "action": int(action), "joint": int(joint), "path": a.last_path}
        except (MessageTimeout, PeerDead) as exc:
            self.failed_rounds += 1
            self._resync(before)
            log.info("%s: round %d failed: %s", self.t.name, k, exc)
            return {"ok": False, "action": -1, "joint": NO_JOINT, "path": "", "error": str(exc)}
        finally:
            self.t.round_deadline = None

    def finish(self, k: int, cell: np.ndarray) -> dict[str, Any]:
        """The bootstrap round of an episode cut at the step limit.

        Never raises for a missing or late peer message (the update is then dropped).

        It replies, like ``act``: the driver waits for every agent, so none moves on to the
        next round (forgetting what it sent in this one) while a peer still asks for a
        lost message of this one.
        """
        a = self.agent
        self._discard_before(k)
        before = self._draws()
        self.t.round_deadline = time.monotonic() + self.round_timeout_s
        try:
            a.share_state(k, cell)
            a.share_q(k)
            a.decide(k, 0.0, act=False)
            return {"ok": True}
        except (MessageTimeout, PeerDead) as exc:
            self._resync(before)
            a.drop_pending()
            log.info("%s: finish %d failed: %s", self.t.name, k, exc)
            return {"ok": False, "error": str(exc)}
        finally:
            self.t.round_deadline = None


def run_agent(name: str, driver: str, bind: str, advertise: str | None = None) -> int:
    """Connect to the driver, set up, serve until ``bye``; the exit status."""
    transport = ZmqTransport(name, bind)
    try:
        transport.connect({DRIVER: driver})
        hello = {"address": advertise or transport.address, "pid": os.getpid()}
        transport.send(DRIVER, Message("hello", name, 0, hello))
        cmd = transport.receive("hello", DRIVER, 0, timeout=120.0)
        setup = decode_setup(cmd.payload)
        agents = setup.scenario.agents
        transport.configure(
            Liveness(agents.heartbeat_s, agents.dead_after_s),
            LinkFaults(
                agents.message_delay_s,
                agents.message_loss_prob,
                exempt=frozenset({DRIVER}),
                resend_after_s=agents.resend_after_s,
            ),
            setup.seed,
        )
        transport.connect(setup.addresses)
        agent = build_agent(setup, name, transport)
        AgentServer(agent, transport, setup).serve()
        return 0
    except PeerDead as exc:
        log.warning("%s: the driver is gone (%s); exiting", name, exc)
        return 3
    finally:
        transport.close()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m learner.agent_process NAME --driver ADDRESS ...``; the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m learner.agent_process", description="one UAV's learner agent process"
    )
    parser.add_argument("name", help="the UAV's name in the scenario")
    parser.add_argument("--driver", required=True, help="the driver's address (tcp:// or ipc://)")
    parser.add_argument(
        "--bind", default="tcp://127.0.0.1:*", help="address to bind (default: loopback, any port)"
    )
    parser.add_argument("--advertise", default=None, help="address peers reach (default: bound)")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(
        level=level,
        format=f"%(relativeCreated)d ms %(levelname)s agent {args.name}: %(message)s",
        stream=sys.stderr,
    )
    return run_agent(args.name, args.driver, args.bind, args.advertise)


if __name__ == "__main__":
    raise SystemExit(main())
