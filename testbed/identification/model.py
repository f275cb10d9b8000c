"""First-order identification of the AR.Drone's closed-loop response, from arrays only.

The same functions fit a simulated flight (``testbed identify``) and a lab bag (``testbed
fit``): they take time series, never the simulator. Per axis the model is tum_ardrone's
(``DroneKalmanFilter.cpp``)::

    tau * dy/dt = gain * u(t - delay) - y

with ``u`` held between samples (zero-order hold). Axes, the command column that drives them
and the response they are measured on (see :func:`responses_from_state`):

    roll       u = cmd[:, 0] (linear.y)    y = -roll (rad): tilt to the left
    pitch      u = cmd[:, 1] (linear.x)    y = pitch (rad): nose down
    vz         u = cmd[:, 2] (linear.z)    y = vertical velocity (m/s)
    yaw_rate   u = cmd[:, 3] (angular.z)   y = body yaw rate (rad/s)
    vx_drag    u = sin(pitch)              y = forward velocity in the heading frame (m/s)

Reference values (:data:`REFERENCE`): tum_ardrone ``cfg/StateestimationParams.cfg``
c1..c8 = 0.58, 17.5, 7, 24, 25, 90, 0.8, 0.6 (angles in degrees there, SI here).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from scipy.signal import lfilter

from testbed.identification.kernels import sse_gain, sse_gain_fast, sse_many

FloatArray = NDArray[np.float64]

AXES = ("roll", "pitch", "vz", "yaw_rate", "vx_drag")


@dataclass(frozen=True)
class AxisReference:
    """tum_ardrone's identified constants for one axis (SI units)."""

    tau_s: float
    gain: float
    unit: str
    source: str


# tum_ardrone's control latency (50 to 200 ms), modelled there apart from the first-order lags.
TUM_CONTROL_LATENCY_S = 0.1

REFERENCE: Mapping[str, AxisReference] = {
    # c3 = 7 1/s; c4 = 24 deg per unit command clipped at +-0.5: 12 deg at full command.
    "roll": AxisReference(
        1.0 / 7.0, math.radians(12.0), "rad per unit command", "tum_ardrone c3, c4"
    ),
    "pitch": AxisReference(
        1.0 / 7.0, math.radians(12.0), "rad per unit command", "tum_ardrone c3, c4"
    ),
    # c7 = 0.8 1/s, c8 = 0.6 m/s per unit command.
    "vz": AxisReference(1.0 / 0.8, 0.6, "m/s per unit command", "tum_ardrone c7, c8"),
    # c5 = 25 1/s, c6 = 90 deg/s per unit command.
    "yaw_rate": AxisReference(
        1.0 / 25.0, math.radians(90.0), "rad/s per unit command", "tum_ardrone c5, c6"
    ),
    # c1 = 0.58 1/s, c2 = 17.5 m/s per unit horizontal thrust component.
    "vx_drag": AxisReference(1.0 / 0.58, 17.5, "m/s per unit sin(pitch)", "tum_ardrone c1, c2"),
}


@dataclass(frozen=True)
class FirstOrderFit:
    """A fitted first-order model.

    Attributes:
        tau_s: time constant, seconds.
        gain: steady-state response per unit input (units of y per unit u).
        delay_s: the input delay used (given, or fitted).
        rmse: root-mean-square residual, units of y.
        r2: coefficient of determination of the fit (1 = perfect).
        samples: samples used (after resampling to a uniform grid).
    """

    tau_s: float
    gain: float
    delay_s: float
    rmse: float
    r2: float
    samples: int

    def as_dict(self) -> dict[str, float]:
        """The fit as a flat dict."""
        return asdict(self)


class FitError(ValueError):
    """Series that cannot be fitted (too short, no excitation, mismatched shapes)."""


def _uniform(t_s: FloatArray, *series: FloatArray) -> tuple[float, list[FloatArray]]:
    dt = np.diff(t_s)
    if (dt <= 0).any():
        raise FitError("t_s: expected strictly increasing times")
    step = float(np.median(dt))
    if np.allclose(dt, step, rtol=1e-6, atol=1e-12):
        return step, list(series)
    grid = np.arange(t_s[0], t_s[-1] + 0.5 * step, step)
    # Zero-order hold for inputs would need 'previous' interpolation; linear is close
    # enough for the measured response and exact for inputs held over many samples.
    return step, [np.interp(grid, t_s, s) for s in series]


def _response(u: FloatArray, y0: float, a: float, n_delay: int) -> tuple[FloatArray, FloatArray]:
    """Unit-gain forced response and free response of the ZOH first-order model."""
    if n_delay:
        u = np.concatenate((np.full(n_delay, u[0]), u[:-n_delay]))
    forced = np.asarray(lfilter([0.0, 1.0 - a], [1.0, -a], u), dtype=float)
    free = y0 * a ** np.arange(len(u), dtype=float)
    return forced, free


def fit_first_order(
    t_s: ArrayLike,
    u: ArrayLike,
    y: ArrayLike,
    *,
    delay_s: float | None = 0.0,
    max_delay_s: float = 0.3,
    tau_bounds_s: tuple[float, float] = (0.005, 20.0),
) -> FirstOrderFit:
    """Least-squares fit of ``tau dy/dt = gain u(t - delay) - y`` with y(t0) = y[0].

    Args:
        t_s: (k,) sample times, strictly increasing (resampled to their median step if
            irregular).
        u: (k,) input (command), held between samples.
        y: (k,) measured response.
        delay_s: known input delay (e.g. the link latency); None fits it too, on the sample
            grid in [0, max_delay_s] (tum_ardrone models a separate control latency of
            about 100 ms; a response with motor lag looks like a short dead time plus a lag).
        max_delay_s: the largest delay tried when ``delay_s`` is None, seconds.
        tau_bounds_s: search interval for tau.

    The gain enters linearly and is solved in closed form for each tau; tau is found by a
    bounded search on log tau after a coarse grid (the error is not convex far from the optimum).
    """
    t = np.asarray(t_s, dtype=float)
    uu = np.asarray(u, dtype=float)
    yy = np.asarray(y, dtype=float)
    if not (t.shape == uu.shape == yy.shape) or t.ndim != 1:
        raise FitError(
            f"expected t_s, u, y of one equal length, got {t.shape}, {uu.shape}, {yy.shape}"
        )
    if len(t) < 10:
        raise FitError(f"expected at least 10 samples, got {len(t)}")
    if np.ptp(uu) == 0.0 and uu[0] == 0.0:
        raise FitError("u: the input is zero throughout; nothing excites the response")
    dt, (uu, yy) = _uniform(t, uu, yy)
    if delay_s is None:
        delays = range(0, max(1, round(max_delay_s / dt)) + 1)
        fits = [_fit_tau(uu, yy, dt, d, tau_bounds_s) for d in delays]
        best = min(range(len(fits)), key=lambda i: fits[i][0])
        sse, log_tau, gain = fits[best]
        n_delay = best
    else:
        n_delay = round(delay_s / dt)
        sse, log_tau, gain = _fit_tau(uu, yy, dt, n_delay, tau_bounds_s)
    var = float(((yy - yy.mean()) ** 2).sum())
    return FirstOrderFit(
        tau_s=math.exp(log_tau),
        gain=gain,
        delay_s=n_delay * dt,
        rmse=math.sqrt(sse / len(yy)),
        r2=1.0 - sse / var if var > 0 else float("nan"),
        samples=len(yy),
    )


def _sse_gain_reference(
    uu: FloatArray, yy: FloatArray, a: float, n_delay: int
) -> tuple[float, float]:
    """(sse, gain) of the best gain at pole ``a``, in numpy.

    The readable reference of the compiled :func:`testbed.identification.kernels.sse_gain`.
    """
    forced, free = _response(uu, float(yy[0]), a, n_delay)
    resid = yy - free
    denom = float(forced @ forced)
    gain = float(forced @ resid) / denom if denom > 0 else 0.0
    err = resid - gain * forced
    return float(err @ err), gain


# Coarse grid of log tau before the bounded search.
TAU_GRID_POINTS = 40


def _fit_tau(
    uu: FloatArray, yy: FloatArray, dt: float, n_delay: int, tau_bounds_s: tuple[float, float]
) -> tuple[float, float, float]:
    """(sse, log tau, gain) of the best fit at a fixed delay of ``n_delay`` samples.

    The costs come from the compiled kernels (one pass per trial tau, the coarse grid's
    taus side by side); the reported sse and gain from the two-pass :func:`kernels.sse_gain`.
    """
    uu = np.ascontiguousarray(uu, dtype=float)
    yy = np.ascontiguousarray(yy, dtype=float)

    def cost(log_tau: float) -> float:
        return sse_gain_fast(uu, yy, math.exp(-dt / math.exp(log_tau)), n_delay)[0]

    lo, hi = math.log(tau_bounds_s[0]), math.log(tau_bounds_s[1])
    grid = np.linspace(lo, hi, TAU_GRID_POINTS)
    costs = np.empty(len(grid))
    sse_many(uu, yy, np.exp(-dt / np.exp(grid)), n_delay, costs)
    best = int(np.argmin(costs))
    a_, b_ = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    res = minimize_scalar(cost, bounds=(a_, b_), method="bounded", options={"xatol": 1e-5})
    sse, gain = sse_gain(uu, yy, math.exp(-dt / math.exp(float(res.x))), n_delay)
    return sse, float(res.x), gain


def _fit_tau_numpy(
    uu: FloatArray, yy: FloatArray, dt: float, n_delay: int, tau_bounds_s: tuple[float, float]
) -> tuple[float, float, float]:
    """Run :func:`_fit_tau` with every cost from the numpy reference.

    The fit as first written (:func:`_sse_gain_reference` for every cost), kept for
    ``testbed bench fit``'s side-by-side figure and the tests.
    """

    def cost(log_tau: float) -> float:
        return _sse_gain_reference(uu, yy, math.exp(-dt / math.exp(log_tau)), n_delay)[0]

    lo, hi = math.log(tau_bounds_s[0]), math.log(tau_bounds_s[1])
    grid = np.linspace(lo, hi, TAU_GRID_POINTS)
    best = int(np.argmin([cost(g) for g in grid]))
    a_, b_ = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    res = minimize_scalar(cost, bounds=(a_, b_), method="bounded", options={"xatol": 1e-5})
    sse, gain = _sse_gain_reference(uu, yy, math.exp(-dt / math.exp(float(res.x))), n_delay)
    return sse, float(res.x), gain


def responses_from_state(
    euler_rad: ArrayLike, body_rates_rad_s: ArrayLike, velocity_m_s: ArrayLike
) -> dict[str, FloatArray]:
    """The measured response of each axis (see the module doc) from (k, 3) state series.

    Args:
        euler_rad: ZYX roll, pitch, yaw (k, 3), ENU/FLU (positive roll lowers the right side).
        body_rates_rad_s: (k, 3) body-frame angular velocity.
        velocity_m_s: (k, 3) world-frame velocity.
    """
    e = np.asarray(euler_rad, dtype=float)
    w = np.asarray(body_rates_rad_s, dtype=float)
    v = np.asarray(velocity_m_s, dtype=float)
    yaw = e[:, 2]
    v_fwd = np.cos(yaw) * v[:, 0] + np.sin(yaw) * v[:, 1]
    return {
        "roll": -e[:, 0],
        "pitch": e[:, 1],
        "vz": v[:, 2],
        "yaw_rate": w[:, 2],
        "vx_drag": v_fwd,
    }


def inputs_from_command(command: ArrayLike, euler_rad: ArrayLike) -> dict[str, FloatArray]:
    """The input of each axis: the command column, or sin(pitch) for the drag axis."""
    c = np.asarray(command, dtype=float)
    e = np.asarray(euler_rad, dtype=float)
    return {
        "roll": c[:, 0],
        "pitch": c[:, 1],
        "vz": c[:, 2],
        "yaw_rate": c[:, 3],
        "vx_drag": np.sin(e[:, 1]),
    }


def fit_axes(
    t_s: ArrayLike,
    inputs: Mapping[str, ArrayLike],
    responses: Mapping[str, ArrayLike],
    *,
    windows: Mapping[str, tuple[float, float]] | None = None,
    axes: Sequence[str] | None = None,
    delay_s: float | None = 0.0,
) -> dict[str, FirstOrderFit]:
    """Fit each of ``axes``.

    Fit each of ``axes`` (default: the axes of ``windows``, or else every axis present in
    both ``inputs`` and ``responses``).

    Args:
        t_s: (k,) times shared by all series.
        inputs: per axis, the (k,) input (command) series.
        responses: per axis, the (k,) measured response series.
        windows: per axis, the (start, end) time span to fit (default: everything).
        axes: the axes to fit; an axis without both series is then an error.
        delay_s: as for :func:`fit_first_order`.
    """
    t = np.asarray(t_s, dtype=float)
    out: dict[str, FirstOrderFit] = {}
    chosen = tuple(axes) if axes is not None else tuple(windows) if windows else AXES
    for axis in chosen:
        if axis not in inputs or axis not in responses:
            if axes is not None:
                raise FitError(f"axis {axis!r}: no input or response series given")
            continue
        sel = np.ones(len(t), dtype=bool)
        if windows and axis in windows:
            a, b = windows[axis]
            sel = (t >= a) & (t <= b)
        out[axis] = fit_first_order(
            t[sel], np.asarray(inputs[axis])[sel], np.asarray(responses[axis])[sel], delay_s=delay_s
        )
    return out


def compare_to_reference(
    fits: Mapping[str, FirstOrderFit],
    targets: Mapping[str, tuple[float, float]] | None = None,
) -> dict[str, dict[str, object]]:
    """Per axis: the fit beside tum_ardrone's reference (and the targets).

    Per axis: fitted tau, gain and delay, tum_ardrone's reference values beside them and the
    fitted / reference ratios; with ``targets`` ({axis: (tau_s, gain)}, e.g. the scenario's
    requested response) also those and the fitted / target ratios.
    """
    out: dict[str, dict[str, object]] = {}
    for axis, fit in fits.items():
        ref = REFERENCE[axis]
        row: dict[str, object] = {
            "tau_s": fit.tau_s,
            "gain": fit.gain,
            "delay_s": fit.delay_s,
            "reference": {
                "tau_s": ref.tau_s,
                "gain": ref.gain,
                "delay_s": TUM_CONTROL_LATENCY_S,
                "unit": ref.unit,
                "source": ref.source,
            },
            "tau_ratio": fit.tau_s / ref.tau_s,
            "gain_ratio": fit.gain / ref.gain,
            "rmse": fit.rmse,
            "r2": fit.r2,
        }
        if targets is not None and axis in targets:
            tau_t, gain_t = targets[axis]
            row["target"] = {"tau_s": tau_t, "gain": gain_t}
            row["tau_ratio_target"] = fit.tau_s / tau_t
            row["gain_ratio_target"] = fit.gain / gain_t
        out[axis] = row
    return out


def simulate_first_order(
    t_s: ArrayLike, u: ArrayLike, tau_s: float, gain: float, y0: float = 0.0, delay_s: float = 0.0
) -> FloatArray:
    """The model's response on a uniform time grid (for plots and tests)."""
    t = np.asarray(t_s, dtype=float)
    dt = float(np.median(np.diff(t)))
    forced, free = _response(
        np.asarray(u, dtype=float), y0, math.exp(-dt / tau_s), round(delay_s / dt)
    )
    return free + gain * forced
