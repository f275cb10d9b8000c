"""The compiled team: whole episodes of the in-process team in numba kernels.

The agent objects of :mod:`learner.agents` and their messages are the specification; this
module repeats, for a team in one process, exactly what they compute, step for step:

- CE-Q (``fsr``, ``rbf``, ``rbf_paper``): the features of the joint state, Q of every joint
  action, the max backup of the pending update, epsilon-greedy on the shared stream (3 + m
  uniforms per decision, the same generator and seed as the agents'), the closed-form CE
  (the argmax set of Q, :data:`learner.ce.TIE_TOL`), the social convention (rank order, the
  candidates kept consistent with the higher ranks' announcements, no move into a cell a
  higher rank is taking, the turn's shared uniform), the game's moves and goal, the TD update.
  With the shared reward and equal starting thetas every agent's theta stays the same, so the
  kernel keeps one theta for the team (each agent's view is that array).
- The baseline: m independent FSR Q-learners with their own reward and random generator
  (numba draws from numpy's own ``Generator`` objects: the same numbers).

The sums are added in the order of the agents' numpy reductions (:mod:`learner.features`), so
the same seed gives the same ``steps_per_episode`` and thetas equal to the last bits (pinned by
``tests/learner/test_compiled.py`` on both shipped scenarios and every approximation).

When the closed form does not apply (the agents' thetas differ, a forced LP solver, only
admissible joint actions) :func:`compiled_team` returns None and the agent objects run.

The kernels are compiled on first use and cached on disk (``cache=True``: numba's cache in
``learner/__pycache__``, or ``NUMBA_CACHE_DIR``). The first call after an install (or after
this file changes) compiles them: measured here about 25 s for the CE-Q kernels and 15 s
for the baseline's on a machine at load 7 (up to 80 s at load 11); later processes load the
cache in about 1 s (:func:`warm_up` does it before timed work, ``compiled_load_s`` in
``testbed bench learner``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

from learner.agents import BaselineAgent, CeqAgent, Team
from learner.ce import TIE_TOL
from learner.features import Fsr, Rbf, RbfPaper
from learner.game import N_ACTIONS, CoverageGame
from scenarios.stop_signals import signals_deferred

log = logging.getLogger(__name__)

KIND_FSR = 0
KIND_RBF = 1
KIND_RBF_PAPER = 2
ENGINES = ("compiled", "agents")
# The baseline's tie tolerance (BaselineAgent.decide).
_BASE_TOL = 1e-12
# The longest sum pairwise_sum repeats bit for bit (numpy's PW_BLOCKSIZE).
PAIRWISE_MAX = 128


# ------------------------------------------------------------------------ the game's tables
@dataclass(frozen=True)
class GameArrays:
    """The discrete game as arrays for the kernels (flat cell index ``(x * ny + y) * nz + z``).

    Attributes:
        coords: (n_cells, 3) int64, the cell of each flat index.
        targets: (n_cells, 6) int64, the flat cell each action leads to alone (stay when it
            leaves the space), as :meth:`CoverageGame.target`.
        bits: (n_cells, W) uint64, the overlap points each cell's FOV covers, as bit words.
        field_bits: (n_cells, W) uint64, the field points each cell's FOV covers.
        f_counts: (n_cells,) int64, f of a UAV in each cell.
        rank_order: (m,) int64, team indices from the highest rank.
        pow6: (m,) int64, ``6 ** (m - 1 - i)``: UAV i's digit of a joint index.
        fb: the coverage bound; reward: GR; n_points: field points.
    """

    coords: np.ndarray
    targets: np.ndarray
    bits: np.ndarray
    field_bits: np.ndarray
    f_counts: np.ndarray
    rank_order: np.ndarray
    pow6: np.ndarray
    fb: int
    reward: float
    n_points: int

    def tables(self) -> GameTables:
        """The tables every episode kernel reads, as one argument.

        numba has no keyword structs: one tuple keeps the kernels' signatures to their own
        parameters.
        """
        return (
            self.coords, self.targets, self.bits, self.f_counts, self.rank_order, self.pow6,
            self.fb, self.reward, max(self.n_points, 1),
        )  # fmt: skip


#: :meth:`GameArrays.tables`: (coords, targets, bits, f_counts, rank_order, pow6, fb, reward,
#: n_points), n_points at least 1 (the baseline's own reward divides by it).
GameTables = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float, int
]


def _words(masks: list[int], n_bits: int) -> np.ndarray:
    w = max(1, (n_bits + 63) // 64)
    out = np.zeros((len(masks), w), dtype=np.uint64)
    for k, b in enumerate(masks):
        for j in range(w):
            out[k, j] = (b >> (64 * j)) & 0xFFFF_FFFF_FFFF_FFFF
    return out


def game_arrays(game: CoverageGame) -> GameArrays:
    """The tables of ``game`` for the kernels."""
    targets = np.array(
        [[game.flat(game.target(c, a)) for a in range(N_ACTIONS)] for c in game.cells],
        dtype=np.int64,
    )
    n_over = game.n_points if game.overlap_on == "field" else len(game.cell_points_m)
    return GameArrays(
        coords=np.ascontiguousarray(game.cells, dtype=np.int64),
        targets=targets,
        bits=_words(game.overlap_bits, n_over),
        field_bits=_words(game.field_bits, game.n_points),
        f_counts=np.asarray(game.f_counts, dtype=np.int64),
        rank_order=np.array(game.rank_order, dtype=np.int64),
        pow6=np.array([N_ACTIONS ** (game.m - 1 - i) for i in range(game.m)], dtype=np.int64),
        fb=int(game.fb),
        reward=float(game.reward),
        n_points=int(game.n_points),
    )


# ------------------------------------------------------------------------------ kernels
@njit(cache=True)
def pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:  # pragma: no cover - compiled
    """numpy's pairwise sum of ``a[lo:lo + n]``, ``n <= 128``: what a 1-D ``np.add.reduce`` runs.

    One running sum below 8 terms, else 8 interleaved partial sums combined pairwise, then
    the remainder (numpy's ``pairwise_sum`` below its block size of 128).
    """
    if n < 8:
        s = 0.0
        for i in range(n):
            s += a[lo + i]
        return s
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _fsr_rows(
    state: np.ndarray,
    coords: np.ndarray,
    off: np.ndarray,
    idx: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """The active FSR rows (3 m,) of the joint state (flat cells (m,))."""
    for j in range(state.shape[0]):
        c = state[j]
        for d in range(3):
            idx[3 * j + d] = off[j, d] + coords[c, d]


@njit(cache=True)
def _bells(
    state: np.ndarray,
    table: np.ndarray,
    phi: np.ndarray,
) -> None:  # pragma: no cover - compiled
    ell = table.shape[1]
    for j in range(state.shape[0]):
        for k in range(ell):
            phi[j * ell + k] = table[state[j], k]


@njit(cache=True)
def _rows_sum(
    theta: np.ndarray,
    idx: np.ndarray,
    q: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """q = sum of theta's rows ``idx``, added one after the other (Fsr.q_all)."""
    r0 = idx[0]
    for a in range(q.shape[0]):
        q[a] = theta[r0, a]
    for r in range(1, idx.shape[0]):
        row = idx[r]
        for a in range(q.shape[0]):
            q[a] += theta[row, a]


@njit(cache=True)
def _own_q(
    theta: np.ndarray,
    phi: np.ndarray,
    m: int,
    own: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """RbfPaper.own_q: own[j, a] = phi_j . theta_j[:, a], the bells added in order."""
    ell = phi.shape[0] // m
    for j in range(m):
        base = j * ell
        p = phi[base]
        for a in range(N_ACTIONS):
            own[j, a] = p * theta[base, a]
        for k in range(1, ell):
            p = phi[base + k]
            for a in range(N_ACTIONS):
                own[j, a] += p * theta[base + k, a]


@njit(cache=True)
def _q_all(
    kind: int,
    theta: np.ndarray,
    state: np.ndarray,
    g_coords: np.ndarray,
    off: np.ndarray,
    table: np.ndarray,
    idx: np.ndarray,
    phi: np.ndarray,
    own: np.ndarray,
    pow6: np.ndarray,
    q: np.ndarray,
) -> None:  # pragma: no cover
    """Q(S, .) of the joint state for every joint action into ``q``; fills ``idx``/``phi``."""
    m = state.shape[0]
    if kind == KIND_FSR:
        _fsr_rows(state, g_coords, off, idx)
        _rows_sum(theta, idx, q)
        return
    _bells(state, table, phi)
    if kind == KIND_RBF:
        p = phi[0]
        for a in range(q.shape[0]):
            q[a] = p * theta[0, a]
        for r in range(1, phi.shape[0]):
            p = phi[r]
            for a in range(q.shape[0]):
                q[a] += p * theta[r, a]
        return
    _own_q(theta, phi, m, own)
    for a in range(q.shape[0]):
        v = own[0, (a // pow6[0]) % N_ACTIONS]
        for j in range(1, m):
            v = v + own[j, (a // pow6[j]) % N_ACTIONS]
        q[a] = v


@njit(cache=True)
def _td(
    kind: int,
    theta: np.ndarray,
    idx: np.ndarray,
    phi: np.ndarray,
    own: np.ndarray,
    pow6: np.ndarray,
    a: int,
    target: float,
    alpha: float,
    tmp: np.ndarray,
) -> None:  # pragma: no cover
    """One TD step toward ``target`` for joint action ``a`` at the encoded state."""
    if kind == KIND_FSR:
        n = idx.shape[0]
        for r in range(n):
            tmp[r] = theta[idx[r], a]
        d = alpha * (target - pairwise_sum(tmp, 0, n))
        for r in range(n):
            theta[idx[r], a] = tmp[r] + d
        return
    if kind == KIND_RBF:
        n = phi.shape[0]
        for r in range(n):
            tmp[r] = phi[r] * theta[r, a]
        d = alpha * (target - pairwise_sum(tmp, 0, n))
        for r in range(n):
            theta[r, a] += d * phi[r]
        return
    m = pow6.shape[0]
    ell = phi.shape[0] // m
    _own_q(theta, phi, m, own)
    v = own[0, (a // pow6[0]) % N_ACTIONS]
    for j in range(1, m):
        v = v + own[j, (a // pow6[j]) % N_ACTIONS]
    d = alpha * (target - v)
    for j in range(m):
        aj = (a // pow6[j]) % N_ACTIONS
        for k in range(ell):
            theta[j * ell + k, aj] += d * phi[j * ell + k]


@njit(cache=True)
def step_cells(
    state: np.ndarray,
    actions: np.ndarray,
    targets: np.ndarray,
    rank_order: np.ndarray,
    nxt: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """CoverageGame.step_cells on flat cells: rank order, no shared cells, no swaps."""
    m = state.shape[0]
    for i in range(m):
        nxt[i] = state[i]
    for t in range(m):
        i = rank_order[t]
        c = targets[state[i], actions[i]]
        if c == nxt[i]:
            continue
        free = True
        for j in range(m):
            if nxt[j] == c:
                free = False
                break
        if free:
            nxt[i] = c


@njit(cache=True)
def success(
    state: np.ndarray,
    bits: np.ndarray,
    f_counts: np.ndarray,
    fb: int,
    seen: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """CoverageGame.success_flat: the field covered (sum f >= fb) without overlap."""
    for w in range(seen.shape[0]):
        seen[w] = 0
    total = 0
    for j in range(state.shape[0]):
        k = state[j]
        for w in range(seen.shape[0]):
            if seen[w] & bits[k, w]:
                return False
            seen[w] |= bits[k, w]
        total += f_counts[k]
    return total >= fb


@njit(cache=True)
def _popcount(x: np.uint64) -> int:  # pragma: no cover - compiled
    n = 0
    while x:
        x &= x - np.uint64(1)
        n += 1
    return n


@njit(cache=True)
def _social(
    q: np.ndarray,
    best: float,
    state: np.ndarray,
    acts: np.ndarray,
    u: np.ndarray,
    rank_order: np.ndarray,
    pow6: np.ndarray,
    targets: np.ndarray,
    buf: np.ndarray,
) -> None:  # pragma: no cover
    """The closed-form CE's pure set and the social convention: the own actions ``acts``."""
    n = q.shape[0]
    m = state.shape[0]
    thr = best - TIE_TOL * (1.0 + abs(best))
    pure = buf[0]
    cand = buf[1]
    keep = buf[2]
    npure = 0
    for a in range(n):
        if q[a] >= thr:
            pure[npure] = a
            npure += 1
    if npure == 1:
        for i in range(m):
            acts[i] = (pure[0] // pow6[i]) % N_ACTIONS
        return
    present = np.zeros(N_ACTIONS, dtype=np.bool_)
    choice = np.empty(N_ACTIONS, dtype=np.int64)
    for t in range(m):
        i = rank_order[t]
        ncand = npure
        for c in range(npure):
            cand[c] = pure[c]
        for tt in range(t):
            j = rank_order[tt]
            k = 0
            for c in range(ncand):
                if (cand[c] // pow6[j]) % N_ACTIONS == acts[j]:
                    keep[k] = cand[c]
                    k += 1
            if k > 0:
                for c in range(k):
                    cand[c] = keep[c]
                ncand = k
        present[:] = False
        for c in range(ncand):
            present[(cand[c] // pow6[i]) % N_ACTIONS] = True
        na = 0
        for a in range(N_ACTIONS):
            if present[a]:
                choice[na] = a
                na += 1
        if t > 0:
            nfree = 0
            own = state[i]
            for x in range(na):
                a = choice[x]
                tgt = targets[own, a]
                ok = tgt == own
                if not ok:
                    ok = True
                    for tt in range(t):
                        j = rank_order[tt]
                        if targets[state[j], acts[j]] == tgt:
                            ok = False
                            break
                if ok:
                    keep[nfree] = a
                    nfree += 1
            if nfree > 0:
                for x in range(nfree):
                    choice[x] = keep[x]
                na = nfree
        pick = int(u[3 + t] * na)
        if pick > na - 1:
            pick = na - 1
        acts[i] = choice[pick]


@njit(cache=True)
def ceq_episode(
    kind: int,
    theta: np.ndarray,
    start: np.ndarray,
    epsilon: float,
    max_steps: int,
    learning: bool,
    alpha: float,
    gamma: float,
    rng: np.random.Generator,
    game: GameTables,
    off: np.ndarray,
    table: np.ndarray,
    counts: np.ndarray,
) -> tuple[int, bool, np.ndarray]:  # fmt: skip  # pragma: no cover - compiled
    """One CE-Q episode from ``start``; the team's one ``theta`` is updated in place.

    Args:
        kind: KIND_FSR, KIND_RBF or KIND_RBF_PAPER.
        theta: (n_features, n_columns) the parameters every agent holds.
        start: (m,) flat start cells.
        epsilon: exploration probability.
        max_steps: the step limit.
        learning: update theta (off: greedy evaluation).
        alpha: the TD step size.
        gamma: the discount.
        rng: the shared stream's generator (3 + m uniforms per decision).
        game: the game's tables (:meth:`GameArrays.tables`).
        off: (m, 3) FSR offsets.
        table: (n_cells, l) the bells of each cell.
        counts: (2,) int64, += closed-form decisions (one per agent) and explorations.

    Returns:
        (steps taken, goal reached, final flat cells (m,)).
    """
    coords, targets, bits, f_counts, rank_order, pow6, fb, reward, _ = game
    m = start.shape[0]
    n = theta.shape[1] if kind != KIND_RBF_PAPER else N_ACTIONS**m
    nf_active = 3 * m if kind == KIND_FSR else 0
    ell = table.shape[1]
    state = start.copy()
    nxt = np.empty(m, dtype=np.int64)
    acts = np.empty(m, dtype=np.int64)
    q = np.empty(n)
    idx = np.empty(max(nf_active, 1), dtype=np.int64)
    phi = np.empty(m * ell)
    own = np.empty((m, N_ACTIONS))
    p_idx = np.empty_like(idx)
    p_phi = np.empty_like(phi)
    tmp = np.empty(max(nf_active, m * ell))
    u = np.empty(3 + m)
    seen = np.empty(bits.shape[1], dtype=np.uint64)
    buf = np.empty((3, n), dtype=np.int64)
    pending = False
    p_a = 0
    p_r = 0.0
    for k in range(max_steps):
        _q_all(kind, theta, state, coords, off, table, idx, phi, own, pow6, q)
        best = q[0]
        for a in range(1, n):
            if q[a] > best:
                best = q[a]
        for t in range(3 + m):
            u[t] = rng.random()
        if pending:
            pending = False
            if learning:
                _td(kind, theta, p_idx, p_phi, own, pow6, p_a, p_r + gamma * best, alpha, tmp)
        if u[0] < epsilon:
            joint = int(u[1] * n)
            if joint > n - 1:
                joint = n - 1
            for i in range(m):
                acts[i] = (joint // pow6[i]) % N_ACTIONS
            counts[1] += 1
        else:
            _social(q, best, state, acts, u, rank_order, pow6, targets, buf)
            counts[0] += m
        joint = 0
        for i in range(m):
            joint = joint * N_ACTIONS + acts[i]
        step_cells(state, acts, targets, rank_order, nxt)
        done = success(nxt, bits, f_counts, fb, seen)
        r = reward if done else 0.0
        if learning:
            if done:
                _td(kind, theta, idx, phi, own, pow6, joint, r, alpha, tmp)
            else:
                pending = True
                p_a = joint
                p_r = r
                p_idx[:] = idx
                p_phi[:] = phi
        for i in range(m):
            state[i] = nxt[i]
        if done:
            return k + 1, True, state
    if pending and learning:
        # Team.finish: the last update bootstraps from the state reached (the agents'
        # decide(act=False) still draws the step's uniforms).
        _q_all(kind, theta, state, coords, off, table, idx, phi, own, pow6, q)
        best = q[0]
        for a in range(1, n):
            if q[a] > best:
                best = q[a]
        for t in range(3 + m):
            u[t] = rng.random()
        _td(kind, theta, p_idx, p_phi, own, pow6, p_a, p_r + gamma * best, alpha, tmp)
    return max_steps, False, state


@njit(cache=True)
def baseline_episode(
    thetas: np.ndarray,
    start: np.ndarray,
    epsilon: float,
    max_steps: int,
    learning: bool,
    alpha: float,
    gamma: float,
    rngs: tuple[np.random.Generator, ...],
    game: GameTables,
    penalty: float,
    off: np.ndarray,
) -> tuple[int, bool, np.ndarray]:  # fmt: skip  # pragma: no cover - compiled
    """One episode of m independent FSR Q-learners, as :class:`~learner.agents.BaselineAgent`.

    Args:
        thetas: (m, n_features, 6) each UAV's parameters, updated in place.
        start: (m,) flat start cells.
        epsilon: exploration probability.
        max_steps: the step limit.
        learning: update the thetas (off: greedy evaluation).
        alpha: the TD step size.
        gamma: the discount.
        rngs: one generator per UAV (its exploration and tie breaks).
        game: the game's tables (:meth:`GameArrays.tables`).
        penalty: the baseline's penalty per overlapping point.
        off: (m, 3) FSR offsets.

    Returns:
        (steps taken, goal reached, final flat cells (m,)).
    """
    coords, targets, bits, f_counts, rank_order, _, fb, reward, n_points = game
    m = start.shape[0]
    state = start.copy()
    nxt = np.empty(m, dtype=np.int64)
    acts = np.empty(m, dtype=np.int64)
    idx = np.empty(3 * m, dtype=np.int64)
    p_idx = np.empty(3 * m, dtype=np.int64)
    q = np.empty((m, N_ACTIONS))
    tmp = np.empty(3 * m)
    seen = np.empty(bits.shape[1], dtype=np.uint64)
    others = np.empty(bits.shape[1], dtype=np.uint64)
    rew = np.empty(m)
    p_a = np.empty(m, dtype=np.int64)
    p_r = np.empty(m)
    best_a = np.empty(N_ACTIONS, dtype=np.int64)
    pending = False
    for k in range(max_steps):
        _fsr_rows(state, coords, off, idx)
        for i in range(m):
            _rows_sum(thetas[i], idx, q[i])
        for t in range(m):
            i = rank_order[t]
            qmax = q[i, 0]
            for a in range(1, N_ACTIONS):
                if q[i, a] > qmax:
                    qmax = q[i, a]
            if pending and learning:
                _fsr_td(thetas[i], p_idx, p_a[i], p_r[i] + gamma * qmax, alpha, tmp)
            if rngs[i].random() < epsilon:
                acts[i] = rngs[i].integers(0, N_ACTIONS)
            else:
                nb = 0
                for a in range(N_ACTIONS):
                    if q[i, a] >= qmax - _BASE_TOL:
                        best_a[nb] = a
                        nb += 1
                acts[i] = best_a[rngs[i].integers(0, nb)] if nb > 1 else best_a[0]
        pending = False
        step_cells(state, acts, targets, rank_order, nxt)
        done = success(nxt, bits, f_counts, fb, seen)
        # The baseline's own rewards: own coverage minus a penalty per overlapping point.
        for i in range(m):
            for w in range(others.shape[0]):
                others[w] = 0
            for j in range(m):
                if j != i:
                    for w in range(others.shape[0]):
                        others[w] |= bits[nxt[j], w]
            o = 0
            for w in range(others.shape[0]):
                o += _popcount(bits[nxt[i], w] & others[w])
            rew[i] = reward * f_counts[nxt[i]] / n_points - penalty * o
        if learning:
            if done:
                for i in range(m):
                    _fsr_td(thetas[i], idx, acts[i], rew[i], alpha, tmp)
            else:
                pending = True
                p_idx[:] = idx
                for i in range(m):
                    p_a[i] = acts[i]
                    p_r[i] = rew[i]
        for i in range(m):
            state[i] = nxt[i]
        if done:
            return k + 1, True, state
    if pending and learning:
        _fsr_rows(state, coords, off, idx)
        for i in range(m):
            _rows_sum(thetas[i], idx, q[i])
            qmax = q[i, 0]
            for a in range(1, N_ACTIONS):
                if q[i, a] > qmax:
                    qmax = q[i, a]
            _fsr_td(thetas[i], p_idx, p_a[i], p_r[i] + gamma * qmax, alpha, tmp)
    return max_steps, False, state


@njit(cache=True)
def _fsr_td(
    theta: np.ndarray,
    idx: np.ndarray,
    a: int,
    target: float,
    alpha: float,
    tmp: np.ndarray,
) -> None:  # pragma: no cover - compiled
    n = idx.shape[0]
    for r in range(n):
        tmp[r] = theta[idx[r], a]
    d = alpha * (target - pairwise_sum(tmp, 0, n))
    for r in range(n):
        theta[idx[r], a] = tmp[r] + d


@njit(cache=True)
def ceq_episodes(
    kind: int,
    theta: np.ndarray,
    starts: np.ndarray,
    epsilons: np.ndarray,
    max_steps: int,
    learning: bool,
    alpha: float,
    gamma: float,
    rng: np.random.Generator,
    game: GameTables,
    off: np.ndarray,
    table: np.ndarray,
    counts: np.ndarray,
    steps: np.ndarray,
    reached: np.ndarray,
) -> None:  # fmt: skip  # pragma: no cover - compiled
    """:func:`ceq_episode` from each of ``starts`` (E, m) with ``epsilons`` (E,) in turn.

    Args:
        kind: as :func:`ceq_episode`.
        theta: as :func:`ceq_episode`.
        starts: (E, m) flat start cells, one row per episode.
        epsilons: (E,) each episode's exploration probability.
        max_steps: as :func:`ceq_episode`.
        learning: as :func:`ceq_episode`.
        alpha: as :func:`ceq_episode`.
        gamma: as :func:`ceq_episode`.
        rng: as :func:`ceq_episode`.
        game: as :func:`ceq_episode`.
        off: as :func:`ceq_episode`.
        table: as :func:`ceq_episode`.
        counts: as :func:`ceq_episode`.
        steps: (E,) int64 out: the steps of each episode.
        reached: (E,) bool out: whether it reached the goal.
    """
    for e in range(starts.shape[0]):
        n, ok, _ = ceq_episode(
            kind, theta, starts[e], epsilons[e], max_steps, learning, alpha, gamma, rng, game,
            off, table, counts,
        )  # fmt: skip
        steps[e] = n
        reached[e] = ok


@njit(cache=True)
def baseline_episodes(
    thetas: np.ndarray,
    starts: np.ndarray,
    epsilons: np.ndarray,
    max_steps: int,
    learning: bool,
    alpha: float,
    gamma: float,
    rngs: tuple[np.random.Generator, ...],
    game: GameTables,
    penalty: float,
    off: np.ndarray,
    steps: np.ndarray,
    reached: np.ndarray,
) -> None:  # fmt: skip  # pragma: no cover - compiled
    """:func:`baseline_episode` from each of ``starts`` (E, m) with ``epsilons`` (E,) in turn.

    Args:
        thetas: as :func:`baseline_episode`.
        starts: (E, m) flat start cells, one row per episode.
        epsilons: (E,) each episode's exploration probability.
        max_steps: as :func:`baseline_episode`.
        learning: as :func:`baseline_episode`.
        alpha: as :func:`baseline_episode`.
        gamma: as :func:`baseline_episode`.
        rngs: as :func:`baseline_episode`.
        game: as :func:`baseline_episode`.
        penalty: as :func:`baseline_episode`.
        off: as :func:`baseline_episode`.
        steps: (E,) int64 out: the steps of each episode.
        reached: (E,) bool out: whether it reached the goal.
    """
    for e in range(starts.shape[0]):
        n, ok, _ = baseline_episode(
            thetas, starts[e], epsilons[e], max_steps, learning, alpha, gamma, rngs, game,
            penalty, off,
        )  # fmt: skip
        steps[e] = n
        reached[e] = ok


# ----------------------------------------------------------------------------- the team
@dataclass(frozen=True)
class AgentTheta:
    """One agent's name and parameters (what checkpoints and summaries read of an agent)."""

    i: int
    name: str
    theta: np.ndarray


@dataclass(frozen=True)
class KernelSetup:
    """What the kernels read besides the team's parameters and streams.

    Attributes:
        arrays: the game's tables.
        kind: KIND_FSR, KIND_RBF or KIND_RBF_PAPER (the baseline: FSR).
        off: (m, 3) int64 FSR offsets of each UAV's x, y and z one-hots.
        table: (n_cells, l) the bells of each cell (RBFs; (1, 1) zeros otherwise).
        alpha: the TD step size.
        gamma: the discount.
        penalty: the baseline's penalty per overlapping point.
    """

    arrays: GameArrays
    kind: int
    off: np.ndarray
    table: np.ndarray
    alpha: float
    gamma: float
    penalty: float


@dataclass(frozen=True)
class CeqState:
    """A CE-Q team's state: the one theta every agent holds and the shared stream.

    Attributes:
        theta: (n_features, n_columns) updated in place by the kernels.
        rng: the shared stream's generator (the correlation device), advanced by them.
    """

    theta: np.ndarray
    rng: np.random.Generator


@dataclass(frozen=True)
class BaselineState:
    """The baseline's state: each UAV's theta and its own generator.

    Attributes:
        thetas: (m, n_features, 6) updated in place by the kernels.
        rngs: one generator per UAV, advanced by them.
    """

    thetas: np.ndarray
    rngs: tuple[np.random.Generator, ...]


class CompiledTeam:
    """A team of one process whose episodes run in the kernels.

    Built from an agent :class:`~learner.agents.Team` by :func:`compiled_team` (its thetas,
    its streams' generators and settings): the same episodes as the agents would run.
    :func:`learner.train.train` hands it batches of episodes (:meth:`run_episodes`).

    Args:
        game: the game.
        approx: ``fsr``, ``rbf``, ``rbf_paper`` or ``baseline``.
        seed: the team's seed (for checkpoints).
        setup: the kernels' tables and settings.
        state: the parameters and generators the kernels advance.

    Attributes:
        game: the game.
        approx: the approximation.
        seed: the team's seed.
        agents: one :class:`AgentTheta` per UAV (team order); for CE-Q all views of one array.
        learning: whether episodes update theta.
    """

    def __init__(
        self,
        game: CoverageGame,
        approx: str,
        seed: int,
        setup: KernelSetup,
        state: CeqState | BaselineState,
    ) -> None:
        self.game = game
        self.approx = approx
        self.seed = seed
        self.setup = setup
        self.state = state
        self.learning = True
        self._counts = np.zeros(2, dtype=np.int64)  # closed-form decisions, explorations
        #: Learning episodes run so far: the weights have learned from exactly these (a stop
        #: signal waits for the batch in flight, see :meth:`run_episodes`).
        self.episodes_ended = 0
        if isinstance(state, BaselineState):
            views = [state.thetas[i] for i in range(game.m)]
        else:
            views = [state.theta] * game.m
        self.agents = [AgentTheta(i, n, views[i]) for i, n in enumerate(game.names)]

    @property
    def thetas(self) -> list[np.ndarray]:
        """Each agent's parameters, in team order."""
        return [a.theta for a in self.agents]

    @property
    def ce_paths(self) -> dict[str, int]:
        """Stage games by path, as the agents' solvers count them (``closed`` per agent)."""
        c = int(self._counts[0])
        return {"closed": c} if c else {}

    def set_learning(self, on: bool) -> None:
        """Learning on or off (a pending update never outlives an episode here)."""
        self.learning = bool(on)

    def run_episode(self, start: np.ndarray, epsilon: float, max_steps: int) -> tuple[int, bool]:
        """One episode from ``start`` (m, 3) cells: (steps taken, goal reached)."""
        steps, ok = self.run_episodes(np.asarray(start)[None], np.array([epsilon]), max_steps)
        return int(steps[0]), bool(ok[0])

    def run_episodes(
        self, starts: np.ndarray, epsilons: np.ndarray, max_steps: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Episodes from ``starts`` (E, m, 3) cells with ``epsilons`` (E,), in one kernel call.

        Args:
            starts: (E, m, 3) each episode's start cells.
            epsilons: (E,) each episode's exploration probability.
            max_steps: the step limit of every episode.

        Returns:
            ``(steps, reached)``: (E,) int64 steps taken and (E,) bool goal reached.
        """
        cells = np.asarray(starts, dtype=np.int64).reshape(-1, self.game.m, 3)
        flat = np.ascontiguousarray(self.game.flat_many(cells), dtype=np.int64)
        eps = np.ascontiguousarray(epsilons, dtype=float).reshape(len(flat))
        steps = np.zeros(len(flat), dtype=np.int64)
        reached = np.zeros(len(flat), dtype=np.bool_)
        # One batch is one kernel call that a signal cannot cut: a stop waits for the batch,
        # so the count below always matches the weights it changed.
        with signals_deferred():
            self._run_kernel(self.state, flat, eps, int(max_steps), steps, reached)
            if self.learning:
                self.episodes_ended += len(flat)
        return steps, reached

    def _run_kernel(
        self,
        st: CeqState | BaselineState,
        flat: np.ndarray,
        eps: np.ndarray,
        max_steps: int,
        steps: np.ndarray,
        reached: np.ndarray,
    ) -> None:
        """The episodes' kernel on the team's state; ``steps`` and ``reached`` filled in place."""
        k = self.setup
        if isinstance(st, BaselineState):
            baseline_episodes(
                st.thetas, flat, eps, int(max_steps), self.learning, k.alpha, k.gamma, st.rngs,
                k.arrays.tables(), k.penalty, k.off, steps, reached,
            )  # fmt: skip
        else:
            ceq_episodes(
                k.kind, st.theta, flat, eps, int(max_steps), self.learning, k.alpha, k.gamma,
                st.rng, k.arrays.tables(), k.off, k.table, self._counts, steps, reached,
            )  # fmt: skip


def why_not_compiled(team: Team) -> str | None:
    """Why the compiled team cannot repeat ``team`` (None when it can)."""
    if team.approx not in ("fsr", "rbf", "rbf_paper", "baseline"):
        return f"approximation {team.approx!r}"
    for a in team.agents:
        if a.admissible_only:
            return "admissible_only"
        if a.pending is not None:
            return "a pending update"
        if isinstance(a, CeqAgent) and a.solver.solver != "auto":
            return f"ce_solver {a.solver.solver!r} (an LP every step)"
    active = 3 * team.game.m if isinstance(team.features, Fsr) else team.features.n_features
    if active > PAIRWISE_MAX:
        # numpy sums longer rows by recursive halving, which the kernels do not repeat.
        return f"{active} features summed per update (the kernels handle {PAIRWISE_MAX})"
    if team.approx != "baseline":
        th = team.agents[0].theta
        for a in team.agents[1:]:
            if a.theta.shape != th.shape or not np.array_equal(a.theta, th):
                # Different thetas give different Q_i: the CE needs the LP, not the argmax.
                return "the agents' thetas differ (the closed-form CE does not apply)"
    return None


def compiled_team(team: Team) -> CompiledTeam | None:
    """The compiled team that continues ``team``.

    Args:
        team: an agent team not stepped yet (its thetas, seeds and settings are taken).

    Returns:
        The compiled team, or None when it cannot repeat ``team`` (:func:`why_not_compiled`,
        e.g. the agents' Q's differ so the closed-form CE does not apply).
    """
    reason = why_not_compiled(team)
    if reason is not None:
        log.info("compiled learner not used: %s; the agent objects run", reason)
        return None
    game = team.game
    lr = game.scenario.learner
    feats = team.features
    off = (
        np.ascontiguousarray(feats._off, dtype=np.int64)
        if isinstance(feats, Fsr)
        else np.zeros((game.m, 3), dtype=np.int64)
    )
    setup = KernelSetup(
        arrays=game_arrays(game),
        kind={"fsr": KIND_FSR, "rbf": KIND_RBF, "rbf_paper": KIND_RBF_PAPER}.get(team.approx, 0),
        off=off,
        table=np.array(feats.table, order="C") if isinstance(feats, Rbf) else np.zeros((1, 1)),
        alpha=float(lr.alpha),
        gamma=float(lr.gamma),
        penalty=float(lr.baseline_overlap_penalty),
    )
    state: CeqState | BaselineState
    if team.approx == "baseline":
        base = [a for a in team.agents if isinstance(a, BaselineAgent)]
        state = BaselineState(
            np.stack([np.asarray(a.theta, dtype=float) for a in base]), tuple(a.rng for a in base)
        )
    else:
        first = team.agents[0]
        assert isinstance(first, CeqAgent)
        try:
            rng = first.stream.generator()
        except RuntimeError as exc:
            log.info("compiled learner not used: %s; the agent objects run", exc)
            return None
        state = CeqState(np.array(first.theta, dtype=float, order="C"), rng)
        if isinstance(feats, RbfPaper):
            assert state.theta.shape[1] == N_ACTIONS
    return CompiledTeam(game, team.approx, team.seed, setup, state)


def warm_up(game: CoverageGame, approxes: tuple[str, ...]) -> None:
    """Load (or compile) the kernels for ``game``'s team size and ``approxes``.

    One step of a throw-away team each, so that the first timed episode does not pay for it.
    """
    start = game.cells[: game.m]
    for approx in approxes:
        team = compiled_team(Team(game, approx, 0))
        if team is not None:
            team.run_episode(start, 0.0, 1)


__all__ = [
    "ENGINES",
    "AgentTheta",
    "BaselineState",
    "CeqState",
    "CompiledTeam",
    "GameArrays",
    "KernelSetup",
    "compiled_team",
    "game_arrays",
    "warm_up",
    "why_not_compiled",
]
