"""The distributed learners.

One agent object per UAV, each with its own theta, talking only through a
:class:`~learner.messaging.Transport`.

One discrete step ``k`` of the team is four phases; a driver runs each phase on every agent
before the next (:class:`Team` does this in one process; with one process per agent each
agent just calls the phases in order and its receives block):

1. ``share_state(k, cell)``: broadcast the own cell.
2. ``share_q(k)``: receive the others' cells (the joint state S_k), compute the own
   Q_i(S_k, .) for all joint actions, broadcast it (CE-Q agents).
3. ``decide(k, epsilon)``, called in rank order (highest rank first): receive the others'
   Q vectors; apply the pending update of the previous step (its backup needs S_k); then
   with probability epsilon (a draw from the shared stream) take the random joint action the
   shared stream names, else solve the CE (closed form when the Q_i coincide, detected) and,
   if it has optimal pure joint actions, pick the own action by the social convention from
   the higher-ranked agents' announcements; a truly mixed CE is sampled with the shared
   stream. Broadcast the own action.
4. ``observe(k, reward, done)``: receive the remaining announcements (the joint action A_k)
   and keep (S_k, A_k, r) for the update, done at once when ``done`` (no bootstrap).

The shared stream is a ``numpy`` generator seeded identically on every agent (the
correlation device); every agent draws the same number of uniforms per step whatever it
does, so the streams stay in step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from learner.ce import CeResult, CeSolver, own_action_of, sample_joint, social_choice
from learner.features import Fsr, Rbf, make_features
from learner.game import N_ACTIONS, CoverageGame
from learner.messaging import InProcessHub, Message, Transport
from scenarios.streams import Stream, seed_of

_BLOCK = 8192
_MAX = np.maximum.reduce


def masked(q: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Q with the inadmissible joint actions set below every admissible one.

    The stage game on the admissible joint actions (deviating to an inadmissible action never
    pays).
    """
    if mask.all():
        return q
    adm = q[mask]
    floor = float(adm.min()) - 1.0 - float(adm.max() - adm.min())
    return np.where(mask, q, floor)


class SharedStream:
    """Uniforms in [0, 1) from a seeded generator, ``per_step`` of them per step."""

    __slots__ = ("_buf", "_pos", "_rng", "per_step")

    def __init__(self, seed: int, per_step: int) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self.per_step = per_step
        self._buf: list[float] = []
        self._pos = 0

    def generator(self) -> np.random.Generator:
        """A generator that continues this stream's draws.

        A generator whose next uniforms are this stream's next draws (for the compiled team,
        which draws ``per_step`` uniforms one by one: the same numbers). Refused once draws are
        buffered (the buffer's rest would be skipped).
        """
        if self._buf:
            raise RuntimeError("the shared stream has buffered draws; take its generator first")
        g = np.random.Generator(np.random.PCG64())
        g.bit_generator.state = self._rng.bit_generator.state
        return g

    def next(self) -> list[float]:
        """The next step's draws: [explore, random joint, mixed sample, turn 0, turn 1, ...]."""
        p = self._pos
        if p + self.per_step > len(self._buf):
            self._buf = self._rng.random(_BLOCK * self.per_step).tolist()
            p = 0
        self._pos = p + self.per_step
        return self._buf[p : p + self.per_step]


class _Learner:
    """What both kinds of agent share.

    Identity, transport, ``theta`` of shape (n_features, ``n_columns``), the TD update and the
    transition kept for the next step.
    """

    kind = ""

    def __init__(
        self,
        i: int,
        game: CoverageGame,
        features: Fsr | Rbf,
        transport: Transport,
        *,
        alpha: float,
        gamma: float,
        theta: np.ndarray | None,
        n_columns: int,
        admissible_only: bool,
    ) -> None:
        self.admissible_only = admissible_only
        self.i = i
        self.game = game
        self.m = game.m
        self.name = game.names[i]
        self.names = game.names
        self.features = features
        self.t = transport
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        shape = (features.n_features, n_columns)
        self.theta = np.zeros(shape) if theta is None else np.array(theta, dtype=float)
        if self.theta.shape != shape:
            raise ValueError(f"{self.name}: theta has shape {self.theta.shape}, expected {shape}")
        self.learning = True
        self.pending: tuple[np.ndarray, int, float] | None = None
        self.cell: tuple[int, int, int] = (0, 0, 0)
        # The step's encoded joint state and Q row (empty until phase 2 shares the state).
        self.enc: np.ndarray = np.empty(0)
        self.q: np.ndarray = np.empty(0)
        self.action = -1

    # -- phase 1 ---------------------------------------------------------------------------
    def share_state(self, step: int, cell: np.ndarray | tuple[int, int, int]) -> None:
        arr = np.array(cell, dtype=np.int64)
        self.cell = tuple(arr.tolist())
        self.t.broadcast(Message("state", self.name, step, {"cell": arr}))

    def _joint_state(self, step: int) -> list[tuple[int, int, int]]:
        """The own cell and the others' received cells of ``step``, in team order."""
        # Plain loops, not comprehensions: on Python 3.11 each comprehension is a function
        # call, and these run m times per step.
        out = []
        receive = self.t.receive
        for j, n in enumerate(self.names):
            if j == self.i:
                out.append(self.cell)
            else:
                out.append(tuple(receive("state", n, step).payload["cell"].tolist()))
        return out

    # -- learning --------------------------------------------------------------------------
    def _apply_pending(self, bootstrap: Callable[[], float]) -> None:
        """Apply the kept transition's update, bootstrapped from ``bootstrap()``.

        The kept transition's update with target r + gamma * ``bootstrap()`` (called only
        when learning).
        """
        if self.pending is None:
            return
        enc, a, r = self.pending
        self.pending = None
        if self.learning:
            self._update(enc, a, r + self.gamma * bootstrap())

    def _keep(self, action: int, reward: float, done: bool) -> None:
        """The step's transition: updated at once when ``done`` (no bootstrap), else kept."""
        if not self.learning:
            return
        if done:
            self._update(self.enc, action, float(reward))
        else:
            self.pending = (self.enc, action, float(reward))

    def _update(self, enc: np.ndarray, a: int, target: float) -> None:
        self.features.td_update(self.theta, enc, a, target, self.alpha)

    def drop_pending(self) -> None:
        self.pending = None


class CeqAgent(_Learner):
    """A CE-Q learner for one UAV (index ``i`` in team order) with its own ``theta``.

    ``theta`` has shape (n_features, 6**m): column A is the block of joint action A.
    """

    kind = "ceq"

    def __init__(
        self,
        i: int,
        game: CoverageGame,
        features: Fsr | Rbf,
        transport: Transport,
        *,
        alpha: float,
        gamma: float,
        objective: str = "uCE",
        solver: str = "auto",
        backup: str = "max",
        shared_seed: int = 0,
        theta: np.ndarray | None = None,
        admissible_only: bool = False,
    ) -> None:
        if backup not in ("max", "ce"):
            raise ValueError(f"backup must be 'max' or 'ce', not {backup!r}")
        super().__init__(
            i, game, features, transport, alpha=alpha, gamma=gamma, theta=theta,
            n_columns=features.n_columns, admissible_only=admissible_only,
        )  # fmt: skip
        self.backup = backup
        self.solver = CeSolver(self.m, objective, solver)
        self.stream = SharedStream(shared_seed, 3 + self.m)
        self.turn = game.rank_order.index(i)  # 0 = highest rank
        self.higher = game.rank_order[: self.turn]
        self.mask: np.ndarray | None = None
        self.state: list[tuple[int, int, int]] = []
        self.qs: list[np.ndarray] = []
        self.joint = -1
        self.announced: dict[int, int] = {}
        self.last: CeResult | None = None
        self.last_path = ""
        self._ce_cache: tuple[int, CeResult] | None = None
        self._qmax: float | None = None

    # -- phase 2 ---------------------------------------------------------------------------
    def share_q(self, step: int) -> None:
        """Phase 2: the joint state from the received cells, its features and Q row, broadcast."""
        self.state = self._joint_state(step)
        self.enc = self.features.encode(self.state)
        self.q = self.features.q_all(self.theta, self.enc)
        self._qmax = None
        self.mask = self.game.admissible(self.state) if self.admissible_only else None
        self.t.broadcast(Message("q", self.name, step, {"q": self.q}))

    def _q_max(self) -> float:
        """max_A Q_i(S_k, A), once per step (the max backup and the closed form both need it)."""
        v = self._qmax
        if v is None:
            # The ufunc itself: ndarray.max goes through a Python wrapper (same value).
            v = self._qmax = float(_MAX(self.q))
        return v

    # -- phase 3 ---------------------------------------------------------------------------
    def _stage(self, step: int) -> CeResult:
        c = self._ce_cache
        if c is not None and c[0] == step:
            return c[1]
        if self.mask is None:
            res = self.solver.solve_rows(self.qs, self._q_max())
        else:
            res = self.solver.solve_rows([masked(q, self.mask) for q in self.qs])
        self._ce_cache = (step, res)
        return res

    def _backup_value(self, step: int) -> float:
        return self._q_max() if self.backup == "max" else self._stage(step).values[self.i]

    def decide(self, step: int, epsilon: float, act: bool = True) -> int:
        """Phase 3: learn from the pending transition, then choose and announce the own action."""
        qs = []
        receive = self.t.receive
        for j, n in enumerate(self.names):
            qs.append(self.q if j == self.i else receive("q", n, step).payload["q"])
        self.qs = qs
        draws = self.stream.next()
        # _apply_pending inlined (no closure per step): the same update, the same order.
        p = self.pending
        if p is not None:
            self.pending = None
            if self.learning:
                enc, a, r = p
                target = r + self.gamma * self._backup_value(step)
                self.features.td_update(self.theta, enc, a, target, self.alpha)
        self.announced = {}
        if not act:
            return -1
        m = self.m
        if draws[0] < epsilon:
            joint = min(int(draws[1] * len(self.q)), len(self.q) - 1)
            self.action = int(own_action_of(joint, self.i, m))
            self.last_path = "explore"
        else:
            res = self._stage(step)
            self.last = res
            self.last_path = res.path
            if res.pure is None:
                joint = sample_joint(res.sigma, draws[2])
                self.action = int(own_action_of(joint, self.i, m))
            elif len(res.pure) == 1:
                self.action = int(own_action_of(int(res.pure[0]), self.i, m))
            else:
                blocked: set[tuple[int, int, int]] = set()
                for j in self.higher:
                    msg = self.t.receive("action", self.names[j], step)
                    aj = int(msg.payload["action"])
                    self.announced[j] = aj
                    blocked.add(self.game.target(self.state[j], aj))
                targets = [self.game.target(self.state[self.i], a) for a in range(N_ACTIONS)]
                self.action, _ = social_choice(
                    res.pure,
                    self.i,
                    m,
                    self.announced,
                    blocked,
                    targets,
                    self.cell,
                    draws[3 + self.turn],
                )
        self.t.broadcast(
            Message("action", self.name, step, {"action": self.action, "rank": self.turn + 1})
        )
        return self.action

    # -- phase 4 ---------------------------------------------------------------------------
    def agreed_joint(self, step: int) -> int:
        """The joint action A_k of ``step``.

        The own action and every other agent's announcement (those not yet received are received
        now and kept in ``announced``).
        """
        ann = self.announced
        joint = 0
        # The joint index of game.joint_index, accumulated while receiving.
        for j, n in enumerate(self.names):
            if j == self.i:
                a = self.action
            else:
                got = ann.get(j)
                if got is None:
                    got = ann[j] = int(self.t.receive("action", n, step).payload["action"])
                a = got
            joint = joint * N_ACTIONS + a
        return joint

    def observe(self, step: int, reward: float, done: bool) -> None:
        """Phase 4: the joint action from the announcements; keep or apply the update."""
        self.joint = self.agreed_joint(step)
        self._keep(self.joint, reward, done)


class BaselineAgent(_Learner):
    """The paper's baseline.

    An independent Q-learner over its own six actions (FSR of the joint state), maximising its
    own reward (own coverage minus a penalty per overlapping cell), exploring with its own
    random stream; it exchanges states only.
    """

    kind = "baseline"

    def __init__(
        self,
        i: int,
        game: CoverageGame,
        features: Fsr | Rbf,
        transport: Transport,
        *,
        alpha: float,
        gamma: float,
        seed: int = 0,
        theta: np.ndarray | None = None,
        admissible_only: bool = False,
    ) -> None:
        super().__init__(
            i, game, features, transport, alpha=alpha, gamma=gamma, theta=theta,
            n_columns=N_ACTIONS, admissible_only=admissible_only,
        )  # fmt: skip
        self.own_ok: np.ndarray | None = None
        self.rng = np.random.default_rng(seed)
        self.last_path = "independent"

    def share_q(self, step: int) -> None:
        """Phase 2: the joint state's features and the own Q row (not shared: it learns alone)."""
        self.enc = self.features.encode(np.array(self._joint_state(step), dtype=np.int64))
        self.q = self.features.q_all(self.theta, self.enc)
        if self.admissible_only:
            # Its own moves that stay inside the space (it knows nothing of the others' plans).
            c = self.cell
            self.own_ok = np.array([self.game.target(c, a) != c for a in range(N_ACTIONS)])
            self.qv = np.where(self.own_ok, self.q, -np.inf)
        else:
            self.qv = self.q

    def decide(self, step: int, epsilon: float, act: bool = True) -> int:
        """Phase 3: learn from the pending transition, then choose the own action."""
        self._apply_pending(lambda: float(self.qv.max()))
        if not act:
            return -1
        if self.rng.random() < epsilon:
            self.action = int(self.rng.integers(N_ACTIONS))
        else:
            best = np.flatnonzero(self.qv >= self.qv.max() - 1e-12)
            self.action = int(best[self.rng.integers(len(best))]) if len(best) > 1 else int(best[0])
        return self.action

    def observe(self, step: int, reward: float, done: bool) -> None:
        """Phase 4: keep the step's transition, or apply it at once when ``done``."""
        self._keep(self.action, reward, done)


class Team:
    """The m agents of a scenario in one process, stepped phase by phase.

    The m agents of a scenario in one process, connected by an :class:`InProcessHub`,
    stepped phase by phase. The game itself (moves, rewards) stays outside the agents.

    ``approx``: ``fsr``, ``rbf`` or ``baseline`` (default: the scenario's). ``thetas``: one
    array per agent (team order) to start from (a checkpoint). ``share_lp``: agents share
    the solutions of identical LP stage games (one LP per step instead of m; the results are
    bit-identical). ``admissible_only``: only joint actions that execute as intended (every
    UAV stays inside and no two meet) are candidates (off: the paper's rule).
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
        serialise: bool = False,
        admissible_only: bool = False,
        share_lp: bool = True,
    ) -> None:
        s = game.scenario
        lr = s.learner
        self.game = game
        self.approx = approx or lr.approx
        self.seed = s.seed if seed is None else int(seed)
        self.hub = InProcessHub(game.names, serialise=serialise)
        self.features = make_features(self.approx, game.shape, game.m, lr.rbf_centres, lr.rbf_width)
        shared_seed = seed_of(self.seed, Stream.CE_SHARED)
        self.agents: list[CeqAgent | BaselineAgent] = []
        for i, name in enumerate(game.names):
            th = None if thetas is None else thetas[i]
            if self.approx == "baseline":
                own = seed_of(self.seed, Stream.BASELINE, i)
                self.agents.append(
                    BaselineAgent(
                        i, game, self.features, self.hub.endpoint(name),
                        alpha=lr.alpha, gamma=lr.gamma, seed=own, theta=th,
                        admissible_only=admissible_only,
                    )
                )  # fmt: skip
            else:
                self.agents.append(
                    CeqAgent(
                        i, game, self.features, self.hub.endpoint(name),
                        alpha=lr.alpha, gamma=lr.gamma,
                        objective=objective or lr.ce,
                        solver=solver or lr.ce_solver,
                        backup=backup or lr.backup,
                        shared_seed=shared_seed, theta=th,
                        admissible_only=admissible_only,
                    )
                )  # fmt: skip
        self.order = game.rank_order
        self.step = 0
        if share_lp:
            # Agents in this one process solve identical LPs: the first answers for all.
            memo: dict = {}
            for a in self.agents:
                if isinstance(a, CeqAgent):
                    a.solver.memo = memo

    @property
    def thetas(self) -> list[np.ndarray]:
        """Each agent's parameters, in team order."""
        return [a.theta for a in self.agents]

    def set_learning(self, on: bool) -> None:
        """Learning on or off (off: greedy evaluation, nothing updated)."""
        for a in self.agents:
            a.learning = on
            a.drop_pending()

    def act(self, state: np.ndarray, epsilon: float) -> np.ndarray:
        """Phases 1 to 3 for joint state ``state`` (m, 3): the agreed joint action (m,)."""
        k = self.step
        agents = self.agents
        for a in agents:
            a.share_state(k, state[a.i])
        for a in agents:
            a.share_q(k)
        for i in self.order:
            agents[i].decide(k, epsilon)
        actions = []
        for a in agents:
            actions.append(a.action)
        return np.array(actions, dtype=np.int64)

    def observe(self, rewards: np.ndarray | float, done: bool) -> None:
        """Phase 4: each agent's reward (a scalar is the shared GR) and whether it ended."""
        k = self.step
        if isinstance(rewards, int | float | np.floating | np.integer):
            r = float(rewards)
            for a in self.agents:
                a.observe(k, r, done)
        else:
            for a in self.agents:
                a.observe(k, float(rewards[a.i]), done)
        self.step += 1

    def finish(self, state: np.ndarray) -> None:
        """An episode cut at the step limit: the last update bootstraps from ``state``."""
        if not any(a.pending is not None for a in self.agents):
            return
        k = self.step
        for a in self.agents:
            a.share_state(k, state[a.i])
        for a in self.agents:
            a.share_q(k)
        for i in self.order:
            self.agents[i].decide(k, 0.0, act=False)
        self.step += 1
