"""The PD loop around one axis plant: closed-loop and loop-transfer systems (python-control).

The controller is the one the runtime runs (:mod:`controllers.runtime`), per axis and sample::

    vf[k] = a vf[k-1] + (1 - a) v[k]                # derivative filter on the measured rate
    u[k]  = kp (r - y[k]) - kd vf[k] + ki I[k]      # derivative on the measurement
    I[k+1] = I[k] + T (r - y[k])

with ``a = exp(-T / tau_f)`` (``a = 0`` without a filter). The continuous counterpart is
``u = kp (r - y) - kd v / (tau_f s + 1) + ki/s (r - y)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from controllers.plant import Array, AxisPlant, DiscretePlant


@dataclass(frozen=True)
class Gains:
    """PD(+I) gains of one axis: command fraction per unit error, per unit rate, per unit*s."""

    kp: float
    kd: float
    ki: float = 0.0
    filter_tau_s: float = 0.0


def filter_pole(dt: float, filter_tau_s: float) -> float:
    """The discrete derivative filter's pole ``a = exp(-dt / tau_f)`` (0 without a filter)."""
    return math.exp(-dt / filter_tau_s) if filter_tau_s > 0 else 0.0


def _discrete_parts(p: DiscretePlant, g: Gains) -> tuple[Array, Array, Array, Array, Array]:
    """Closed-loop matrices (A, B_r, C_y, C_u, D_u) with states (plant, vf[k-1], I)."""
    a = filter_pole(p.dt, g.filter_tau_s)
    n = p.A.shape[0]
    cp, cv = p.C[0], p.C[1]
    # u = -kx x - kd a q + ki I + kp r
    kx = g.kp * cp + g.kd * (1 - a) * cv
    size = n + 2
    A = np.zeros((size, size))
    A[:n, :n] = p.A - np.outer(p.B, kx)
    A[:n, n] = -p.B * g.kd * a
    A[:n, n + 1] = p.B * g.ki
    A[n, :n] = (1 - a) * cv
    A[n, n] = a
    A[n + 1, :n] = -p.dt * cp
    A[n + 1, n + 1] = 1.0
    Br = np.zeros(size)
    Br[:n] = p.B * g.kp
    Br[n + 1] = p.dt
    Cy = np.zeros(size)
    Cy[:n] = cp
    Cu = np.concatenate([-kx, [-g.kd * a, g.ki]])
    return A, Br, Cy, Cu, np.array([g.kp])


def closed_loop(p: DiscretePlant, g: Gains) -> control.StateSpace:
    """Set-point ``r`` to (position ``y``, command ``u``), discrete at ``p.dt``.

    Without an integral the integrator state is dropped (it would be an uncontrollable
    mode on the unit circle and spoil ``dcgain``).
    """
    A, Br, Cy, Cu, Du = _discrete_parts(p, g)
    keep = A.shape[0] if g.ki > 0 else A.shape[0] - 1
    A, Br, Cy, Cu = A[:keep, :keep], Br[:keep], Cy[:keep], Cu[:keep]
    C = np.vstack([Cy, Cu])
    D = np.array([[0.0], Du])
    return control.ss(A, Br[:, None], C, D, p.dt)


def loop_transfer(p: DiscretePlant, g: Gains) -> control.StateSpace:
    """The loop broken at the plant input: ``L(z) = kp Gy + kd F Gv (+ ki T/(z-1) Gy)``.

    ``1 + L`` is the return difference, so its margins are the loop's margins.
    """
    a = filter_pole(p.dt, g.filter_tau_s)
    n = p.A.shape[0]
    cp, cv = p.C[0], p.C[1]
    size = n + 2
    A = np.zeros((size, size))
    A[:n, :n] = p.A
    A[n, :n] = (1 - a) * cv
    A[n, n] = a
    A[n + 1, :n] = p.dt * cp
    A[n + 1, n + 1] = 1.0
    B = np.zeros((size, 1))
    B[:n, 0] = p.B
    C = np.zeros((1, size))
    C[0, :n] = g.kp * cp + g.kd * (1 - a) * cv
    C[0, n] = g.kd * a
    C[0, n + 1] = g.ki
    keep = size if g.ki > 0 else size - 1
    return control.ss(A[:keep, :keep], B[:keep], C[:, :keep], np.zeros((1, 1)), p.dt)


def continuous_closed_loop(p: AxisPlant, g: Gains) -> control.StateSpace:
    """The continuous PD loop (no sampling, no latency): ``r`` to (y, u)."""
    n = p.A.shape[0]
    cp, cv = p.C[0], p.C[1]
    tf = g.filter_tau_s
    # Filter state w: w' = (v - w) / tf (w = v when tf = 0, folded into the gains).
    if tf > 0:
        kx = g.kp * cp
        A = np.zeros((n + 1, n + 1))
        A[:n, :n] = p.A - np.outer(p.B, kx)
        A[:n, n] = -p.B * g.kd
        A[n, :n] = cv / tf
        A[n, n] = -1.0 / tf
        Br = np.zeros(n + 1)
        Br[:n] = p.B * g.kp
        Cy = np.concatenate([cp, [0.0]])
        Cu = np.concatenate([-kx, [-g.kd]])
    else:
        kx = g.kp * cp + g.kd * cv
        A = p.A - np.outer(p.B, kx)
        Br = p.B * g.kp
        Cy, Cu = cp, -kx
    return control.ss(A, Br[:, None], np.vstack([Cy, Cu]), np.array([[0.0], [g.kp]]))


def continuous_loop_transfer(p: AxisPlant, g: Gains) -> control.StateSpace:
    """The continuous loop broken at the plant input, ``(kp + kd s / (tau_f s + 1)) G``."""
    n = p.A.shape[0]
    cp, cv = p.C[0], p.C[1]
    tf = g.filter_tau_s
    if tf > 0:
        A = np.zeros((n + 1, n + 1))
        A[:n, :n] = p.A
        A[n, :n] = cv / tf
        A[n, n] = -1.0 / tf
        B = np.concatenate([p.B, [0.0]])[:, None]
        C = np.concatenate([g.kp * cp, [g.kd]])[None, :]
    else:
        A, B = p.A, p.B[:, None]
        C = (g.kp * cp + g.kd * cv)[None, :]
    return control.ss(A, B, C, np.zeros((1, 1)))
