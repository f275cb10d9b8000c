"""Correlated equilibria of the stage game: ONE joint distribution sigma over joint actions.

Given every agent's Q_i(S, .) over the 6**m joint actions, a correlated equilibrium (CE) is
sigma >= 0, sum sigma = 1, with, for every agent i and own actions a != a'::

    sum_{A_-i} sigma(a, A_-i) [Q_i(a, A_-i) - Q_i(a', A_-i)] >= 0      (m * 30 rows)

Objectives (Greenwald and Hall 2003): ``uCE`` max sum_A sigma(A) sum_i Q_i(A) (default, the
paper's); ``eCE`` max min_i V_i; ``rCE`` max over i of V_i (m LPs); ``lCE`` the product of the
marginals of each agent's own LP (not a CE in general). V_i = sum_A sigma(A) Q_i(A).

Paths (:func:`solve_ce`):

- ``closed``: when all Q_i coincide (detected, to a relative 1e-12), uCE, eCE and rCE are
  argmax_A Q(A): a point mass on an argmax is a pure equilibrium meeting the LP bound. Exact.
- ``simplex``: max c.sigma (uCE, rCE, lCE) by the compiled dual simplex of
  :mod:`learner.ce_simplex`, started from the objective's argmax; every answer is proved
  optimal on the original data (a CE sigma and a dual bound meeting its value to 1e-9 of
  |Q|), else HiGHS answers. The general-sum path of ``auto``.
- ``highspy``: the LP built as sparse matrices and solved by HiGHS directly (dual simplex,
  presolve off); eCE's general-sum path (its extra variable t), the simplex's fallback.
- ``cvxpy``: the same LP in cvxpy with Parameters, compiled once per (m, objective), solved by
  HiGHS through cvxpy: the reference the tests compare against.
- ``osqp``: a strictly convex variant, max c.sigma - (lam / 2) |sigma|^2 with a small lam,
  solved by OSQP; its solution is unique (no vertex ties), close to an LP optimum.

Ties are broken outside the solver, identically on every agent (:func:`optimal_pure_set`,
:func:`social_choice`): the set of optimal pure joint actions is taken, and UAVs pick in
rank order (the paper's social convention). When no pure optimum exists sigma is truly mixed
and is sampled with a uniform drawn from a stream all agents share (:func:`sample_joint`).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from learner.game import N_ACTIONS

OBJECTIVES = ("uCE", "eCE", "rCE", "lCE")
SOLVERS = ("auto", "closed", "simplex", "highspy", "cvxpy", "osqp")
TIE_TOL = 1e-9


class CeResult:
    """A solved stage game.

    ``sigma`` (n,) the distribution; ``values`` (m,) V_i under sigma; ``path`` the path that
    solved it; ``pure`` the optimal pure joint actions (sorted int64) among which the social
    convention picks, or None when sigma is truly mixed (then sample it); ``objective`` the
    optimum of the objective. The closed form builds ``sigma`` (uniform on ``pure``) and
    ``values`` only when asked.
    """

    __slots__ = ("_n", "_sigma", "_values", "_vfill", "objective", "path", "pure")

    def __init__(
        self,
        sigma: np.ndarray | None,
        values: np.ndarray | None,
        path: str,
        pure: np.ndarray | None,
        objective: float,
        *,
        n: int = 0,
        value_fill: tuple[int, float] | None = None,
    ) -> None:
        self._sigma = sigma
        self._values = values
        self.path = path
        self.pure = pure
        self.objective = objective
        self._n = n
        self._vfill = value_fill

    @property
    def sigma(self) -> np.ndarray:
        """The CE: (n,) probabilities over joint actions (uniform on a pure set)."""
        if self._sigma is None:
            assert self.pure is not None, "a result without sigma is built from its pure set"
            s = np.zeros(self._n)
            s[self.pure] = 1.0 / len(self.pure)
            self._sigma = s
        return self._sigma

    @property
    def values(self) -> np.ndarray:
        """(m,) each agent's expected Q under the CE."""
        if self._values is None:
            assert self._vfill is not None, "a result without values is built with value_fill"
            m, v = self._vfill
            self._values = np.full(m, v)
        return self._values


def coincide(qs: np.ndarray, rel: float = 1e-12) -> bool:
    """True when all agents' Q vectors are equal (to ``rel`` of their scale)."""
    if len(qs) == 1 or (qs == qs[0]).all():
        return True
    scale = 1.0 + float(np.abs(qs[0]).max())
    return bool(np.abs(qs[1:] - qs[0]).max() <= rel * scale)


# --------------------------------------------------------------------------------- LP data
_PERMS: dict[int, list[np.ndarray]] = {}


def _perms(m: int) -> list[np.ndarray]:
    """For each agent i, the joint indices laid out as (own action, rest) in C order."""
    if m not in _PERMS:
        idx = np.arange(N_ACTIONS**m).reshape((N_ACTIONS,) * m)
        _PERMS[m] = [np.moveaxis(idx, i, 0).reshape(N_ACTIONS, -1) for i in range(m)]
    return _PERMS[m]


_PAIRS = [(a, b) for a in range(N_ACTIONS) for b in range(N_ACTIONS) if a != b]


def ce_constraints(qs: np.ndarray) -> np.ndarray:
    """The (m * 30, n) dense matrix G of the CE rows (G sigma >= 0)."""
    m, n = qs.shape
    rows = np.zeros((m * len(_PAIRS), n))
    r = 0
    for i, perm in enumerate(_perms(m)):
        qi = qs[i][perm]  # (6, R): Q_i(a, A_-i)
        for a, b in _PAIRS:
            rows[r, perm[a]] = qi[a] - qi[b]
            r += 1
    return rows


class CscPattern:
    """The fixed sparsity of [G; 1] in column order for m agents.

    Each joint action's column has 5 deviation rows per agent and the row of sum sigma = 1.
    Values are one gather.
    """

    _cache: ClassVar[dict[int, CscPattern]] = {}

    def __init__(self, m: int) -> None:
        n = N_ACTIONS**m
        joint = np.arange(n)
        pair_row = {p: r for r, p in enumerate(_PAIRS)}
        per = m * (N_ACTIONS - 1)
        self.rows = np.empty((n, per + 1), dtype=np.int32)
        self.agent = np.empty((n, per), dtype=np.int64)
        self.alt = np.empty((n, per), dtype=np.int64)
        for i in range(m):
            w = N_ACTIONS ** (m - 1 - i)
            own = (joint // w) % N_ACTIONS
            for k in range(N_ACTIONS - 1):
                b = np.where(k < own, k, k + 1)  # the 5 other actions, increasing
                c = i * (N_ACTIONS - 1) + k
                self.rows[:, c] = [
                    i * len(_PAIRS) + pair_row[(int(a), int(bb))]
                    for a, bb in zip(own, b, strict=True)
                ]
                self.agent[:, c] = i
                self.alt[:, c] = joint + (b - own) * w
        self.rows[:, per] = m * len(_PAIRS)
        self.joint = np.repeat(joint, per).reshape(n, per)
        self.index = self.rows.ravel()
        self.start = np.arange(0, n * (per + 1) + 1, per + 1, dtype=np.int32)
        self.n_rows = m * len(_PAIRS) + 1
        self.per = per
        self.rows_ce = np.ascontiguousarray(self.rows[:, :per])  # without the sum row

    @classmethod
    def get(cls, m: int) -> CscPattern:
        """The pattern for ``m`` agents (built once, then cached)."""
        p = cls._cache.get(m)
        if p is None:
            p = cls._cache[m] = CscPattern(m)
        return p

    def values(self, qs: np.ndarray) -> np.ndarray:
        """The nonzero values of [G; 1] for ``qs`` (m, n), in the pattern's column order."""
        dev = qs[self.agent, self.joint] - qs[self.agent, self.alt]
        out = np.empty((len(dev), self.per + 1))
        out[:, : self.per] = dev
        out[:, self.per] = 1.0
        return out.ravel()


def _objective_vectors(qs: np.ndarray, objective: str) -> list[np.ndarray]:
    if objective == "uCE":
        return [qs.sum(axis=0)]
    return [q for q in qs]


def pure_equilibria(qs: np.ndarray, tol: float = TIE_TOL) -> np.ndarray:
    """(n,) bool: the pure joint actions that are equilibria (no agent gains by deviating)."""
    m, n = qs.shape
    ok = np.ones(n, dtype=bool)
    shape = (N_ACTIONS,) * m
    for i in range(m):
        q = qs[i].reshape(shape)
        best = q.max(axis=i, keepdims=True)
        ok &= (q >= best - tol * (1.0 + np.abs(best))).ravel()
    return ok


def pure_objective(qs: np.ndarray, objective: str) -> np.ndarray:
    """The objective's value of every point mass (n,)."""
    if objective == "uCE":
        return qs.sum(axis=0)
    if objective == "eCE":
        return qs.min(axis=0)
    return qs.max(axis=0)  # rCE (and lCE's pure comparison)


def optimal_pure_set(
    qs: np.ndarray, objective: str, optimum: float, tol: float = TIE_TOL
) -> np.ndarray | None:
    """The pure equilibria reaching the objective's optimum (sorted), or None if none does."""
    val = pure_objective(qs, objective)
    ok = pure_equilibria(qs, tol) & (val >= optimum - tol * (1.0 + abs(optimum)))
    idx = np.flatnonzero(ok)
    return idx if len(idx) else None


# ------------------------------------------------------------------------------- solvers
@contextlib.contextmanager
def _quiet_fd1() -> Iterator[None]:
    """Silence file descriptor 1 (HiGHS prints its banner from C++ when constructed)."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class HighsLp:
    """The CE LP solved by highspy directly; one Highs instance reused.

    ``warm_start``: each solve starts from the previous solve's basis (the LPs of one team
    size share their sparsity pattern). On fresh general-sum games it takes more simplex
    iterations than HiGHS's own crash start (``testbed bench learner``:
    ``ce_us_highspy_fresh``), so the solvers leave it off.
    """

    def __init__(self, warm_start: bool = False) -> None:
        import highspy

        self._hs = highspy
        with _quiet_fd1():
            self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        self.h.setOptionValue("presolve", "off")
        self.warm_start = warm_start
        self._basis: Any = None  # highspy.HighsBasis of the previous solve

    def solve_q(self, qs: np.ndarray, c: np.ndarray) -> np.ndarray:
        """max c.sigma over the CEs of ``qs``.

        The constraint matrix straight from its fixed column pattern (:class:`CscPattern`), no
        dense G.
        """
        m, n = qs.shape
        pat = CscPattern.get(m)
        lo = np.zeros(pat.n_rows)
        lo[-1] = 1.0
        up = np.full(pat.n_rows, np.inf)
        up[-1] = 1.0
        cols = (np.asarray(c, dtype=float), np.zeros(n), np.ones(n))
        return self._run(n, cols, (lo, up), (pat.start, pat.index, pat.values(qs)))

    def solve(self, G: np.ndarray, c: np.ndarray, egal: np.ndarray | None = None) -> np.ndarray:
        """max c.sigma (or, with ``egal`` (m, n), max t s.t. t <= egal_i.sigma) over CEs."""
        n = G.shape[1]
        if egal is None:
            A = sp.vstack([sp.csr_matrix(G), sp.csr_matrix(np.ones((1, n)))]).tocsc()
            cost = c
            lo = np.concatenate([np.zeros(len(G)), [1.0]])
            up = np.concatenate([np.full(len(G), np.inf), [1.0]])
            col_lo, col_up = np.zeros(n), np.ones(n)
        else:
            m = len(egal)
            top = np.hstack([G, np.zeros((len(G), 1))])
            one = np.hstack([np.ones((1, n)), np.zeros((1, 1))])
            eg = np.hstack([egal, -np.ones((m, 1))])  # egal_i.sigma - t >= 0
            A = sp.csc_matrix(np.vstack([top, one, eg]))
            cost = np.concatenate([np.zeros(n), [1.0]])
            lo = np.concatenate([np.zeros(len(G)), [1.0], np.zeros(m)])
            up = np.concatenate([np.full(len(G), np.inf), [1.0], np.full(m, np.inf)])
            col_lo = np.concatenate([np.zeros(n), [-np.inf]])
            col_up = np.concatenate([np.ones(n), [np.inf]])
        cols = (np.asarray(cost, dtype=float), col_lo, col_up)
        return self._run(n, cols, (lo, up), (A.indptr, A.indices, A.data))

    def _run(
        self,
        n: int,
        cols: tuple[np.ndarray, np.ndarray, np.ndarray],
        rows: tuple[np.ndarray, np.ndarray],
        matrix: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> np.ndarray:
        """Solve the LP given column by column; returns sigma, cleaned.

        Maximise over the LP given as ``cols`` (cost, lower, upper), ``rows`` (lower,
        upper) and the column-wise ``matrix`` (start, index, value); sigma, the first ``n``
        columns of the solution, cleaned.
        """
        hs = self._hs
        cost, col_lo, col_up = cols
        start, index, value = matrix
        lp = hs.HighsLp()
        lp.num_col_ = len(cost)
        lp.num_row_ = len(rows[0])
        lp.col_cost_ = cost
        lp.col_lower_ = col_lo
        lp.col_upper_ = col_up
        lp.row_lower_, lp.row_upper_ = rows
        lp.sense_ = hs.ObjSense.kMaximize
        lp.a_matrix_.format_ = hs.MatrixFormat.kColwise
        lp.a_matrix_.start_ = start
        lp.a_matrix_.index_ = index
        lp.a_matrix_.value_ = value
        self.h.clearModel()
        self.h.passModel(lp)
        basis = self._basis
        if self.warm_start and basis is not None and len(basis.col_status) == len(cost):
            self.h.setBasis(basis)
        self.h.run()
        status = self.h.getModelStatus()
        if status != hs.HighsModelStatus.kOptimal:
            raise RuntimeError(f"HiGHS: CE LP not solved ({self.h.modelStatusToString(status)})")
        if self.warm_start:
            self._basis = self.h.getBasis()
        return _clean(np.asarray(self.h.getSolution().col_value, dtype=float)[:n])


class SimplexLp:
    """max c.sigma over the CEs by the compiled dual simplex, HiGHS when its proof fails.

    :func:`learner.ce_simplex.solve_certified` answers with a proof of optimality checked on
    the original data; when the proof fails (or its iteration cap is hit) HiGHS answers and
    ``fallbacks`` counts it.
    """

    def __init__(self) -> None:
        self._highs: HighsLp | None = None
        self.fallbacks = 0

    def solve_q(self, qs: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Sigma (n,) maximising ``c`` (n,) over the CEs of ``qs`` (m, n), to 1e-9 of |Q|."""
        from learner.ce_simplex import solve_certified

        m = qs.shape[0]
        pat = CscPattern.get(m)
        scale = 1.0 + float(np.abs(qs).max())
        q = np.ascontiguousarray(qs, dtype=float)
        cc = np.ascontiguousarray(c, dtype=float)
        ok, x = solve_certified(
            q, cc, pat.rows_ce, pat.agent, pat.alt, pat.n_rows - 1, 1e-9 * scale
        )
        if ok:
            return _clean(np.asarray(x))
        self.fallbacks += 1
        if self._highs is None:
            self._highs = HighsLp()
        return self._highs.solve_q(qs, c)


class CvxpyLp:
    """The same LP in cvxpy with Parameters (DPP), compiled once per (m, objective)."""

    def __init__(self, m: int, objective: str, solver: str = "HIGHS") -> None:
        import cvxpy as cp

        n = N_ACTIONS**m
        rows = m * len(_PAIRS)
        self.G = cp.Parameter((rows, n))
        self.sigma = cp.Variable(n, nonneg=True)
        cons = [self.G @ self.sigma >= 0, cp.sum(self.sigma) == 1]
        # One of the two is a Parameter: the egalitarian matrix (eCE) or the objective c.
        self.E: cp.Parameter | None
        self.c: cp.Parameter | None
        if objective == "eCE":
            self.E = cp.Parameter((m, n))
            t = cp.Variable()
            cons.append(self.E @ self.sigma >= t)
            obj = cp.Maximize(t)
            self.c = None
        else:
            self.c = cp.Parameter(n)
            obj = cp.Maximize(self.c @ self.sigma)
            self.E = None
        self.problem = cp.Problem(obj, cons)
        self.solver = solver
        self._compiled = False

    def solve(self, G: np.ndarray, c: np.ndarray, egal: np.ndarray | None = None) -> np.ndarray:
        """max c.sigma (or, with ``egal``, max t s.t. t <= egal_i.sigma) over CEs, with cvxpy."""
        self.G.value = G
        if self.E is not None:
            self.E.value = egal
        elif self.c is not None:
            self.c.value = c
        self.problem.solve(solver=self.solver, ignore_dpp=False)
        self._compiled = True
        if self.sigma.value is None:
            raise RuntimeError(f"cvxpy: CE LP not solved ({self.problem.status})")
        return _clean(np.asarray(self.sigma.value, dtype=float))


class OsqpQp:
    """The strictly convex CE: max c.sigma - (lam / 2) |sigma|^2 over the CE polytope."""

    def __init__(self, lam: float = 1e-2) -> None:
        self.lam = lam

    def solve(self, G: np.ndarray, c: np.ndarray, egal: np.ndarray | None = None) -> np.ndarray:
        """max c.sigma - (lam / 2) abs(sigma)^2 (or the eCE's t) over CEs, with OSQP."""
        import osqp

        n = G.shape[1]
        if egal is not None:
            # eCE through OSQP: maximise t with a tiny quadratic on (sigma, t).
            m = len(egal)
            P = sp.diags(np.concatenate([np.full(n, self.lam), [self.lam]])).tocsc()
            q = np.concatenate([np.zeros(n), [-1.0]])
            A = sp.vstack(
                [
                    sp.hstack([sp.csr_matrix(G), sp.csr_matrix((len(G), 1))]),
                    sp.hstack([sp.csr_matrix(np.ones((1, n))), sp.csr_matrix((1, 1))]),
                    sp.hstack([sp.csr_matrix(egal), sp.csr_matrix(-np.ones((m, 1)))]),
                    sp.hstack([sp.eye(n), sp.csr_matrix((n, 1))]),
                ]
            ).tocsc()
            lo = np.concatenate([np.zeros(len(G)), [1.0], np.zeros(m), np.zeros(n)])
            up = np.concatenate([np.full(len(G), np.inf), [1.0], np.full(m, np.inf), np.ones(n)])
        else:
            scale = 1.0 + float(np.abs(c).max())
            P = sp.diags(np.full(n, self.lam * scale)).tocsc()  # relative to |Q|
            q = -np.asarray(c, dtype=float)
            A = sp.vstack([sp.csr_matrix(G), sp.csr_matrix(np.ones((1, n))), sp.eye(n)]).tocsc()
            lo = np.concatenate([np.zeros(len(G)), [1.0], np.zeros(n)])
            up = np.concatenate([np.full(len(G), np.inf), [1.0], np.ones(n)])
        scale_g = 1.0 + float(np.abs(G).max())
        last = "not run"
        # Degenerate games (ties) converge slowly: retry looser, with a larger quadratic.
        for boost, eps in ((1.0, 1e-8), (1.0, 1e-6), (10.0, 1e-6)):
            prob = osqp.OSQP()
            prob.setup(
                P * boost, q, A, lo, up, verbose=False, eps_abs=eps, eps_rel=eps,
                polishing=True, max_iter=20000,
            )  # fmt: skip
            res = prob.solve(raise_error=False)
            last = res.info.status
            if res.x is None:
                continue
            x = _clean(np.asarray(res.x[:n], dtype=float))
            if res.info.status_val in (1, 2) or (G @ x).min() >= -1e-6 * scale_g:
                return x
        raise RuntimeError(f"OSQP: strictly convex CE not solved ({last})")


def _clean(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, None)
    s = x.sum()
    return x / s if s > 0 else np.full(len(x), 1.0 / len(x))


# ------------------------------------------------------------------------------ the entry
class CeSolver:
    """Solves stage games for one team size and objective, by ``solver``.

    ``solver``: ``auto`` (closed form when the Q_i coincide, else highspy), ``closed`` (the
    closed form, refused when the Q_i differ), ``highspy``, ``cvxpy`` or ``osqp`` (always that
    path, even when the closed form applies; for benchmarks and tests). ``counts`` counts
    the solves per path (``memo``: answered from a shared ``memo`` dict, see ``__init__``).
    """

    def __init__(self, m: int, objective: str = "uCE", solver: str = "auto") -> None:
        if objective not in OBJECTIVES:
            raise ValueError(f"unknown CE objective {objective!r}; expected one of {OBJECTIVES}")
        if solver not in SOLVERS:
            raise ValueError(f"unknown CE solver {solver!r}; expected one of {SOLVERS}")
        self.m = m
        self.n = N_ACTIONS**m
        self.objective = objective
        self.solver = solver
        self._backends: dict[str, SimplexLp | HighsLp | CvxpyLp | OsqpQp] = {}
        self.counts: dict[str, int] = {}
        # Optional: a dict shared by the solvers of agents in one process. Agents solving the
        # same stage game (same Q vectors, same path) get the identical result from the first
        # solve; in separate processes every agent solves its own.
        self.memo: dict | None = None

    def _backend(self, name: str) -> SimplexLp | HighsLp | CvxpyLp | OsqpQp:
        b = self._backends.get(name)
        if b is None:
            if name == "simplex":
                b = SimplexLp()
            elif name == "highspy":
                b = HighsLp()
            elif name == "cvxpy":
                b = CvxpyLp(self.m, self.objective)
            else:
                b = OsqpQp()
            self._backends[name] = b
        return b

    def solve_rows(self, rows: list[np.ndarray], best: float | None = None) -> CeResult:
        """Like :meth:`solve` for the agents' Q vectors as a list.

        Checks exact equality of the raw bytes first (the common case with a shared reward costs
        no matrix).

        ``best``: the max of its own row when the caller has it already (used only when
        the rows coincide, so it is then the max of every row). With a shared
        ``memo`` the agents of one process that see the same Q bytes get the first one's
        closed form (the identical result; ``counts`` still count one closed solve each).
        """
        if self.solver == "auto":
            b = rows[0].tobytes()
            same = True
            for r in rows:  # a loop, not all(generator): cheaper for a handful of rows
                if r.tobytes() != b:
                    same = False
                    break
            if same:
                self.counts["closed"] = self.counts.get("closed", 0) + 1
                memo = self.memo
                if memo is None:
                    return closed_form_one(rows[0], self.m, self.objective, best)
                key = ("closed", self.objective, self.m, b)
                hit = memo.get(key)
                if hit is None:
                    if len(memo) > 64:
                        memo.clear()
                    hit = memo[key] = closed_form_one(rows[0], self.m, self.objective, best)
                return hit
        return self.solve(np.vstack(rows))

    def solve(self, qs: np.ndarray) -> CeResult:
        """The CE of the stage game ``qs`` (m, n) by this solver's objective and path."""
        qs = np.asarray(qs, dtype=float).reshape(self.m, self.n)
        path = self.solver
        if path in ("auto", "closed"):
            if coincide(qs):
                path = "closed"
            elif path == "closed":
                raise ValueError("closed form asked for, but the agents' Q vectors differ")
            else:
                # eCE's LP has the extra variable t (not a max c.sigma): HiGHS.
                path = "highspy" if self.objective == "eCE" else "simplex"
        self.counts[path] = self.counts.get(path, 0) + 1
        if path == "closed":
            return closed_form(qs, self.objective)
        memo = self.memo
        if memo is None:
            return self._solve_lp(qs, path)
        key = (path, self.objective, qs.tobytes())
        hit = memo.get(key)
        if hit is None:
            if len(memo) > 64:
                memo.clear()
            hit = memo[key] = self._solve_lp(qs, path)
        else:
            self.counts["memo"] = self.counts.get("memo", 0) + 1
        return hit

    def _solve_lp(self, qs: np.ndarray, path: str) -> CeResult:
        obj = self.objective
        if path == "simplex" and obj == "eCE":
            path = "highspy"  # eCE's t is not a max c.sigma LP
        backend = self._backend(path)
        G: np.ndarray | None = None
        if isinstance(backend, HighsLp | SimplexLp) and obj != "eCE":  # highspy, simplex
            highs = backend

            def solve_c(c: np.ndarray) -> np.ndarray:
                return highs.solve_q(qs, c)

        else:
            assert not isinstance(backend, SimplexLp)
            G = ce_constraints(qs)
            dense = G
            other = backend

            def solve_c(c: np.ndarray) -> np.ndarray:
                return other.solve(dense, c)

        if obj == "uCE":
            c = qs.sum(axis=0)
            sigma = solve_c(c)
            optimum = float(c @ sigma)
        elif obj == "eCE":
            assert G is not None and not isinstance(backend, SimplexLp)  # eCE: never simplex
            sigma = backend.solve(G, np.zeros(self.n), egal=qs)
            optimum = float((qs @ sigma).min())
        else:
            sigmas = [solve_c(qs[i]) for i in range(self.m)]
            vals = [float(qs[i] @ s) for i, s in enumerate(sigmas)]
            if obj == "rCE":
                best = int(np.argmax(vals))
                sigma = sigmas[best]
                optimum = vals[best]
            else:  # lCE: product of each agent's own marginal
                marg = [
                    sigmas[i][_perms(self.m)[i]].sum(axis=1) for i in range(self.m)
                ]  # (6,) per agent
                sigma = marg[0]
                for p in marg[1:]:
                    sigma = np.outer(sigma, p).ravel()
                sigma = _clean(sigma)
                pure = np.flatnonzero(sigma >= 1.0 - 1e-9)
                return CeResult(
                    sigma, qs @ sigma, path, pure if len(pure) else None, float(max(vals))
                )
        pure_set = optimal_pure_set(qs, obj, optimum, tol=1e-7)
        return CeResult(sigma, qs @ sigma, path, pure_set, optimum)


def closed_form(qs: np.ndarray, objective: str = "uCE") -> CeResult:
    """All Q_i equal: the optimal pure joint actions are the argmax set of Q (exact)."""
    return closed_form_one(qs[0], len(qs), objective)


def closed_form_one(
    q: np.ndarray, m: int, objective: str = "uCE", best: float | None = None
) -> CeResult:
    """The closed-form CE from the one Q vector all agents share.

    The closed form from the one Q vector (n,) all m agents share (``best``: its max, if
    known already).
    """
    if best is None:
        best = float(np.maximum.reduce(q))
    pure = (q >= best - TIE_TOL * (1.0 + abs(best))).nonzero()[0]
    optimum = best * m if objective == "uCE" else best
    return CeResult(None, None, "closed", pure, optimum, n=len(q), value_fill=(m, best))


def time_solver(solver: CeSolver, games: list[np.ndarray]) -> float:
    """Median microseconds per solve over ``games``."""
    out = []
    for qs in games:
        t = time.perf_counter()
        solver.solve(qs)
        out.append((time.perf_counter() - t) * 1e6)
    return float(np.median(out))


# ---------------------------------------------------------------------- social convention
def own_action_of(joint: np.ndarray | int, i: int, m: int) -> np.ndarray | int:
    """Agent i's own action in joint action(s) ``joint`` (team order)."""
    return (joint // N_ACTIONS ** (m - 1 - i)) % N_ACTIONS


def social_choice(
    pure: np.ndarray,
    i: int,
    m: int,
    announced: dict[int, int],
    blocked_targets: set[tuple[int, int, int]],
    own_targets: list[tuple[int, int, int]],
    own_cell: tuple[int, int, int],
    u: float,
) -> tuple[int, np.ndarray]:
    """Agent i's own action under the social convention, and the candidates left.

    ``pure``: the optimal pure joint actions; ``announced``: the actions higher-ranked agents
    announced (team index -> action); ``blocked_targets``: the cells those agents are moving
    into; ``own_targets[a]``: where own action a takes agent i; ``u`` in [0, 1): the shared
    stream's draw for this agent's turn. Keeps the candidates consistent with the
    announcements, drops own actions into a just-taken cell (unless that leaves nothing),
    then picks among the distinct own actions left by ``u``.
    """
    div = N_ACTIONS ** (m - 1 - i)
    cand = pure
    if announced:
        for j, a in announced.items():
            keep = cand[own_action_of(cand, j, m) == a]
            cand = keep if len(keep) else cand
    acts = sorted({(c // div) % N_ACTIONS for c in cand.tolist()})
    if blocked_targets:
        free = [
            a for a in acts if own_targets[a] == own_cell or own_targets[a] not in blocked_targets
        ]
        if free:
            acts = free
    a = acts[min(int(u * len(acts)), len(acts) - 1)]
    return a, cand[(cand // div) % N_ACTIONS == a]


def sample_joint(sigma: np.ndarray, u: float) -> int:
    """Joint action drawn from sigma by inverse CDF with the shared uniform ``u``."""
    cdf = np.cumsum(sigma)
    return int(min(np.searchsorted(cdf, u * cdf[-1], side="right"), len(sigma) - 1))
