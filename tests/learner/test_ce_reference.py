"""eCE and rCE against an independent brute-force reference (uCE has its own in test_ce.py).

The reference is written from the definitions (Greenwald and Hall 2003), apart from
``learner.ce``: the CE rows loop by loop (``brute_ce_rows``), and scipy's ``linprog`` on them:

- eCE: max t over (sigma, t) with t <= sum_A sigma(A) Q_i(A) for every agent i;
- rCE: for each agent i, max sum_A sigma(A) Q_i(A); the best of the m optima.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog
from test_ce import brute_ce_rows, brute_is_pure_ce, games

from learner.ce import CeSolver


def _ce_bounds(qs: np.ndarray) -> tuple[np.ndarray, int]:
    return brute_ce_rows(qs), qs.shape[1]


def reference_ece(qs: np.ndarray) -> float:
    """max over CEs of min_i V_i, as one LP in (sigma, t)."""
    rows, n = _ce_bounds(qs)
    m = len(qs)
    # Variables x = (sigma (n), t); minimise -t.
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    a_ub = np.vstack(
        [
            np.hstack([-rows, np.zeros((len(rows), 1))]),  # CE rows: rows @ sigma >= 0
            np.hstack([-qs, np.ones((m, 1))]),  # t - Q_i . sigma <= 0
        ]
    )
    a_eq = np.hstack([np.ones((1, n)), np.zeros((1, 1))])
    res = linprog(
        cost, A_ub=a_ub, b_ub=np.zeros(len(a_ub)), A_eq=a_eq, b_eq=[1.0],
        bounds=[(0, 1)] * n + [(None, None)], method="highs",
    )  # fmt: skip
    assert res.status == 0
    return float(-res.fun)


def reference_rce(qs: np.ndarray) -> float:
    """max over agents i of (max over CEs of V_i), m LPs."""
    rows, n = _ce_bounds(qs)
    best = -np.inf
    for q in qs:
        res = linprog(
            -q, A_ub=-rows, b_ub=np.zeros(len(rows)), A_eq=np.ones((1, n)), b_eq=[1.0],
            bounds=(0, 1), method="highs",
        )  # fmt: skip
        assert res.status == 0
        best = max(best, float(-res.fun))
    return best


REFERENCE = {"eCE": (reference_ece, np.min), "rCE": (reference_rce, np.max)}


@pytest.mark.parametrize(
    ("objective", "path"), [("eCE", "highspy"), ("rCE", "highspy"), ("rCE", "simplex")]
)
@pytest.mark.parametrize("m", [2, 3])
def test_objective_against_brute_force(objective: str, path: str, m: int) -> None:
    reference, pure_value = REFERENCE[objective]
    solver = CeSolver(m, objective, path)
    # Plus a game with a known optimal pure equilibrium: one joint action best for everyone.
    planted = np.random.default_rng(m).normal(size=(m, 6**m))
    planted[:, 7] = planted.max() + 1.0
    with_pure = 0
    for qs in [*games(m, 9 if m == 2 else 3, 20 + m), planted]:
        res = solver.solve(qs)
        rows = brute_ce_rows(qs)
        assert (rows @ res.sigma).min() >= -1e-7  # the returned sigma meets every CE row
        assert res.sigma.min() >= 0.0 and res.sigma.sum() == pytest.approx(1.0, abs=1e-12)
        assert res.objective == pytest.approx(reference(qs), abs=1e-7)
        # The objective is what sigma achieves: min_i V_i (eCE) or one agent's V_i (rCE).
        assert res.values == pytest.approx(qs @ res.sigma, abs=1e-12)
        if objective == "eCE":
            assert res.values.min() == pytest.approx(res.objective, abs=1e-7)
        else:
            assert res.values.max() >= res.objective - 1e-7
        if res.pure is None:
            continue
        with_pure += 1
        for j in res.pure:
            assert brute_is_pure_ce(qs, int(j))  # every returned pure action is a CE
            assert pure_value(qs[:, j]) == pytest.approx(res.objective, abs=1e-6)
    assert with_pure > 0
    assert res.pure is not None and 7 in res.pure.tolist()  # the planted one is found


def test_cvxpy_agrees_with_the_reference_on_ece() -> None:
    solver = CeSolver(2, "eCE", "cvxpy")
    for qs in games(2, 3, 31):
        assert solver.solve(qs).objective == pytest.approx(reference_ece(qs), abs=1e-6)
