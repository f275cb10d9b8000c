"""The compiled control tick of :class:`controllers.runtime.PositionController` (numba).

At 48 Hz with two drones one tick is a few dozen multiplications; as numpy calls on (2, 4)
arrays it cost about 50 us, mostly per-call overhead, so the common tick (velocities and yaw
rates from the filters) runs here in one call. The equations are the module doc's of
:mod:`controllers.runtime`; ``tests/controllers/test_runtime_kernel.py`` checks this kernel
against the numpy path of the same class on random inputs, tick by tick.
``cache=True``: the machine code is reused by later processes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

Array = NDArray[np.float64]
_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def _sign(x: float) -> float:  # pragma: no cover - compiled
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


@njit(cache=True)
def pd_tick(
    position: Array,
    velocity: Array,
    yaw: Array,
    yaw_rate: Array,
    waypoint: Array,
    yaw_ref: Array,
    dt: float,
    a: float,
    kp: Array,
    kd: Array,
    ki: Array,
    int_limit: Array,
    rate_f: Array,
    integral: Array,
    primed: NDArray[np.bool_],
    integrate: bool,
    anti_windup: bool,
    limit: float,
    cmd: Array,
) -> None:  # pragma: no cover - compiled
    """One PD(+I) tick of every drone, into ``cmd`` (n, 4) [left, forward, climb, yaw rate].

    Args:
        position: (n, 3) estimated positions, world ENU, m.
        velocity: (n, 3) estimated velocities, world ENU, m/s.
        yaw: (n,) estimated yaw, rad.
        yaw_rate: (n,) estimated yaw rate, rad/s.
        waypoint: (n, 3) the position references, world ENU, m.
        yaw_ref: (n,) the yaw references, rad.
        dt: the integral's step (s).
        a: the derivative filter's pole (0 = no filter).
        kp: (n, 4) proportional gains per drone and channel (world x, y, z, yaw).
        kd: (n, 4) derivative gains, likewise.
        ki: (n, 4) integral gains, likewise.
        int_limit: (n, 4) the integrals' limits, likewise.
        rate_f: (n, 4) the filtered rates, updated in place.
        integral: (n, 4) the integrals, updated in place.
        primed: (n,) drones whose filter has started (set True here).
        integrate: any ki > 0.
        anti_windup: conditional integration (see the module doc).
        limit: the command limit (1.0).
        cmd: (n, 4) out: the commands [left, forward, climb, yaw rate], each in [-limit, limit].
    """
    err = np.empty(4)
    u = np.empty(4)
    clipped = np.empty(4)
    for i in range(position.shape[0]):
        rate0 = velocity[i, 0]
        rate1 = velocity[i, 1]
        rate2 = velocity[i, 2]
        rate3 = yaw_rate[i]
        if primed[i]:
            rate_f[i, 0] = a * rate_f[i, 0] + (1.0 - a) * rate0
            rate_f[i, 1] = a * rate_f[i, 1] + (1.0 - a) * rate1
            rate_f[i, 2] = a * rate_f[i, 2] + (1.0 - a) * rate2
            rate_f[i, 3] = a * rate_f[i, 3] + (1.0 - a) * rate3
        else:
            rate_f[i, 0] = rate0
            rate_f[i, 1] = rate1
            rate_f[i, 2] = rate2
            rate_f[i, 3] = rate3
        primed[i] = True
        for k in range(3):
            err[k] = waypoint[i, k] - position[i, k]
        err[3] = (yaw_ref[i] - yaw[i] + math.pi) % _TWO_PI - math.pi
        w0 = kp[i, 0] * err[0] - kd[i, 0] * rate_f[i, 0] + ki[i, 0] * integral[i, 0]
        w1 = kp[i, 1] * err[1] - kd[i, 1] * rate_f[i, 1] + ki[i, 1] * integral[i, 1]
        c = math.cos(yaw[i])
        s = math.sin(yaw[i])
        # (forward, left) in the body frame; climb and yaw as they are.
        u[0] = c * w0 + s * w1
        u[1] = -s * w0 + c * w1
        for k in range(2, 4):
            u[k] = kp[i, k] * err[k] - kd[i, k] * rate_f[i, k] + ki[i, k] * integral[i, k]
        for k in range(4):
            clipped[k] = min(max(u[k], -limit), limit)
        if integrate:
            if not anti_windup:
                for k in range(4):
                    integral[i, k] += err[k] * dt
            else:
                eb0 = c * err[0] + s * err[1]
                eb1 = -s * err[0] + c * err[1]
                p0 = u[0] != clipped[0] and _sign(eb0) == _sign(u[0])
                p1 = u[1] != clipped[1] and _sign(eb1) == _sign(u[1])
                lateral = p0 or p1
                for k in range(4):
                    if k < 2:
                        block = lateral
                    else:
                        block = u[k] != clipped[k] and _sign(err[k]) == _sign(u[k])
                    v = integral[i, k] + (0.0 if block else err[k] * dt)
                    integral[i, k] = min(max(v, -int_limit[i, k]), int_limit[i, k])
        cmd[i, 0] = clipped[1]
        cmd[i, 1] = clipped[0]
        cmd[i, 2] = clipped[2]
        cmd[i, 3] = clipped[3]
