"""The trial loop's compiled checks against their numpy formulas."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.drone import Mode
from testbed.trial.kernels import airborne_mask, all_settled


def settled_reference(
    pos: np.ndarray, goal: np.ndarray, vel: np.ndarray, valid: np.ndarray, tp: float, tv: float
) -> bool:
    """Every estimate valid, its distance to the goal and its speed within the tolerances."""
    err = pos - goal
    return bool(
        valid.all()
        and (np.einsum("ij,ij->i", err, err) <= tp**2).all()
        and (np.einsum("ij,ij->i", vel, vel) <= tv**2).all()
    )


@pytest.mark.parametrize("seed", range(6))
def test_all_settled_matches_the_numpy_check(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 4
    outcomes = set()
    for _ in range(400):
        goal = rng.normal(size=(n, 3))
        pos = goal + rng.normal(scale=0.06, size=(n, 3))
        vel = rng.normal(scale=0.06, size=(n, 3))
        valid = rng.random(n) < 0.97
        if rng.random() < 0.05:
            pos[rng.integers(n), rng.integers(3)] = np.nan
        want = settled_reference(pos, goal, vel, valid, 0.15, 0.15)
        assert all_settled(pos, goal, vel, valid, 0.15, 0.15) == want
        outcomes.add(want)
    assert outcomes == {True, False}  # both answers were exercised


def test_airborne_mask_matches_the_numpy_mask() -> None:
    rng = np.random.default_rng(11)
    seen = set()
    for _ in range(200):
        mode = rng.integers(0, 6, size=3).astype(np.int8)
        valid = rng.random(3) < 0.8
        want = ((mode == Mode.HOVERING) | (mode == Mode.FLYING)) & valid
        out = np.zeros(3, dtype=bool)
        every = airborne_mask(mode, valid, int(Mode.HOVERING), int(Mode.FLYING), out)
        np.testing.assert_array_equal(out, want)
        assert every == bool(want.all())
        seen.add(every)
    assert seen == {True, False}
