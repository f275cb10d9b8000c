"""The team with one OS process per agent: the driver's side of ``--agents processes``.

:class:`ProcessTeam` has the interface of the in-process :class:`learner.agents.Team`
(``act``, ``observe``, ``finish``, ``set_learning``, ``thetas``, ``agents``, ``step``), so the
training loop, the greedy evaluation, checkpoints and the trial drive either the same way::

    with team_for(game, "fsr", 7) as team:       # Team or ProcessTeam by [agents] mode
        result = train(game, team, episodes, seed=7)

Each agent runs :mod:`learner.agent_process` and talks to its peers only over ZeroMQ; the
driver sends each agent its own cell and receives its action and the joint action it agreed.
A round is executed only when every agent agreed the same joint action; otherwise every UAV
stays (:attr:`ProcessTeam.fell_back`: :func:`learner.train.run_episode` applies it, and
:func:`fallback_rules` gives the trial its move rules), so two UAVs are never sent into one cell (the joint action itself already respects the game's rule).
Without faults every round agrees and the results equal the in-process team's for the same
seed. A dead agent (no heartbeat for ``dead_after_s``) raises :class:`AgentDead`.

Nothing learned is lost with a dead agent: at the end of every ``snapshot_every``-th learning
episode the driver asks every agent for its theta and collects the replies along with the
next round's (no extra wait), so it always holds each agent's theta as of its last report
(:attr:`ProcessTeam.snapshots`). After a death, :meth:`ProcessTeam.salvage` gives the
survivors' current theta and the dead agent's last snapshot, each with the episode it is from.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import zmq

from learner.agent_process import DRIVER, FIRST_COMMAND, NO_JOINT, setup_payload
from learner.agents import Team
from learner.game import CoverageGame
from learner.messaging import Message, MessageError, MessageTimeout
from learner.transport_zmq import (
    LinkFaults,
    Liveness,
    PeerDead,
    ZmqTransport,
    endpoint_address,
)
from scenarios import InputError, ScenarioError, to_toml
from scenarios.stop_signals import signals_deferred

log = logging.getLogger(__name__)

#: Seconds an agent gets to exit after ``bye`` before it is terminated.
EXIT_GRACE_S = 5.0


class AgentDead(MessageError):  # noqa: N818 (a state of an agent, named as such)
    """An agent process stopped: no heartbeat for ``dead_after_s`` (the reason says which)."""


class _Died(Exception):  # noqa: N818 (internal: which agent, and the reason)
    """Internal: ``agent`` stopped answering (``reason``); the team turns it into AgentDead."""

    def __init__(self, agent: str, reason: str) -> None:
        super().__init__(reason)
        self.agent = agent
        self.reason = reason


class AgentStartError(MessageError):
    """An agent process did not start or did not say hello in time."""


@dataclass
class RoundStats:
    """Decision rounds so far: all, those that fell back to stay, and why the last did."""

    rounds: int = 0
    fallbacks: int = 0
    last_reason: str = ""
    reasons: dict[str, int] = field(default_factory=dict)
    #: Bootstrap rounds (``finish``) in which an agent missed a message and dropped its update.
    bootstrap_failures: int = 0


@dataclass(frozen=True)
class ThetaSnapshot:
    """One agent's parameters as the driver last received them.

    Attributes:
        theta: the agent's theta (its shape is the approximation's, e.g. (features, joint
            actions) for FSR).
        episodes: learning episodes this team had ended when the agent reported it (0: as the
            team started); the theta holds every update of those episodes.
        current: True when fetched after the episodes ended: it then also holds the updates
            of the episode in progress (a survivor's theta after a death).
    """

    theta: np.ndarray
    episodes: int
    current: bool = False


@dataclass(frozen=True)
class Salvage:
    """What a team with a dead agent kept: one theta per agent, in team order.

    Attributes:
        dead: the reason the team died (names the agent and, if known, its exit signal).
        agents: each agent's view (name, theta), what a checkpoint saves.
        sources: per agent, the snapshot its theta is (see :class:`ThetaSnapshot`).
    """

    dead: str
    agents: list[AgentView]
    sources: dict[str, ThetaSnapshot]

    def describe(self, first_episode: int = 0) -> dict[str, dict[str, Any]]:
        """Per agent: ``episodes_done`` (counted from ``first_episode``) and ``theta`` source.

        ``theta`` is ``current`` (fetched after the death: the episodes done plus the updates
        of the episode in progress) or ``last report`` (its snapshot at that episode's end).
        """
        return {
            name: {
                "episodes_done": first_episode + src.episodes,
                "theta": "current" if src.current else "last report",
            }
            for name, src in self.sources.items()
        }


@dataclass(frozen=True)
class _Counts:
    counts: dict[str, int]


@dataclass(frozen=True)
class AgentView:
    """What the training loop and checkpoints read of an agent (fetched from its process)."""

    name: str
    theta: np.ndarray
    solver: _Counts | None
    team: ProcessTeam | None = None

    def drop_pending(self) -> None:
        """Forget the agent's pending update (every agent's: one command for the team)."""
        if self.team is not None:
            self.team.drop_pending()


class StayOnFallback:
    """The game's moves, except that a round that fell back leaves every UAV where it is.

    Give it to a loop that turns actions into cells (the trial's ``rules``).
    """

    def __init__(self, game: CoverageGame, team: ProcessTeam) -> None:
        self.game = game
        self.team = team

    def step_cells(self, state: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The game's next cells, or ``state`` unchanged when the round fell back."""
        if self.team.fell_back:
            return np.array(state, dtype=np.int64, copy=True)
        return self.game.step_cells(state, actions)


def fallback_rules(game: CoverageGame, team: Any) -> Any:
    """The move rules for ``team``: :class:`StayOnFallback` for a process team, else ``game``."""
    return StayOnFallback(game, team) if isinstance(team, ProcessTeam) else game


class ProcessTeam:
    """m agent processes and the driver's ZeroMQ endpoint (see the module doc).

    Args:
        game: the coverage game (its scenario's ``[agents]`` section says where and how).
        approx, seed, objective, solver, backup, thetas: as for :class:`learner.agents.Team`.
        log_dir: where each agent's stderr goes (``agent_<name>.log``); default a temp dir.
        snapshot_every: ask every agent for its theta at the end of every this many learning
            episodes (0: never; the snapshot at the start is always taken).
    """

    def __init__(
        self,
        game: CoverageGame,
        approx: str | None = None,
        seed: int | None = None,
        *,
        objective: str | None = None,
        solver: str | None = None,
        backup: str | None = None,
        thetas: list[np.ndarray] | None = None,
        log_dir: Path | str | None = None,
        draws_done: int = 0,
        snapshot_every: int = 1,
    ) -> None:
        s = game.scenario
        self.game = game
        self.approx = approx or s.learner.approx
        self.seed = s.seed if seed is None else int(seed)
        self.names = game.names
        self.order = game.rank_order
        self.step = 0
        self.learning = True
        self.fell_back = False
        self.last_joints: dict[str, int] = {}
        self.last_paths: dict[str, str] = {}
        self.stats = RoundStats()
        self.cfg = s.agents
        self._check(s)
        self._cmd = FIRST_COMMAND
        self._pending = False
        self._killed: str | None = None
        self.dead: str | None = None  # the reason, once an agent was found dead
        self.dead_agent: str | None = None  # which agent, once found dead
        if snapshot_every < 0:
            raise InputError(f"snapshot_every: expected 0 or more episodes, got {snapshot_every}")
        self.snapshot_every = int(snapshot_every)
        #: Learning episodes ended so far (an ``observe`` with ``done``, or a ``finish``).
        self.episodes_ended = 0
        #: Each agent's theta as of its last report (see the module doc).
        self.snapshots: dict[str, ThetaSnapshot] = {}
        # Snapshot commands sent, not yet answered by all: command -> (episodes, waited for).
        self._snapshot_cmds: dict[int, tuple[int, set[str]]] = {}
        self._salvage: Salvage | None = None
        self._final: list[AgentView] | None = None  # what a closed team remembers
        self._closed = False
        self._started = False
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self._tmp = tempfile.TemporaryDirectory(prefix="agents-")
        self.log_dir = Path(log_dir) if log_dir is not None else Path(self._tmp.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        fixed = self.cfg.address_map()
        bind = fixed.get(DRIVER) or self._address(DRIVER, -1)
        try:
            self.t = ZmqTransport(
                DRIVER,
                bind,
                liveness=Liveness(self.cfg.heartbeat_s, self.cfg.dead_after_s),
                faults=LinkFaults(exempt=frozenset(self.names)),
                loss_seed=self.seed,
            )
        except zmq.ZMQError as exc:
            self._tmp.cleanup()
            raise ScenarioError(
                s.name, "agents", f"the driver cannot bind {bind} ({exc}); expected a free address"
            ) from None
        self._draws_done = int(draws_done)
        try:
            self._start(fixed, objective, solver, backup, thetas)
            self._started = True
            self._request_snapshot()  # the theta each agent starts from
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_team(cls, team: Team, *, log_dir: Path | str | None = None) -> ProcessTeam:
        """An in-process CE-Q team moved into processes.

        Same thetas, same shared stream position, so it decides exactly as ``team`` would from
        here on (the trial trains in-process, fast, then flies with agent processes). Pending
        updates are not carried: call it between episodes.
        """
        lr = team.game.scenario.learner
        agent = team.agents[0]
        pt = cls(
            team.game,
            team.approx,
            team.seed,
            thetas=[np.array(t) for t in team.thetas],
            log_dir=log_dir,
            # Every decision round (and every step-limit bootstrap) draws one step per agent.
            draws_done=team.step,
            objective=getattr(getattr(agent, "solver", None), "objective", None) or lr.ce,
            backup=getattr(agent, "backup", None),
        )
        pt.step = team.step
        return pt

    # -- start-up -----------------------------------------------------------------------
    def _check(self, s: Any) -> None:
        names = set(self.names)

        def not_a_uav(key: str, value: str) -> ScenarioError:
            expected = f"{value!r} is not a UAV; expected one of {sorted(names)}"
            return ScenarioError(s.name, key, expected)

        if self.cfg.kill_agent is not None and self.cfg.kill_agent not in names:
            raise not_a_uav("agents.kill_agent", self.cfg.kill_agent)
        for n in self.cfg.external:
            if n not in names:
                raise not_a_uav("agents.external", n)
        if self.cfg.kill_agent in self.cfg.external:
            raise ScenarioError(
                s.name,
                "agents.kill_agent",
                "an external agent cannot be killed by the driver; expected a driver-started agent",
            )
        for n in self.cfg.address_map():
            if n not in names and n != DRIVER:
                raise ScenarioError(
                    s.name,
                    "agents.addresses",
                    f"{n!r} is not a UAV or {DRIVER!r}; expected one of {[*sorted(names), DRIVER]}",
                )

    def _address(self, name: str, index: int) -> str:
        port = self.cfg.base_port + 1 + index if self.cfg.base_port else 0
        return endpoint_address(self.cfg.transport, self.cfg.host, port, self._tmp.name, name)

    def _start(
        self,
        fixed: dict[str, str],
        objective: str | None,
        solver: str | None,
        backup: str | None,
        thetas: list[np.ndarray] | None,
    ) -> None:
        for i, name in enumerate(self.names):
            if name in self.cfg.external:
                log.info("waiting for external agent %s to connect to %s", name, self.t.address)
                continue
            bind = fixed.get(name) or self._address(name, i)
            err = open(self.log_dir / f"agent_{name}.log", "wb")  # noqa: SIM115 (kept open)
            self._logs.append(err)
            cmd = [sys.executable, "-m", "learner.agent_process", name, "--driver", self.t.address]
            cmd += ["--bind", bind]
            if log.isEnabledFor(logging.DEBUG):
                cmd.append("-vv")
            elif log.isEnabledFor(logging.INFO):
                cmd.append("-v")
            # A process group of its own: Ctrl-C at a terminal interrupts the driver only,
            # which then still collects every agent's theta for the policy and says bye.
            # (Not a session of its own: the scheduler groups tasks by session, and one per
            # agent made a busy machine's rounds a third slower.)
            self._procs[name] = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
                process_group=0,
            )
        addresses = self._hellos()
        self.t.connect(addresses)
        text = to_toml(self.game.scenario)
        for i, name in enumerate(self.names):
            payload = setup_payload(
                text,
                approx=self.approx,
                seed=self.seed,
                game=self.game,
                addresses=addresses,
                objective=objective,
                solver=solver,
                backup=backup,
                theta=None if thetas is None else thetas[i],
                draws_done=self._draws_done,
            )
            self.t.send(name, Message("hello", DRIVER, 0, payload))

    def _hellos(self) -> dict[str, str]:
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        addresses: dict[str, str] = {}
        for name in self.names:
            while name not in addresses:
                proc = self._procs.get(name)
                if proc is not None and proc.poll() is not None:
                    raise AgentStartError(
                        f"agent {name} exited with {proc.returncode} at start-up: "
                        f"{self._log_tail(name)}"
                    )
                if time.monotonic() > deadline:
                    raise AgentStartError(
                        f"agent {name} did not say hello within {self.cfg.startup_timeout_s} s "
                        f"(driver at {self.t.address})"
                    )
                with contextlib.suppress(MessageTimeout):
                    msg = self.t.receive("hello", name, 0, timeout=0.1)
                    addresses[name] = str(msg.payload["address"])
        return addresses

    def _log_tail(self, name: str) -> str:
        try:
            lines = (self.log_dir / f"agent_{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    # -- commands -----------------------------------------------------------------------
    def _command(self, op: str, **payload: Any) -> int:
        return self._command_each(op, [payload] * len(self.names))

    def _command_each(self, op: str, per_agent: list[dict[str, Any]]) -> int:
        c = self._cmd
        self._cmd += 1
        # Every agent gets the command or none does: an agent serves commands in order, so
        # one that missed command c (Ctrl-C between two sends) would never answer c + 1.
        with signals_deferred():
            for name, extra in zip(self.names, per_agent, strict=True):
                self.t.send(name, Message("hello", DRIVER, c, {"op": op, **extra}))
        return c

    def _replies(self, c: int, timeout_s: float) -> dict[str, Message]:
        if self.dead is not None:
            raise AgentDead(self.dead)
        try:
            out = self._collect(c, self.names, timeout_s)
        except _Died as exc:
            self.dead, self.dead_agent = exc.reason, exc.agent
            raise AgentDead(exc.reason) from None
        if self._snapshot_cmds:
            self._harvest_snapshots()
        return out

    def _collect(self, c: int, names: Sequence[str], timeout_s: float) -> dict[str, Message]:
        """The replies of ``names`` to command ``c``; :class:`_Died` names one that is dead."""
        out: dict[str, Message] = {}
        deadline = time.monotonic() + timeout_s
        for name in names:
            while name not in out:
                try:
                    out[name] = self.t.receive("hello", name, c, timeout=0.05)
                except MessageTimeout:
                    self._check_alive(names)
                    if time.monotonic() > deadline:
                        raise _Died(
                            name,
                            f"agent {name!r} did not answer command {c} within {timeout_s:.3g} s",
                        ) from None
                except PeerDead as exc:
                    raise _Died(exc.peer, self._dead_reason(exc.peer, exc.silent_s)) from None
        return out

    def _check_alive(self, names: Sequence[str]) -> None:
        dead = {n: s for n, s in self.t.dead_peers().items() if n in names}
        if dead:
            name, silent = next(iter(dead.items()))
            raise _Died(name, self._dead_reason(name, silent))

    def _dead_reason(self, name: str, silent_s: float) -> str:
        proc = self._procs.get(name)
        how = ""
        if proc is not None and proc.poll() is not None:
            code = proc.returncode
            how = f"; its process exited ({signal.Signals(-code).name if code < 0 else code})"
        killed = " (killed by fault injection)" if name == self._killed else ""
        return f"agent {name!r} is dead: no heartbeat for {silent_s:.2f} s{how}{killed}"

    def _reply_timeout(self) -> float:
        # A round takes at most the round timeout plus computing; death is detected earlier.
        return self.cfg.round_timeout_s * 4 + self.cfg.dead_after_s + 10.0

    def _maybe_kill(self) -> None:
        name = self.cfg.kill_agent
        if name is None or self._killed is not None or self.stats.rounds < self.cfg.kill_at_step:
            return
        proc = self._procs[name]
        log.warning(
            "fault injection: killing agent %s (pid %d) at round %d",
            name,
            proc.pid,
            self.stats.rounds,
        )
        os.kill(proc.pid, signal.SIGKILL)
        self._killed = name

    def act(self, state: np.ndarray, epsilon: float) -> np.ndarray:
        """One decision round for joint state ``state`` (m, 3): the joint action (m,) int64.

        When the agents did not all agree the same joint action, :attr:`fell_back` is True
        and every UAV must stay (the returned actions are then the agents' own choices, for
        the record only).
        """
        self._maybe_kill()
        k = self.step
        c = self._command_each(
            "act",
            [
                {"k": k, "cell": np.asarray(state[i], np.int64), "epsilon": float(epsilon)}
                for i in range(len(self.names))
            ],
        )
        replies = self._replies(c, self._reply_timeout())
        actions = np.array([int(replies[n].payload["action"]) for n in self.names], np.int64)
        #: The joint action each agent agreed this round (-1: it could not), for the record.
        self.last_joints = {n: int(replies[n].payload["joint"]) for n in self.names}
        #: Each agent's decision path this round ("explore": the random joint action).
        self.last_paths = {n: str(replies[n].payload.get("path", "")) for n in self.names}
        joints = set(self.last_joints.values())
        ok = all(bool(replies[n].payload["ok"]) for n in self.names)
        if self.approx == "baseline":
            agreed = ok  # independent learners: nothing to agree, each acts on its own
        else:
            agreed = ok and len(joints) == 1 and NO_JOINT not in joints
            if agreed and self.game.joint_index(actions) != joints.pop():
                raise MessageError(f"round {k}: agents agreed a joint action none of them took")
        self.fell_back = not agreed
        self.stats.rounds += 1
        if self.fell_back:
            errors = [str(replies[n].payload.get("error", "")) for n in self.names]
            reason = next((e for e in errors if e), "agents announced different joint actions")
            self.stats.fallbacks += 1
            self.stats.last_reason = reason
            kind = (
                "peer dead"
                if any("is dead" in e for e in errors)
                else ("message missing" if any(errors) else "disagreement")
            )
            self.stats.reasons[kind] = self.stats.reasons.get(kind, 0) + 1
            log.info("round %d falls back to stay: %s", k, reason)
        return actions

    def observe(self, rewards: np.ndarray | float, done: bool) -> None:
        """The round's rewards (a scalar is the shared GR) and whether the episode ended."""
        k = self.step
        r = np.broadcast_to(np.asarray(rewards, dtype=float), (len(self.names),))
        self._command_each(
            "observe",
            [
                {"k": k, "reward": float(r[i]), "done": bool(done), "fallback": self.fell_back}
                for i in range(len(self.names))
            ],
        )
        self._pending = self.learning and not done and not self.fell_back
        self.step += 1
        if done:
            self._episode_ended()

    def finish(self, state: np.ndarray) -> None:
        """An episode cut at the step limit: the last update bootstraps from ``state``."""
        if not self._pending:
            self._episode_ended()
            return
        k = self.step
        c = self._command_each(
            "finish",
            [{"k": k, "cell": np.asarray(state[i], np.int64)} for i in range(len(self.names))],
        )
        # Wait for every agent: one that ran ahead into the next round would forget what it
        # sent in this one, and a peer asking again for a lost message would wait in vain.
        replies = self._replies(c, self._reply_timeout())
        errors = [str(replies[n].payload.get("error", "")) for n in self.names]
        if any(errors):
            self.stats.bootstrap_failures += 1
            log.info("bootstrap %d lost its update: %s", k, next(e for e in errors if e))
        self._pending = False
        self.step += 1
        self._episode_ended()

    def set_learning(self, on: bool) -> None:
        """Learning on or off (off: greedy evaluation, nothing updated)."""
        self.learning = bool(on)
        self._pending = False
        self._command("learning", on=bool(on))

    def drop_pending(self) -> None:
        """Every agent forgets its pending update (an episode ended without a bootstrap)."""
        self.set_learning(self.learning)

    @property
    def thetas(self) -> list[np.ndarray]:
        """Each agent's parameters, in team order (after a death: :meth:`salvage`'s)."""
        if self._closed:
            return [a.theta for a in self._closed_agents()]
        if self.dead is not None:
            return [a.theta for a in self.salvage().agents]
        c = self._command("theta")
        replies = self._replies(c, self._reply_timeout())
        return [np.array(replies[n].payload["theta"]) for n in self.names]

    def _closed_agents(self) -> list[AgentView]:
        if self._final is None:
            raise AgentDead(self.dead or "the process team is closed and kept no parameters")
        return list(self._final)

    @property
    def agents(self) -> list[AgentView]:
        """One entry per UAV, in team order (after a death: :meth:`salvage`'s)."""
        if self._closed:
            return self._closed_agents()
        if self.dead is not None:
            return self.salvage().agents
        thetas = self.thetas
        c = self._command("counts")
        replies = self._replies(c, self._reply_timeout())
        out = []
        for name, theta in zip(self.names, thetas, strict=True):
            counts = {
                k[6:]: int(v) for k, v in replies[name].payload.items() if k.startswith("count:")
            }
            solver = _Counts(counts) if self.approx != "baseline" else None
            out.append(AgentView(name, theta, solver, self))
        return out

    # -- snapshots ----------------------------------------------------------------------
    def _episode_ended(self) -> None:
        if not self.learning:
            return
        self.episodes_ended += 1
        if self.snapshot_every and self.episodes_ended % self.snapshot_every == 0:
            self._request_snapshot()

    def _request_snapshot(self) -> None:
        """Ask every agent for its theta; the replies are collected with later replies.

        The agents serve commands in order, so each reply holds every update up to here.
        """
        if self.dead is not None:
            return
        c = self._command("theta")
        self._snapshot_cmds[c] = (self.episodes_ended, set(self.names))

    def _harvest_snapshots(self) -> None:
        """Take the snapshot replies that have arrived (no waiting)."""
        for c in sorted(self._snapshot_cmds):
            episodes, waiting = self._snapshot_cmds[c]
            for name in sorted(waiting):
                try:
                    msg = self.t.receive("hello", name, c, timeout=0.0)
                except (MessageTimeout, PeerDead):
                    continue
                waiting.discard(name)
                # Replies come in command order: a later one never precedes an earlier one.
                self.snapshots[name] = ThetaSnapshot(np.array(msg.payload["theta"]), episodes)
            if not waiting:
                del self._snapshot_cmds[c]

    def salvage(self) -> Salvage:
        """After a death: every agent's theta, the survivors' current one if they answer.

        The dead agent's theta is its last snapshot (see the module doc); a survivor's is
        fetched now (its snapshot if it does not answer either). Taken once, then kept.

        Raises:
            MessageError: the team is not dead (use :attr:`thetas`).
        """
        if self._salvage is not None:
            return self._salvage
        if self.dead is None:
            raise MessageError("salvage: no agent is dead; expected a team with a dead agent")
        self._harvest_snapshots()
        sources = dict(self.snapshots)
        survivors = [n for n in self.names if n != self.dead_agent and n in self.t.peers]
        if survivors and not self._closed:
            c = self._cmd
            self._cmd += 1
            with signals_deferred():
                for name in survivors:
                    self.t.send(name, Message("hello", DRIVER, c, {"op": "theta"}))
            for name in survivors:
                try:
                    msg = self._collect(c, [name], self._reply_timeout())[name]
                except _Died as exc:
                    log.warning("salvage: %s; keeping its last snapshot", exc.reason)
                    continue
                theta = np.array(msg.payload["theta"])
                sources[name] = ThetaSnapshot(theta, self.episodes_ended, current=True)
        missing = [n for n in self.names if n not in sources]
        if missing:
            raise AgentDead(f"{self.dead}; no theta of {missing} was ever received")
        views = [AgentView(n, sources[n].theta, None, None) for n in self.names]
        self._salvage = Salvage(self.dead, views, {n: sources[n] for n in self.names})
        self._final = views
        return self._salvage

    # -- shutdown -----------------------------------------------------------------------
    def close(self) -> None:
        """Keep the final parameters, say bye, wait for the agents, release all.

        Keep the final parameters (``thetas`` and ``agents`` still answer; after a death,
        :meth:`salvage`'s), say bye, wait for the agents to exit (terminate them if they do
        not), release all.
        """
        if self._closed:
            return
        alive = getattr(self, "t", None) is not None and bool(self.t.peers)
        if alive and self._started:
            with contextlib.suppress(MessageError):
                if self.dead is None:
                    self._final = [AgentView(a.name, a.theta, a.solver, None) for a in self.agents]
                else:
                    self.salvage()  # the survivors' theta too, before they say bye
        self._closed = True
        with contextlib.suppress(MessageError, InputError):
            if alive:
                self._command("bye")
        deadline = time.monotonic() + EXIT_GRACE_S
        for proc in self._procs.values():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        for f in self._logs:
            f.close()
        if getattr(self, "t", None) is not None:
            self.t.close()
        self._tmp.cleanup()

    def __enter__(self) -> ProcessTeam:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


AGENT_MODES = ("inprocess", "processes")


@contextlib.contextmanager
def team_for(
    game: CoverageGame,
    approx: str | None = None,
    seed: int | None = None,
    *,
    thetas: list[np.ndarray] | None = None,
    mode: str | None = None,
    log_dir: Path | str | None = None,
    **options: Any,
) -> Iterator[Team | ProcessTeam]:
    """The team for ``mode`` (default: the scenario's ``[agents] mode``), closed on exit.

    ``inprocess`` gives a :class:`learner.agents.Team`; ``processes`` a :class:`ProcessTeam`
    (``log_dir`` gets the agents' logs). ``options``: ``objective``, ``solver``, ``backup``.
    """
    mode = mode or game.scenario.agents.mode
    if mode not in AGENT_MODES:
        raise InputError(f"--agents: expected one of {', '.join(AGENT_MODES)}, got {mode!r}")
    if mode == "inprocess":
        yield Team(game, approx, seed, thetas=thetas, **options)
        return
    team = ProcessTeam(game, approx, seed, thetas=thetas, log_dir=log_dir, **options)
    try:
        yield team
    finally:
        team.close()


def in_agents_mode(team: Team, log_dir: Path | str | None = None) -> Team | ProcessTeam:
    """``team`` in its scenario's ``[agents] mode``.

    Itself in-process, or moved into agent processes (:meth:`ProcessTeam.from_team`: the same
    decisions from here on).
    """
    if team.game.scenario.agents.mode == "processes":
        return ProcessTeam.from_team(team, log_dir=log_dir)
    return team


@contextlib.contextmanager
def closing_team(team: Any) -> Iterator[Any]:
    """Closes a :class:`ProcessTeam` on exit (it keeps its final parameters); else nothing."""
    try:
        yield team
    finally:
        if isinstance(team, ProcessTeam):
            team.close()


def team_summary(team: Any) -> dict[str, Any]:
    """Figures for a run's summary: where the agents ran and, for processes, their rounds."""
    if not isinstance(team, ProcessTeam):
        return {"agents_mode": "inprocess"}
    return {
        "agents_mode": "processes",
        "agent_rounds": team.stats.rounds,
        "agent_fallbacks": team.stats.fallbacks,
        "agent_fallback_reasons": dict(team.stats.reasons),
        "agent_bootstrap_failures": team.stats.bootstrap_failures,
    }


__all__ = [
    "AGENT_MODES",
    "AgentDead",
    "AgentStartError",
    "AgentView",
    "ProcessTeam",
    "RoundStats",
    "Salvage",
    "StayOnFallback",
    "ThetaSnapshot",
    "closing_team",
    "fallback_rules",
    "in_agents_mode",
    "team_for",
    "team_summary",
]
