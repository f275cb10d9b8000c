"""Compiled (numba) filter bank: the arithmetic of :class:`mocap.filters.BodyFilter` for all bodies.

``[filter] backend = "compiled"``. One :func:`update_batch` call applies a whole batch of
frames (arrival order) to every body, one :func:`estimate_all` call predicts every body to
the current time. The bank's state lives in arrays the caller owns:

- ``x`` (n, d) states and ``P`` (n, d, d) covariances, ``d = 4 * order``; the state is
  ``[x, y, z, yaw, vx, vy, vz, yaw_rate(, ax, ay, az, yaw_acc)]``, ENU world frame, yaw
  about +z, derivative-major (axis ``a`` of derivative ``k`` at index ``a + 4 k``).
- ``clock`` (3, n) seconds: rows :data:`T_STATE`, :data:`T_ACCEPTED`, :data:`T_SEEN`
  (``-inf`` until set).
- ``count`` (7, n) int64: rows :data:`FRAMES`, :data:`LOST`, :data:`REJECTED`,
  :data:`STALE`, :data:`REINITS` (the :class:`mocap.filters.Estimate` counters, in that
  order), :data:`IN_ROW` (rejections in a row) and :data:`INITIALISED` (0 or 1).
- ``params`` (1-D float64, :func:`pack_params`): the resolved noise model.

The arithmetic is filterpy's (``KalmanFilter.predict`` with the exact continuous
white-noise F(dt) and Q(dt) over the actual interval, ``KalmanFilter.update`` in Joseph form,
S inverted explicitly), with two exact shortcuts: products with F skip its structural zeros
(F is block upper triangular: each derivative is a Taylor sum of the higher ones of the same
axis), and the update is computed after the gate, so a rejected frame never changes the
state (filterpy's path updates, then undoes). What differs from the filterpy path: the
rounding (sums in index order rather than BLAS's, ``dt^k`` by products; equal within 1e-9,
``tests/mocap/test_filter_compiled.py``), F(dt) and Q(dt) of the exact dt (the filterpy path
reuses those of a dt within 0.5 ns), a singular S rejects the frame (filterpy raises), and
re-initialisations are counted (``reinits``) but not logged.

``cache=True``: the machine code is kept next to this file and reused by later processes.
"""

from __future__ import annotations

import math
from math import factorial

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

AXES = 4  # x, y, z, yaw
DIM_Z = 4
DIM_OUT = 8  # the estimate's [x, y, z, yaw, vx, vy, vz, yaw_rate]
PI = math.pi
TWO_PI = 2.0 * math.pi

# clock rows
T_STATE = 0
T_ACCEPTED = 1
T_SEEN = 2
# count rows (the first five are the Estimate's counters, in its field order)
FRAMES = 0
LOST = 1
REJECTED = 2
STALE = 3
REINITS = 4
IN_ROW = 5
INITIALISED = 6
COUNT_ROWS = 7
ESTIMATE_COUNTERS = 5

# params layout: scalars, then q (4,), R (4, 4) row-major, p0 (d,), 1 / k! (m,), Q's factors (m, m)
P_RATE_HZ = 0
P_REINIT_AFTER_S = 1
P_GATE_CHI2 = 2
P_REINIT_AFTER_REJECTIONS = 3
P_Q = 4
P_R = P_Q + AXES
P_P0 = P_R + DIM_Z * DIM_Z


def pack_params(
    rate_hz: float,
    reinit_after_s: float,
    gate_chi2: float,
    reinit_after_rejections: int,
    q: FloatArray,
    R: FloatArray,
    p0: FloatArray,
) -> FloatArray:
    """The noise model as one float64 array (one argument per kernel call instead of seven).

    Args:
        rate_hz: the stream's nominal rate (lost frames are counted from gaps at it).
        reinit_after_s: a gap longer than this without an accepted frame re-initialises.
        gate_chi2: NIS threshold.
        reinit_after_rejections: rejections in a row after which the next frame re-acquires.
        q: (4,) spectral densities of the white noise on the highest derivative, per axis.
        R: (4, 4) measurement covariance (x, y, z in m^2, yaw in rad^2).
        p0: (d,) initial state variances.
    """
    p0 = np.asarray(p0, dtype=np.float64).ravel()
    m = p0.shape[0] // AXES
    # Constant factors of F and Q (see _propagate): 1 / k! (m,), 1 / ((m-1-i)! (m-1-j)! p) (m, m).
    f_coef = [1.0 / factorial(k) for k in range(m)]
    q_coef = [
        1.0 / (factorial(m - 1 - i) * factorial(m - 1 - j) * (2 * m - 1 - i - j))
        for i in range(m)
        for j in range(m)
    ]
    return np.concatenate(
        [
            [rate_hz, reinit_after_s, gate_chi2, float(reinit_after_rejections)],
            np.asarray(q, dtype=np.float64).reshape(AXES),
            np.asarray(R, dtype=np.float64).reshape(DIM_Z * DIM_Z),
            p0,
            f_coef,
            q_coef,
        ]
    )


def new_state(n: int, d: int) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
    """Fresh (x (n, d), P (n, d, d), clock (3, n), count (7, n)) for n uninitialised bodies."""
    x = np.full((n, d), np.nan)
    P = np.full((n, d, d), np.nan)
    clock = np.full((3, n), -np.inf)
    count = np.zeros((COUNT_ROWS, n), dtype=np.int64)
    return x, P, clock, count


@njit(cache=True)
def _wrap(a: float) -> float:  # pragma: no cover - compiled
    """One angle to [-pi, pi), as Python's float modulo (sign of the divisor) gives it."""
    return (a + PI) % TWO_PI - PI


@njit(cache=True)
def _propagate(
    x_in: FloatArray,
    P_in: FloatArray,
    dt: float,
    m: int,
    params: FloatArray,
    rows: int,
    x_out: FloatArray,
    P_out: FloatArray,
    fp: FloatArray,
    coef: FloatArray,
    dtp: FloatArray,
) -> None:  # pragma: no cover - compiled
    """``x_out = F x_in`` (d,) and the leading ``rows`` x ``rows`` of ``F P_in F^T + Q`` into P_out.

    ``F[a + 4 i, a + 4 j] = dt^(j-i) / (j-i)!`` for ``j >= i`` (zero elsewhere) and
    ``Q[a + 4 i, a + 4 j] = q_a dt^p / ((m-1-i)! (m-1-j)! p)`` with ``p = 2 m - 1 - i - j``.
    ``rows`` is a multiple of 4 (whole derivatives). ``x_out`` may not alias ``x_in``;
    ``P_out`` may alias ``P_in`` (``F P_in`` goes to ``fp`` first). Scratch: ``fp`` (d, d),
    ``coef`` (m,), ``dtp`` (2 m,).
    """
    d = AXES * m
    # Powers by products (libm's pow costs more than the rest of the step); the constant
    # factors 1 / k! and 1 / ((m-1-i)! (m-1-j)! p) come with the params.
    base = P_P0 + d
    dtp[0] = 1.0
    for k in range(1, 2 * m):
        dtp[k] = dtp[k - 1] * dt
    for k in range(m):
        coef[k] = dtp[k] * params[base + k]
    for i in range(m):
        for a in range(AXES):
            s = 0.0
            for j in range(i, m):
                s += coef[j - i] * x_in[a + AXES * j]
            x_out[a + AXES * i] = s
    # F P on the rows needed, then (F P) F^T on the columns needed; the innermost loops run
    # along rows (contiguous) and add the terms in the same order as a dot product would.
    mr = rows // AXES
    for i in range(mr):
        for a in range(AXES):
            r = a + AXES * i
            for c in range(d):
                fp[r, c] = 0.0
            for j in range(i, m):
                w = coef[j - i]
                src = a + AXES * j
                for c in range(d):
                    fp[r, c] += w * P_in[src, c]
    for r in range(rows):
        for i in range(mr):
            for a in range(AXES):
                P_out[r, a + AXES * i] = 0.0
            for j in range(i, m):
                w = coef[j - i]
                for a in range(AXES):
                    P_out[r, a + AXES * i] += fp[r, a + AXES * j] * w
    for i in range(mr):
        for j in range(mr):
            w = dtp[2 * m - 1 - i - j] * params[base + m + m * i + j]
            for a in range(AXES):
                P_out[a + AXES * i, a + AXES * j] += params[P_Q + a] * w


@njit(cache=True)
def _invert(a: FloatArray, out: FloatArray) -> bool:  # pragma: no cover - compiled
    """``out = a^-1`` of a small square matrix by Gauss-Jordan with partial pivoting.

    ``a`` is overwritten. Returns False (``out`` undefined) when it is singular, as LAPACK's
    getrf reports it.
    """
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for col in range(n):
        piv = col
        best = abs(a[col, col])
        for r in range(col + 1, n):
            v = abs(a[r, col])
            if v > best:
                best = v
                piv = r
        if best == 0.0:
            return False
        if piv != col:
            for j in range(n):
                t = a[col, j]
                a[col, j] = a[piv, j]
                a[piv, j] = t
                t = out[col, j]
                out[col, j] = out[piv, j]
                out[piv, j] = t
        inv_p = 1.0 / a[col, col]
        for j in range(n):
            a[col, j] *= inv_p
            out[col, j] *= inv_p
        for r in range(n):
            if r != col:
                f = a[r, col]
                if f != 0.0:
                    for j in range(n):
                        a[r, j] -= f * a[col, j]
                        out[r, j] -= f * out[col, j]
    return True


@njit(cache=True)
def _initialise(
    x: FloatArray, P: FloatArray, z: FloatArray, params: FloatArray
) -> None:  # pragma: no cover - compiled
    """One body's (d,) state on the measurement z (rates zero), P the initial diagonal."""
    d = x.shape[0]
    for i in range(d):
        x[i] = z[i] if i < DIM_Z else 0.0
        for j in range(d):
            P[i, j] = params[P_P0 + i] if i == j else 0.0


@njit(cache=True)
def _reacquire(
    x: FloatArray, P: FloatArray, z: FloatArray, params: FloatArray
) -> None:  # pragma: no cover - compiled
    """Position and yaw from z with R as their covariance; rates kept, widened by P0's."""
    d = x.shape[0]
    for i in range(DIM_Z):
        x[i] = z[i]
    x[3] = _wrap(z[3])
    for i in range(d):
        for j in range(d):
            if i < DIM_Z and j < DIM_Z:
                P[i, j] = params[P_R + DIM_Z * i + j]
            elif i < DIM_Z or j < DIM_Z:
                P[i, j] = 0.0
    for i in range(DIM_Z, d):
        P[i, i] += params[P_P0 + i]


@njit(cache=True)
def _gated_update(
    x: FloatArray,
    P: FloatArray,
    z: FloatArray,
    params: FloatArray,
    S: FloatArray,
    SI: FloatArray,
    K: FloatArray,
    KR: FloatArray,
    A: FloatArray,
    y: FloatArray,
) -> tuple[float, bool]:  # pragma: no cover - compiled
    """filterpy's ``KalmanFilter.update`` (Joseph form) on one body, if the gate passes.

    ``y = z - H x``, ``S = H P H^T + R``, NIS ``y^T S^-1 y``; above ``gate_chi2`` nothing
    changes. Else ``K = P H^T S^-1``, ``x += K y``, ``P = (I - K H) P (I - K H)^T + K R K^T``
    and the posterior yaw is wrapped. H selects x, y, z, yaw, so ``H x``, ``P H^T`` and
    ``H P H^T`` are slices, as filterpy's products with H give them exactly; ``K R K^T`` is
    ``(K R) K^T``. Scratch: S, SI (4, 4), K, KR (d, 4), A (d, d), y (4,). A singular S is
    rejected (NaN NIS).
    """
    d = x.shape[0]
    for i in range(DIM_Z):
        y[i] = z[i] - x[i]
        for j in range(DIM_Z):
            S[i, j] = P[i, j] + params[P_R + DIM_Z * i + j]
    if not _invert(S, SI):
        return np.nan, False
    nis = 0.0
    for i in range(DIM_Z):
        s = 0.0
        for j in range(DIM_Z):
            s += SI[i, j] * y[j]
        nis += y[i] * s
    if not nis <= params[P_GATE_CHI2]:
        return nis, False
    for r in range(d):
        for c in range(DIM_Z):
            s = 0.0
            for k in range(DIM_Z):
                s += P[r, k] * SI[k, c]
            K[r, c] = s
    for r in range(d):
        s = 0.0
        for k in range(DIM_Z):
            s += K[r, k] * y[k]
        x[r] += s
    # A = (I - K H) P, then P = A (I - K H)^T + (K R) K^T.
    for r in range(d):
        for c in range(d):
            s = 0.0
            for k in range(DIM_Z):
                s += K[r, k] * P[k, c]
            A[r, c] = P[r, c] - s
    for r in range(d):
        for c in range(DIM_Z):
            s = 0.0
            for k in range(DIM_Z):
                s += K[r, k] * params[P_R + DIM_Z * k + c]
            KR[r, c] = s
    for r in range(d):
        for c in range(d):
            s = 0.0
            t = 0.0
            for k in range(DIM_Z):
                s += A[r, k] * K[c, k]
                t += KR[r, k] * K[c, k]
            P[r, c] = (A[r, c] - s) + t
    x[3] = _wrap(x[3])
    return nis, True


@njit(cache=True)
def update_batch(
    x: FloatArray,
    P: FloatArray,
    clock: FloatArray,
    count: IntArray,
    params: FloatArray,
    body_index: IntArray,
    capture_time_s: FloatArray,
    position_m: FloatArray,
    quaternion_xyzw: FloatArray,
    nis_out: FloatArray,
    accepted_out: NDArray[np.bool_],
) -> int:  # pragma: no cover - compiled
    """Apply m frames in the given (arrival) order; returns how many were accepted (or < 0).

    Args:
        x: the bank's states (module docstring), updated in place.
        P: the bank's covariances, updated in place.
        clock: the bank's per-body times, updated in place.
        count: the bank's per-body counters, updated in place.
        params: :func:`pack_params`.
        body_index: (m,) int64 index of each frame's body into the state's rows.
        capture_time_s: (m,) capture times, seconds.
        position_m: (m, 3) ENU positions, metres.
        quaternion_xyzw: (m, 4) unit quaternions ``(x, y, z, w)``; yaw about +z (ZYX) is
            measured.
        nis_out: (m,) written: each frame's NIS (nan when it initialised, re-acquired or
            was stale).
        accepted_out: (m,) written: whether each frame was accepted.

    Per frame, as :meth:`mocap.filters.BodyFilter.process`: count it and the capture-time
    gap since the last newer frame; a frame not newer than the state is stale; the first
    frame, or one after ``reinit_after_s`` without an accepted frame, initialises; otherwise
    predict to its capture time, re-acquire after ``reinit_after_rejections`` rejections in a
    row, else unwrap the yaw next to the state's and apply the gated update.

    A body index outside the state's rows returns ``-1 - k`` (k: the first such frame)
    before any frame is applied.
    """
    d = x.shape[1]
    m = d // AXES
    # Checked first, so that a bad batch changes nothing (no bounds checks in compiled code).
    for k in range(body_index.shape[0]):
        if body_index[k] < 0 or body_index[k] >= x.shape[0]:
            return -1 - k
    rate = params[P_RATE_HZ]
    reinit_after = params[P_REINIT_AFTER_S]
    max_in_row = int(params[P_REINIT_AFTER_REJECTIONS])
    z = np.empty(DIM_Z)
    y = np.empty(DIM_Z)
    xp = np.empty(d)
    coef = np.empty(m)
    dtp = np.empty(2 * m)
    fp = np.empty((d, d))
    S = np.empty((DIM_Z, DIM_Z))
    SI = np.empty((DIM_Z, DIM_Z))
    K = np.empty((d, DIM_Z))
    KR = np.empty((d, DIM_Z))
    accepted = 0
    for k in range(body_index.shape[0]):
        b = body_index[k]
        t = capture_time_s[k]
        nis_out[k] = np.nan
        accepted_out[k] = False
        count[FRAMES, b] += 1
        if clock[T_SEEN, b] > -np.inf:
            # Python's round (half to even), as the filterpy path counts.
            gap = int(np.rint((t - clock[T_SEEN, b]) * rate)) - 1
            if gap > 0:
                count[LOST, b] += gap
        if t <= clock[T_STATE, b]:
            count[STALE, b] += 1
            continue
        clock[T_SEEN, b] = t
        qx = quaternion_xyzw[k, 0]
        qy = quaternion_xyzw[k, 1]
        qz = quaternion_xyzw[k, 2]
        qw = quaternion_xyzw[k, 3]
        z[0] = position_m[k, 0]
        z[1] = position_m[k, 1]
        z[2] = position_m[k, 2]
        z[3] = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        xb = x[b]
        Pb = P[b]
        if count[INITIALISED, b] == 0 or t - clock[T_ACCEPTED, b] > reinit_after:
            _initialise(xb, Pb, z, params)
            clock[T_STATE, b] = t
            clock[T_ACCEPTED, b] = t
            count[INITIALISED, b] = 1
            count[IN_ROW, b] = 0
            count[REINITS, b] += 1
            accepted_out[k] = True
            accepted += 1
            continue
        _propagate(xb, Pb, t - clock[T_STATE, b], m, params, d, xp, Pb, fp, coef, dtp)
        xb[:] = xp
        clock[T_STATE, b] = t
        if count[IN_ROW, b] >= max_in_row:
            _reacquire(xb, Pb, z, params)
            clock[T_ACCEPTED, b] = t
            count[IN_ROW, b] = 0
            count[REINITS, b] += 1
            accepted_out[k] = True
            accepted += 1
            continue
        # The yaw measurement unwrapped next to the state's, so the innovation is wrapped.
        z[3] = xb[3] + _wrap(z[3] - xb[3])
        nis, ok = _gated_update(xb, Pb, z, params, S, SI, K, KR, fp, y)
        nis_out[k] = nis
        if ok:
            clock[T_ACCEPTED, b] = t
            count[IN_ROW, b] = 0
            accepted_out[k] = True
            accepted += 1
        else:
            count[REJECTED, b] += 1
            count[IN_ROW, b] += 1
    return accepted


@njit(cache=True)
def estimate_all(
    t_now_s: float,
    x: FloatArray,
    P: FloatArray,
    clock: FloatArray,
    count: IntArray,
    params: FloatArray,
    x_out: FloatArray,
    P_out: FloatArray,
    age_out: FloatArray,
    valid_out: NDArray[np.bool_],
    counters_out: IntArray,
) -> None:  # pragma: no cover - compiled
    """Every body predicted to ``t_now_s`` (not before its state time); the state is unchanged.

    Writes x_out (n, d) (yaw wrapped to [-pi, pi); NaN where not initialised), P_out
    (n, 8, 8) the covariance of ``[x, y, z, yaw, vx, vy, vz, yaw_rate]``, age_out (n,)
    seconds since the last accepted capture (inf if none), valid_out (n,), counters_out
    (5, n) the first five rows of ``count``.
    """
    n = x.shape[0]
    d = x.shape[1]
    m = d // AXES
    fp = np.empty((d, d))
    coef = np.empty(m)
    dtp = np.empty(2 * m)
    for b in range(n):
        for r in range(ESTIMATE_COUNTERS):
            counters_out[r, b] = count[r, b]
        if count[INITIALISED, b] == 0:
            valid_out[b] = False
            age_out[b] = np.inf
            x_out[b, :] = np.nan
            P_out[b, :, :] = np.nan
            continue
        valid_out[b] = True
        dt = max(t_now_s - clock[T_STATE, b], 0.0)
        _propagate(x[b], P[b], dt, m, params, DIM_OUT, x_out[b], P_out[b], fp, coef, dtp)
        x_out[b, 3] = _wrap(x_out[b, 3])
        age_out[b] = t_now_s - clock[T_ACCEPTED, b]
