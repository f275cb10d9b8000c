"""Compiled (numba) checks of the trial's flight loop, run at every control tick.

As numpy calls on (n, 3) arrays (two ``einsum``, two reductions) the settle check cost more
than the arithmetic by far; here it is one call. The readable numpy form is
:meth:`testbed.trial.flight.FlightLoop.settled`'s docstring's, checked against this kernel in
``tests/testbed/test_trial_kernels.py``. ``cache=True``: the machine code is reused by later
processes.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@njit(cache=True)
def all_settled(
    position_m: FloatArray,
    goal_m: FloatArray,
    velocity_m_s: FloatArray,
    valid: NDArray[np.bool_],
    tol_position_m: float,
    tol_speed_m_s: float,
) -> bool:  # pragma: no cover - compiled
    """Every drone valid, within ``tol_position_m`` of its goal and slower than ``tol_speed_m_s``.

    Args:
        position_m: (n, 3) estimated positions, m.
        goal_m: (n, 3) waypoints, m.
        velocity_m_s: (n, 3) estimated velocities, m/s.
        valid: (n,) the estimates exist.
        tol_position_m: distance tolerance (inclusive), m.
        tol_speed_m_s: speed tolerance (inclusive), m/s.

    NaN anywhere counts as not settled.
    """
    tp2 = tol_position_m * tol_position_m
    tv2 = tol_speed_m_s * tol_speed_m_s
    for i in range(position_m.shape[0]):
        if not valid[i]:
            return False
        e0 = position_m[i, 0] - goal_m[i, 0]
        e1 = position_m[i, 1] - goal_m[i, 1]
        e2 = position_m[i, 2] - goal_m[i, 2]
        if not (e0 * e0 + e1 * e1 + e2 * e2 <= tp2):
            return False
        v0 = velocity_m_s[i, 0]
        v1 = velocity_m_s[i, 1]
        v2 = velocity_m_s[i, 2]
        if not (v0 * v0 + v1 * v1 + v2 * v2 <= tv2):
            return False
    return True


@njit(cache=True)
def airborne_mask(
    mode: NDArray[np.int8],
    valid: NDArray[np.bool_],
    hovering: int,
    flying: int,
    out: NDArray[np.bool_],
) -> bool:  # pragma: no cover - compiled
    """``out`` (n,) = (mode is ``hovering`` or ``flying``) and the estimate is valid; all of them?

    Args:
        mode: (n,) int8 firmware modes (:class:`testbed.drone.Mode` values).
        valid: (n,) the estimates exist.
        hovering: the HOVERING code.
        flying: the FLYING code.
        out: (n,) bool, written.

    Returns:
        Whether every drone is airborne with an estimate.
    """
    every = True
    for i in range(mode.shape[0]):
        m = mode[i]
        up = (m == hovering or m == flying) and valid[i]  # noqa: SIM109 - compiled, no tuple
        out[i] = up
        every = every and up
    return every
