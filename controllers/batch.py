"""Many candidate gains at once: step responses, step metrics and margins in numpy.

One python-control ``step_info`` costs about 16 ms (python-control 0.10, Python 3.11);
a design search or a sweep evaluates thousands of (kp, kd) pairs, so they are simulated
together, one array row per candidate. The metrics follow ``control.step_info``'s
definitions (2 % settling band, 10-90 % rise, overshoot in % of the final value).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.loop import filter_pole
from controllers.plant import Array, DiscretePlant

SETTLING_BAND = 0.02


@dataclass(frozen=True)
class StepBatch:
    """Step responses of ``m`` candidates: time (N,) s, position (m, N), command (m, N)."""

    t: Array
    y: Array
    u: Array


@dataclass(frozen=True)
class Metrics:
    """Step metrics per candidate, each shape (m,); NaN where undefined (never settled)."""

    overshoot_pct: Array
    settling_s: Array
    rise_s: Array
    peak_command: Array
    stable: NDArray[np.bool_]

    def row(self, i: int) -> dict[str, float | bool]:
        """Candidate ``i`` as a plain dict."""
        return {
            "overshoot_pct": float(self.overshoot_pct[i]),
            "settling_s": float(self.settling_s[i]),
            "rise_s": float(self.rise_s[i]),
            "peak_command": float(self.peak_command[i]),
            "stable": bool(self.stable[i]),
        }


def simulate_steps(
    p: DiscretePlant,
    kp: Array,
    kd: Array,
    *,
    ki: Array | float = 0.0,
    filter_tau_s: float = 0.0,
    step: float = 1.0,
    duration_s: float = 10.0,
    saturation: float | None = None,
) -> StepBatch:
    """Closed-loop responses to a set-point step of ``step`` for every (kp[i], kd[i]).

    ``kp``, ``kd`` shape (m,). With ``saturation`` the command is clipped to
    [-saturation, saturation] (the runtime clips to [-1, 1]); without, the loop is linear.
    """
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    ki_arr = np.broadcast_to(np.asarray(ki, dtype=float), kp.shape)
    m = kp.size
    steps = round(duration_s / p.dt) + 1
    a = filter_pole(p.dt, filter_tau_s)
    x = np.zeros((m, p.A.shape[0]))
    vf = np.zeros(m)
    integ = np.zeros(m)
    y_out = np.empty((m, steps))
    u_out = np.empty((m, steps))
    At = p.A.T
    cp, cv = p.C[0], p.C[1]
    for k in range(steps):
        y = x @ cp
        vf = a * vf + (1 - a) * (x @ cv)
        err = step - y
        u = kp * err - kd * vf + ki_arr * integ
        if saturation is not None:
            u = np.clip(u, -saturation, saturation)
        integ = integ + p.dt * err
        y_out[:, k] = y
        u_out[:, k] = u
        x = x @ At + u[:, None] * p.B
    t: Array = np.arange(steps, dtype=np.float64) * p.dt
    return StepBatch(t, y_out, u_out)


def step_metrics(
    batch: StepBatch, final: float, stable: NDArray[np.bool_] | None = None
) -> Metrics:
    """Overshoot, settling and rise time of every row of ``batch`` towards ``final``."""
    y = batch.y / final
    t = batch.t
    n = y.shape[1]
    peak = y.max(axis=1)
    overshoot = np.maximum(peak - 1.0, 0.0) * 100.0
    outside = np.abs(y - 1.0) >= SETTLING_BAND
    any_out = outside.any(axis=1)
    last_out = n - 1 - np.argmax(outside[:, ::-1], axis=1)
    settled_idx = np.where(any_out, last_out + 1, 0)
    settling = np.where(settled_idx < n, t[np.minimum(settled_idx, n - 1)], np.nan)
    reach_lo = y >= 0.1
    reach_hi = y >= 0.9
    has_hi = reach_hi.any(axis=1)
    rise = np.where(has_hi, t[np.argmax(reach_hi, axis=1)] - t[np.argmax(reach_lo, axis=1)], np.nan)
    finite = np.isfinite(y).all(axis=1)
    ok: NDArray[np.bool_] = np.asarray(finite if stable is None else (finite & stable), dtype=bool)
    settling = np.where(ok, settling, np.nan)
    overshoot = np.where(ok, overshoot, np.nan)
    peak_cmd = np.abs(batch.u).max(axis=1)
    return Metrics(overshoot, settling, rise, peak_cmd, ok)


def closed_loop_stable(
    p: DiscretePlant, kp: Array, kd: Array, *, ki: Array | float = 0.0, filter_tau_s: float = 0.0
) -> NDArray[np.bool_]:
    """Whether every closed-loop pole of each candidate lies inside the unit circle, (m,)."""
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    ki_arr = np.broadcast_to(np.asarray(ki, dtype=float), kp.shape)
    a = filter_pole(p.dt, filter_tau_s)
    n = p.A.shape[0]
    cp, cv = p.C[0], p.C[1]
    m = kp.size
    A = np.zeros((m, n + 2, n + 2))
    kx = kp[:, None] * cp + (kd * (1 - a))[:, None] * cv
    A[:, :n, :n] = p.A - p.B[None, :, None] * kx[:, None, :]
    A[:, :n, n] = -p.B[None, :] * (kd * a)[:, None]
    A[:, :n, n + 1] = p.B[None, :] * ki_arr[:, None]
    A[:, n, :n] = (1 - a) * cv
    A[:, n, n] = a
    A[:, n + 1, :n] = -p.dt * cp
    A[:, n + 1, n + 1] = 1.0
    has_i = ki_arr > 0
    rho = np.empty(m)
    if (~has_i).any():
        rho[~has_i] = np.abs(np.linalg.eigvals(A[~has_i, : n + 1, : n + 1])).max(axis=1)
    if has_i.any():
        rho[has_i] = np.abs(np.linalg.eigvals(A[has_i])).max(axis=1)
    return rho < 1.0 - 1e-9


def phase_margins(
    p: DiscretePlant,
    kp: Array,
    kd: Array,
    *,
    ki: Array | float = 0.0,
    filter_tau_s: float = 0.0,
    omega: Array | None = None,
) -> tuple[Array, Array]:
    """Phase margin (deg) and gain-crossover frequency (rad/s) of every PD loop, each (m,).

    The loop ``kp Gy + kd F Gv + ki T/(z-1) Gy`` is evaluated on a log frequency grid up to
    Nyquist; where
    ``|L|`` crosses 1 more than once the smallest margin counts; without a crossover the
    margin is +inf. Valid for stable closed loops (check :func:`closed_loop_stable`).
    """
    if omega is None:
        omega = np.logspace(-3, np.log10(np.pi / p.dt * 0.999), 800)
    gy, gv = p.frequency_response(omega)
    z = np.exp(1j * omega * p.dt)
    a = filter_pole(p.dt, filter_tau_s)
    f = (1 - a) * z / (z - a)
    kp = np.asarray(kp, dtype=float)
    kd = np.asarray(kd, dtype=float)
    m = kp.size
    ki_arr = np.broadcast_to(np.asarray(ki, dtype=float), (m,))
    L = kp[:, None] * gy + kd[:, None] * (f * gv) + ki_arr[:, None] * (p.dt / (z - 1) * gy)
    lm = np.log(np.maximum(np.abs(L), 1e-300))
    above = lm >= 0.0
    rows, cols = np.nonzero(above[:, :-1] != above[:, 1:])
    # Only the crossings matter: interpolate L there (in log |L|) and read its angle; the
    # margin is taken modulo 360 deg, so the phase needs no unwrapping.
    l0, l1 = lm[rows, cols], lm[rows, cols + 1]
    frac = -l0 / np.where(l1 == l0, 1.0, l1 - l0)
    Lc = L[rows, cols] + frac * (L[rows, cols + 1] - L[rows, cols])
    pm_c = (np.degrees(np.angle(Lc)) + 360.0) % 360.0 - 180.0
    wc_c = omega[cols] + frac * (omega[cols + 1] - omega[cols])
    pm = np.full(m, np.inf)
    wc = np.full(m, np.nan)
    if rows.size:
        order = np.lexsort((pm_c, rows))
        first = np.unique(rows[order], return_index=True)[1]
        pick = order[first]
        pm[rows[pick]] = pm_c[pick]
        wc[rows[pick]] = wc_c[pick]
    return pm, wc
