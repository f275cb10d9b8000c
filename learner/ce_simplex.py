"""A compiled dual simplex for the CE LP ``max c.sigma`` over the correlated equilibria.

The LP of :mod:`learner.ce` for m agents has n = 6**m columns and m * 30 CE rows plus
sum(sigma) = 1; HiGHS solves the 3-UAV one (216 columns, 91 rows) in about 1 ms, most of it
set-up for a model this small. This module solves it with a dense tableau (numba) started
from a basis that is already optimal for the objective (dual feasible), so only the CE
rows a point mass would break need pivots:

- columns: sigma (n), then one surplus s_r >= 0 per CE row (G sigma - s = 0);
- start: every surplus basic and sigma's mass on A* = argmax c (sigma = e_A*), so the
  reduced costs c_A - c_A* are all <= 0; if A* is a pure equilibrium this is optimal;
- dual simplex: the most negative surplus leaves, the entering column by the ratio test
  on the reduced costs (ties: the larger pivot, then the lower index).

Every answer carries its own proof of optimality, checked on the original data by
:func:`certify` (a feasible sigma and a dual bound meeting its value within ``tol``); the
caller falls back to HiGHS when the proof fails or the iteration cap is hit, so the path is
exact to the same tolerance as HiGHS's.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MAX_PIVOTS = 2000
PIVOT_TOL = 1e-11


@njit(cache=True)
def ce_matrix(
    qs: FloatArray, rows: NDArray[np.int32], agent: IntArray, alt: IntArray, n_ce: int
) -> FloatArray:  # pragma: no cover - compiled
    """Build the dense CE matrix G (n_ce, n) of the agents' Q ``qs`` (m, n).

    From the fixed pattern of :class:`learner.ce.CscPattern` (``rows``, ``agent``, ``alt``,
    each (n, 5 m)): ``G[rows[a, j], a] = Q_i(a) - Q_i(alt[a, j])`` with i = ``agent[a, j]``.
    """
    n = qs.shape[1]
    k = agent.shape[1]
    g = np.zeros((n_ce, n))
    for a in range(n):
        for j in range(k):
            i = agent[a, j]
            g[rows[a, j], a] = qs[i, a] - qs[i, alt[a, j]]
    return g


@njit(cache=True)
def dual_simplex(
    g: FloatArray, c: FloatArray, tol: float
) -> tuple[int, FloatArray, FloatArray]:  # pragma: no cover - compiled
    """max c.x s.t. G x >= 0, sum x = 1, x >= 0 by the dual simplex on a dense tableau.

    Args:
        g: (R, n) CE rows.
        c: (n,) objective.
        tol: primal feasibility tolerance (absolute, in units of G).

    Returns:
        (status, x (n,), lam (R,)): status 0 optimal, 1 iteration cap, 2 no entering column
        (numerical trouble); ``lam`` >= 0 the CE rows' multipliers (the dual certificate).
    """
    r_ce, n = g.shape
    m_rows = r_ce + 1
    cols = n + r_ce
    a_star = 0
    for a in range(1, n):
        if c[a] > c[a_star]:
            a_star = a
    t = np.zeros((m_rows, cols))
    rhs = np.empty(m_rows)
    for r in range(r_ce):
        ga = g[r, a_star]
        for a in range(n):
            t[r, a] = ga - g[r, a]
        t[r, n + r] = 1.0
        rhs[r] = ga
    for a in range(n):
        t[r_ce, a] = 1.0
    rhs[r_ce] = 1.0
    d = np.zeros(cols)
    for a in range(n):
        d[a] = c[a] - c[a_star]
    basis = np.empty(m_rows, dtype=np.int64)
    for r in range(r_ce):
        basis[r] = n + r
    basis[r_ce] = a_star
    status = 1
    for _ in range(MAX_PIVOTS):
        p = -1
        worst = -tol
        for r in range(m_rows):
            if rhs[r] < worst:
                worst = rhs[r]
                p = r
        if p < 0:
            status = 0
            break
        q = -1
        best_ratio = np.inf
        best_piv = 0.0
        for j in range(cols):
            tj = t[p, j]
            if tj < -PIVOT_TOL:
                ratio = d[j] / tj
                if ratio < best_ratio - 1e-12 or (ratio <= best_ratio + 1e-12 and -tj > best_piv):
                    best_ratio = ratio
                    best_piv = -tj
                    q = j
        if q < 0:
            status = 2
            break
        piv = t[p, q]
        inv = 1.0 / piv
        for j in range(cols):
            t[p, j] *= inv
        rhs[p] *= inv
        for i in range(m_rows):
            if i == p:
                continue
            f = t[i, q]
            if f != 0.0:
                for j in range(cols):
                    t[i, j] -= f * t[p, j]
                rhs[i] -= f * rhs[p]
        f = d[q]
        if f != 0.0:
            for j in range(cols):
                d[j] -= f * t[p, j]
        basis[p] = q
    x = np.zeros(n)
    for r in range(m_rows):
        if basis[r] < n:
            x[basis[r]] = rhs[r]
    lam = np.empty(r_ce)
    for r in range(r_ce):
        lam[r] = -d[n + r]
    return status, x, lam


@njit(cache=True)
def certify(
    g: FloatArray, c: FloatArray, x: FloatArray, lam: FloatArray, tol: float
) -> bool:  # pragma: no cover - compiled
    """Whether ``x`` is an optimum of the CE LP to ``tol``, proved from the original data.

    ``x`` must be a CE (x >= 0, sum 1, G x >= 0, each to ``tol``) and the dual bound
    ``max_A (c + G^T lam)_A`` with ``lam >= 0`` must not exceed ``c.x + tol``: for every CE
    sigma, ``c.sigma <= (c + G^T lam).sigma <= max_A (c + G^T lam)_A``.
    """
    r_ce, n = g.shape
    total = 0.0
    value = 0.0
    for a in range(n):
        if x[a] < -tol:
            return False
        total += x[a]
        value += c[a] * x[a]
    if abs(total - 1.0) > tol:
        return False
    for r in range(r_ce):
        gx = 0.0
        for a in range(n):
            gx += g[r, a] * x[a]
        if gx < -tol:
            return False
    for a in range(n):
        bound = c[a]
        for r in range(r_ce):
            if lam[r] > 0.0:
                bound += lam[r] * g[r, a]
        if bound > value + tol:
            return False
    return True


@njit(cache=True)
def solve_certified(
    qs: FloatArray,
    c: FloatArray,
    rows: NDArray[np.int32],
    agent: IntArray,
    alt: IntArray,
    n_ce: int,
    tol: float,
) -> tuple[bool, FloatArray]:  # pragma: no cover - compiled
    """max c.sigma over the CEs of ``qs`` (m, n): (proved optimal to ``tol``, sigma (n,)).

    ``tol`` is absolute (units of Q): primal feasibility to a tenth of it, the proof to it.
    """
    g = ce_matrix(qs, rows, agent, alt, n_ce)
    status, x, lam = dual_simplex(g, c, 0.1 * tol)
    if status != 0:
        return False, x
    return certify(g, c, x, lam, tol), x
