"""The correlated equilibrium: LP against brute force, all paths agreeing, ties, mixing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from learner.ce import (
    CeSolver,
    ce_constraints,
    coincide,
    own_action_of,
    pure_equilibria,
    sample_joint,
    social_choice,
)

A = 6


def brute_ce_rows(qs: np.ndarray) -> np.ndarray:
    """The CE incentive rows written out from the definition, loop by loop."""
    m, n = qs.shape
    joint = list(itertools.product(range(A), repeat=m))
    index = {a: k for k, a in enumerate(joint)}
    rows = []
    for i in range(m):
        for a in range(A):
            for b in range(A):
                if a == b:
                    continue
                row = np.zeros(n)
                for act in joint:
                    if act[i] != a:
                        continue
                    dev = list(act)
                    dev[i] = b
                    row[index[act]] = qs[i, index[act]] - qs[i, index[tuple(dev)]]
                rows.append(row)
    return np.array(rows)


def brute_is_pure_ce(qs: np.ndarray, joint: int) -> bool:
    m, _ = qs.shape
    act = np.unravel_index(joint, (A,) * m)
    for i in range(m):
        for b in range(A):
            dev = list(act)
            dev[i] = b
            if qs[i, np.ravel_multi_index(dev, (A,) * m)] > qs[i, joint] + 1e-9:
                return False
    return True


def reference_optimum(qs: np.ndarray) -> float:
    """uCE optimum from scipy's LP on the brute-force rows (an independent build)."""
    rows = brute_ce_rows(qs)
    n = qs.shape[1]
    res = linprog(
        -qs.sum(axis=0), A_ub=-rows, b_ub=np.zeros(len(rows)), A_eq=np.ones((1, n)),
        b_eq=[1.0], bounds=(0, 1), method="highs",
    )  # fmt: skip
    assert res.status == 0
    return -res.fun


def games(m: int, k: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for t in range(k):
        q = rng.normal(size=(m, A**m))
        if t % 3 == 1:
            q = np.round(q)  # many ties
        if t % 3 == 2:
            q = np.round(q * 2) / 2 + 0.0 * q  # coarse values: pure optima common
        out.append(q)
    return out


def test_constraint_matrix_matches_definition() -> None:
    for qs in games(2, 3, 0):
        assert np.allclose(ce_constraints(qs), brute_ce_rows(qs))
    qs = games(3, 1, 1)[0]
    assert np.allclose(ce_constraints(qs), brute_ce_rows(qs))


@pytest.mark.parametrize("path", ["highspy", "simplex"])
@pytest.mark.parametrize("m", [2, 3])
def test_lp_against_brute_force(m: int, path: str) -> None:
    solver = CeSolver(m, "uCE", path)
    for qs in games(m, 12 if m == 2 else 4, 10 + m):
        res = solver.solve(qs)
        rows = brute_ce_rows(qs)
        assert (rows @ res.sigma).min() >= -1e-7  # sigma is a CE
        assert res.sigma.sum() == pytest.approx(1.0)
        assert res.objective == pytest.approx(reference_optimum(qs), abs=1e-7)
        if res.pure is not None:
            w = qs.sum(axis=0)
            for j in res.pure:
                assert brute_is_pure_ce(qs, int(j))  # every returned pure action is a CE
                assert w[j] == pytest.approx(res.objective, abs=1e-6)  # welfare optimal
        # every pure equilibrium is a CE, so none beats the LP
        pure = np.flatnonzero(pure_equilibria(qs))
        if len(pure):
            assert qs.sum(axis=0)[pure].max() <= res.objective + 1e-7


@pytest.mark.parametrize("objective", ["uCE", "eCE", "rCE"])
def test_all_paths_agree_general_sum(objective: str) -> None:
    m = 2
    hs = CeSolver(m, objective, "highspy")
    cv = CeSolver(m, objective, "cvxpy")
    value = {"uCE": np.sum, "eCE": np.min, "rCE": np.max}[objective]
    with_pure = 0
    for qs in games(m, 6, 3):
        a, b = hs.solve(qs), cv.solve(qs)
        assert a.objective == pytest.approx(b.objective, abs=1e-6)
        # Both paths name the same optimal pure joint actions (None: there is none), and
        # they are the brute-force pure equilibria whose objective value reaches the optimum.
        want = [
            j
            for j in range(qs.shape[1])
            if brute_is_pure_ce(qs, j) and value(qs[:, j]) >= a.objective - 1e-6
        ]
        for res in (a, b):
            assert (None if res.pure is None else res.pure.tolist()) == (want or None)
            assert (ce_constraints(qs) @ res.sigma).min() >= -1e-6
        with_pure += bool(want)
    assert 0 < with_pure < 6  # games with and without an optimal pure equilibrium


def test_osqp_variant_close_to_lp() -> None:
    # OSQP is a first-order QP solver: on these degenerate LPs it sometimes stops at its
    # iteration limit (refused with RuntimeError, reported by the benchmark). When it
    # answers, the answer is a CE within 1e-5 and its welfare within 1e-3 of the LP's.
    hs = CeSolver(2, "uCE", "highspy")
    qp = CeSolver(2, "uCE", "osqp")
    answered = 0
    for qs in games(2, 18, 5)[::3]:
        a = hs.solve(qs)
        try:
            b = qp.solve(qs)
        except RuntimeError:
            continue
        answered += 1
        assert b.objective == pytest.approx(a.objective, abs=1e-3)
        assert (ce_constraints(qs) @ b.sigma).min() >= -1e-5
    assert answered >= 3


@pytest.mark.parametrize("m", [2, 3])
def test_closed_form_detected_and_agrees(m: int) -> None:
    rng = np.random.default_rng(m)
    auto = CeSolver(m, "uCE", "auto")
    paths = {p: CeSolver(m, "uCE", p) for p in ("highspy", "cvxpy")}
    for t in range(4):
        q = np.round(rng.normal(size=A**m), 1 if t % 2 else 3)
        qs = np.repeat(q[None], m, axis=0)
        assert coincide(qs)
        res = auto.solve(qs)
        assert res.path == "closed"
        best = q.max()
        assert res.pure.tolist() == np.flatnonzero(q >= best - 1e-9).tolist()
        for p, s in paths.items():
            r = s.solve(qs)
            assert r.path == p
            assert r.objective == pytest.approx(m * best, abs=1e-6)
            assert r.pure.tolist() == res.pure.tolist()
    # a difference anywhere is detected: the LP runs
    qs = np.repeat(rng.normal(size=(1, A**m)), m, axis=0)
    qs[-1, 5] += 1e-6
    assert not coincide(qs)
    assert auto.solve(qs).path == "simplex"
    with pytest.raises(ValueError):
        CeSolver(m, "uCE", "closed").solve(qs)


def test_lce_is_a_product() -> None:
    qs = games(2, 1, 9)[0]
    res = CeSolver(2, "lCE", "highspy").solve(qs)
    sig = res.sigma.reshape(A, A)
    p, q = sig.sum(axis=1), sig.sum(axis=0)
    assert np.allclose(sig, np.outer(p, q), atol=1e-9)


def test_social_convention_in_rank_order() -> None:
    m = 2
    # Optimal joint actions: (N, E), (S, E), (S, W): rank 1 (agent 0) picks first.
    pure = np.array(sorted([0 * 6 + 2, 1 * 6 + 2, 1 * 6 + 3]))
    targets = [(0, 1, 0), (0, 0, 0), (1, 0, 0), (0, 0, 0), (0, 0, 1), (0, 0, 0)]
    a0, _ = social_choice(pure, 0, m, {}, set(), targets, (0, 0, 0), 0.99)
    assert a0 == 1  # distinct own actions {N, S}; u = 0.99 picks the last
    a1, cand = social_choice(pure, 1, m, {0: a0}, set(), targets, (0, 0, 0), 0.0)
    assert a1 == 2 and cand.tolist() == [8]
    # The lower rank may not move into the cell the higher rank is taking.
    a1, _ = social_choice(pure, 1, m, {0: 1}, {(1, 0, 0)}, targets, (0, 0, 0), 0.0)
    assert a1 == 3
    assert own_action_of(np.array([8, 9]), 1, m).tolist() == [2, 3]


def test_mixed_sampling_shared_stream() -> None:
    sigma = np.array([0.25, 0.0, 0.5, 0.25])
    assert [sample_joint(sigma, u) for u in (0.0, 0.2, 0.3, 0.74, 0.76, 0.999)] == [
        0,
        0,
        2,
        2,
        3,
        3,
    ]


@pytest.mark.parametrize("m", [2, 3])
def test_simplex_proves_its_answers_and_matches_highspy(m: int) -> None:
    """The compiled dual simplex answers random, tied and all-zero games itself (its proof of
    optimality holds, no HiGHS fallback) with HiGHS's optimum and pure set."""
    simplex = CeSolver(m, "uCE", "simplex")
    hs = CeSolver(m, "uCE", "highspy")
    cases = [*games(m, 30 if m == 2 else 12, 40 + m), np.zeros((m, A**m))]
    for qs in cases:
        a, b = simplex.solve(qs), hs.solve(qs)
        assert a.path == "simplex"
        assert a.objective == pytest.approx(b.objective, abs=1e-7)
        assert (None if a.pure is None else a.pure.tolist()) == (
            None if b.pure is None else b.pure.tolist()
        )
        assert (ce_constraints(qs) @ a.sigma).min() >= -1e-7
    assert simplex._backend("simplex").fallbacks == 0
