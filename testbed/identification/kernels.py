"""Compiled (numba) least-squares cost of the first-order model, one pass over the series.

The fit of :mod:`testbed.identification.model` evaluates, for many trial time constants and
input delays, the best gain and the residual of ``tau dy/dt = gain u(t - delay) - y`` on a
series of tens of thousands of samples. Written with numpy (``lfilter``, ``a ** arange``, three
dot products, two temporaries), one evaluation costs a few milliseconds; these kernels run the
same recursion and sums in one loop without temporaries. The readable reference is
``model._response`` with the numpy sums of ``model._sse_gain_reference``;
``tests/testbed/test_fit_kernels.py`` checks the kernels against it.

Model, exact zero-order hold with pole ``a = exp(-dt / tau)``::

    forced[0] = 0,  forced[k] = a forced[k-1] + (1 - a) u_d[k-1]     (unit-gain forced response)
    free[k] = y[0] a**k                                               (free response)
    u_d[k] = u[0] for k < n_delay, else u[k - n_delay]                (delayed input, held)

For a gain g the residual is ``y - free - g forced``; the least-squares gain is
``sum(forced r) / sum(forced forced)`` with ``r = y - free``.
``cache=True``: the machine code is kept next to this file and reused by later processes.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# Below this the free response is zero to double precision; stopping the power there keeps it
# out of subnormal numbers (each costs ~100 cycles on x86).
_TINY = 1e-300


@njit(cache=True)
def sse_gain_fast(
    u: FloatArray, y: FloatArray, a: float, n_delay: int
) -> tuple[float, float]:  # pragma: no cover - compiled
    """(sse, gain) of the best gain in one pass, ``sse = S_rr - S_fr**2 / S_ff``.

    For comparing trial time constants in a search (its rounding is ~1e-16 of ``S_rr``, far
    below the differences the search resolves); :func:`sse_gain` gives the residual summed
    directly, for the reported fit.

    Args:
        u: (k,) input on a uniform grid.
        y: (k,) measured response on the same grid.
        a: pole ``exp(-dt / tau)`` in (0, 1).
        n_delay: input delay in samples (>= 0).

    Returns:
        (sum of squared residuals, least-squares gain); gain 0 when the forced response is 0.
    """
    n = u.shape[0]
    b = 1.0 - a
    y0 = y[0]
    f = 0.0
    p = 1.0
    sff = 0.0
    sfr = 0.0
    srr = 0.0
    for k in range(n):
        r = y[k] - y0 * p
        sff += f * f
        sfr += f * r
        srr += r * r
        f = a * f + b * (u[0] if k < n_delay else u[k - n_delay])
        p = p * a if p > _TINY else 0.0
    if sff > 0.0:
        g = sfr / sff
        return max(srr - sfr * g, 0.0), g
    return srr, 0.0


@njit(cache=True)
def sse_gain(
    u: FloatArray, y: FloatArray, a: float, n_delay: int
) -> tuple[float, float]:  # pragma: no cover - compiled
    """(sse, gain) as :func:`sse_gain_fast`, the residual summed directly (a second pass).

    Args:
        u: (k,) input on a uniform grid.
        y: (k,) measured response on the same grid.
        a: pole ``exp(-dt / tau)`` in (0, 1).
        n_delay: input delay in samples (>= 0).

    Returns:
        (sum of squared residuals, least-squares gain).
    """
    n = u.shape[0]
    b = 1.0 - a
    y0 = y[0]
    f = 0.0
    p = 1.0
    sff = 0.0
    sfr = 0.0
    for k in range(n):
        r = y[k] - y0 * p
        sff += f * f
        sfr += f * r
        f = a * f + b * (u[0] if k < n_delay else u[k - n_delay])
        p = p * a if p > _TINY else 0.0
    g = sfr / sff if sff > 0.0 else 0.0
    f = 0.0
    p = 1.0
    sse = 0.0
    for k in range(n):
        e = y[k] - y0 * p - g * f
        sse += e * e
        f = a * f + b * (u[0] if k < n_delay else u[k - n_delay])
        p = p * a if p > _TINY else 0.0
    return sse, g


@njit(cache=True)
def sse_many(
    u: FloatArray, y: FloatArray, poles: FloatArray, n_delay: int, out: FloatArray
) -> None:  # pragma: no cover - compiled
    """:func:`sse_gain_fast`'s sse for several poles at once, into ``out`` (p,).

    The recursions of different poles are independent, so one pass over the series runs them
    side by side (the processor overlaps them) instead of one after the other.

    Args:
        u: (k,) input on a uniform grid.
        y: (k,) measured response.
        poles: (p,) poles ``exp(-dt / tau)``.
        n_delay: input delay in samples (>= 0).
        out: (p,) written with the sums of squared residuals.
    """
    m = poles.shape[0]
    n = u.shape[0]
    y0 = y[0]
    f = np.zeros(m)
    pw = np.ones(m)
    sff = np.zeros(m)
    sfr = np.zeros(m)
    srr = np.zeros(m)
    for k in range(n):
        uk = u[0] if k < n_delay else u[k - n_delay]
        yk = y[k]
        for j in range(m):
            a = poles[j]
            r = yk - y0 * pw[j]
            fj = f[j]
            sff[j] += fj * fj
            sfr[j] += fj * r
            srr[j] += r * r
            f[j] = a * fj + (1.0 - a) * uk
            pw[j] = pw[j] * a if pw[j] > _TINY else 0.0
    for j in range(m):
        if sff[j] > 0.0:
            out[j] = max(srr[j] - sfr[j] * sfr[j] / sff[j], 0.0)
        else:
            out[j] = srr[j]
