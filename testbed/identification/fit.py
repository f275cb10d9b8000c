"""Fit the drone's response model from a bag: recorded commands and mocap poses, per axis.

The fit is the identification of :mod:`testbed.identification.model` (tum_ardrone's first-order
model per axis), run on series rebuilt from the bag:

- a uniform 2 ms grid over the span where commands were sent (poses interpolated);
- attitude (ZYX roll, pitch, yaw) from the pose quaternions, yaw unwrapped;
- world velocity and yaw rate by a Savitzky-Golay derivative of the poses (centred, so no lag);
- the command held from its send time (zero-order hold), delayed by the scenario's link latency.

Body rates are approximated by the Euler rates (the drone stays close to level), which is
what a lab's mocap gives. Segments of all-zero commands engage the firmware's hover (a
different closed loop): a flight for fitting should keep at least one component non-zero.

When the bag holds ardrone_autonomy take-off and land requests, the fit keeps to the span
where the drone flies under the commands: from its reaching the take-off altitude after the
first take-off request to the next land request (the firmware climbs and descends on its own
then, whatever the command says).

An axis is *identified* only if its command moved (standard deviation at least
``MIN_COMMAND_STD``, and at least ``MIN_EXCITED_S`` seconds away from zero) and its fit explains
the response (R^2 at least ``MIN_R2``); the others are reported with the reason and left out
of the ``[drone]`` fragment (the scenario's values stay).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from mocap.bags import BodyRecord
from scenarios import InputError
from testbed.identification.model import (
    FirstOrderFit,
    FitError,
    compare_to_reference,
    fit_first_order,
    inputs_from_command,
    responses_from_state,
)

FloatArray = NDArray[np.float64]

# Savitzky-Golay derivative: 5 samples (+-17 ms at 120 Hz), quadratic. A wider window smooths
# symmetrically in time and makes a fast response (yaw rate, tau 0.04 s) look faster than it is.
SG_WINDOW = 5
SG_ORDER = 2
FIT_STEP_S = 0.002
MAX_DELAY_S = 0.2
# Identifiability: a command (fraction of the firmware's limit) that barely moved, or moved for
# less than a few time constants of the slowest axis (vz, ~1.25 s), says nothing about tau.
MIN_COMMAND_STD = 0.05
EXCITED_ABOVE = 0.05
MIN_EXCITED_S = 2.0
MIN_R2 = 0.8
# The command column that excites each axis (drone order; drag is excited through pitch).
EXCITING_COLUMN = {"roll": 0, "pitch": 1, "vz": 2, "yaw_rate": 3, "vx_drag": 1}
# Reaching take-off altitude: within this of firmware.takeoff_altitude_m (m).
TAKEOFF_REACHED_TOL_M = 0.05


@dataclass(frozen=True)
class FitSeries:
    """One body's series on a uniform grid.

    Attributes:
        t_s: (k,) times, seconds.
        command: (k, 4) commands held (drone order, see ``mocap.bags.messages``).
        euler_rad: (k, 3) ZYX roll, pitch, yaw (yaw unwrapped).
        body_rates_rad_s: (k, 3) Euler-rate approximation of the body rates.
        velocity_m_s: (k, 3) ENU velocity.
    """

    t_s: FloatArray
    command: FloatArray
    euler_rad: FloatArray
    body_rates_rad_s: FloatArray
    velocity_m_s: FloatArray


def euler_from_quaternion(q: FloatArray) -> FloatArray:
    """(k, 4) ``(x, y, z, w)`` to (k, 3) ZYX roll, pitch, yaw, radians."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def flying_span(b: BodyRecord, takeoff_altitude_m: float) -> tuple[float, float] | None:
    """(start, end) s where the drone flies under its commands, from its recorded requests.

    Start: the first mocap capture after the first take-off request at which the drone is within
    ``TAKEOFF_REACHED_TOL_M`` of ``takeoff_altitude_m``; end: the first land request after that
    (inf if none). None when the bag has no take-off request for the body.
    """
    req = b.requests
    takeoffs = [t for t, k in zip(req.t_s.tolist(), req.kinds, strict=True) if k == "takeoff"]
    if not takeoffs:
        return None
    f = b.frames
    up = (f.capture_time_s >= takeoffs[0]) & (
        f.position_m[:, 2] >= takeoff_altitude_m - TAKEOFF_REACHED_TOL_M
    )
    start = float(f.capture_time_s[up].min()) if up.any() else takeoffs[0]
    lands = [t for t, k in zip(req.t_s.tolist(), req.kinds, strict=True) if k == "land"]
    end = min((t for t in lands if t > start), default=math.inf)
    return start, end


def series_from_record(
    b: BodyRecord,
    delay_s: float = 0.0,
    source: str = "<bag>",
    span_s: tuple[float, float] | None = None,
) -> FitSeries:
    """The fit's series of one body (see the module doc), within ``span_s`` (s) if given.

    InputError naming ``source`` (the bag) when there is too little.
    """
    f = b.frames
    if len(b.commands) < 2 or len(f) < 3 * SG_WINDOW:
        raise InputError(
            f"{source}: {b.body}: {len(b.commands)} commands and {len(f)} mocap frames; expected "
            f"commands on {b.topics.get('cmd_vel') or '/<body>/cmd_vel'} and at least "
            f"{3 * SG_WINDOW} poses to fit"
        )
    order = np.argsort(f.capture_time_s, kind="stable")
    tc = f.capture_time_s[order]
    keep = np.concatenate([[True], np.diff(tc) > 0])
    tc, pos, quat = tc[keep], f.position_m[order][keep], f.quaternion_xyzw[order][keep]
    period = float(np.median(np.diff(tc)))
    t_cmd = b.commands.t_s + delay_s
    t0, t1 = max(tc[0], t_cmd[0]), min(tc[-1], t_cmd[-1] + 0.5)
    if span_s is not None:
        t0, t1 = max(t0, span_s[0]), min(t1, span_s[1])
    if t1 - t0 < 3 * SG_WINDOW * period:
        raise InputError(
            f"{source}: {b.body}: commands and poses overlap for {t1 - t0:.2f} s; expected more"
        )
    # A grid finer than the stream: the command changes between mocap samples (48 Hz against
    # 120 Hz), and holding it to the next sample would make every response look early.
    grid = np.arange(t0, t1, FIT_STEP_S)

    def on_grid(samples: FloatArray) -> FloatArray:
        """(k, 3) stream samples at ``tc`` interpolated onto the grid, per column."""
        return np.stack([np.interp(grid, tc, samples[:, a]) for a in range(3)], axis=1)

    euler = euler_from_quaternion(quat)
    euler[:, 2] = np.unwrap(euler[:, 2])
    # Derivatives on the stream's own samples, then onto the grid.
    v_s = savgol_filter(pos, SG_WINDOW, SG_ORDER, deriv=1, delta=period, axis=0)
    r_s = savgol_filter(euler, SG_WINDOW, SG_ORDER, deriv=1, delta=period, axis=0)
    e, v, rates = on_grid(euler), on_grid(v_s), on_grid(r_s)
    idx = np.searchsorted(t_cmd, grid, side="right") - 1
    cmd = b.commands.values[np.clip(idx, 0, None)]
    cmd[idx < 0] = 0.0
    return FitSeries(grid, cmd, e, rates, v)


@dataclass(frozen=True)
class AxisFit:
    """A first-order fit with the input delay that fits best (the loop's latency)."""

    fit: FirstOrderFit
    delay_s: float


def _best_delay(t: FloatArray, u: FloatArray, y: FloatArray) -> AxisFit:
    """The fit over a scan of input delays (coarse 10 ms, then 2 ms): the best R^2 wins.

    The AR.Drone's loop has a latency (tum_ardrone: control 100 ms, 50 to 200) that a
    delay-free first order would fold into a longer time constant.
    """

    def at(d: float) -> AxisFit:
        return AxisFit(fit_first_order(t, u, y, delay_s=d), d)

    coarse = [at(d) for d in np.arange(0.0, MAX_DELAY_S + 1e-9, 0.01)]
    best = max(coarse, key=lambda a: a.fit.r2)
    fine = [
        at(d) for d in np.arange(max(best.delay_s - 0.008, 0.0), best.delay_s + 0.0081, FIT_STEP_S)
    ]
    return max([best, *fine], key=lambda a: a.fit.r2)


@dataclass(frozen=True)
class Excitation:
    """How much one axis's command moved.

    ``command_std`` (fraction of the firmware's limit) and ``excited_s``, seconds with
    ``|command| > EXCITED_ABOVE``.
    """

    command_std: float
    excited_s: float


def excitation(s: FitSeries) -> dict[str, Excitation]:
    """Per axis of :mod:`testbed.identification.model`: the excitation of its command column."""
    out: dict[str, Excitation] = {}
    for axis, col in EXCITING_COLUMN.items():
        c = s.command[:, col]
        out[axis] = Excitation(
            float(np.std(c)) if len(c) else 0.0,
            float(np.count_nonzero(np.abs(c) > EXCITED_ABOVE)) * FIT_STEP_S,
        )
    return out


@dataclass(frozen=True)
class Verdict:
    """Whether an axis is identified; ``reason`` says why not (None when it is)."""

    identified: bool
    reason: str | None


def judge_axes(exc: Mapping[str, Excitation], fits: Mapping[str, AxisFit]) -> dict[str, Verdict]:
    """Judge each axis: identified or not, and why.

    Per axis: identified only if excited enough (``MIN_COMMAND_STD``, ``MIN_EXCITED_S``)
    and fitted with R^2 >= ``MIN_R2``.
    """
    out: dict[str, Verdict] = {}
    for axis, e in exc.items():
        reason: str | None = None
        if e.command_std < MIN_COMMAND_STD:
            reason = f"command std {e.command_std:.3f} < {MIN_COMMAND_STD}"
        elif e.excited_s < MIN_EXCITED_S:
            reason = f"command beyond {EXCITED_ABOVE} for {e.excited_s:.2f} s < {MIN_EXCITED_S} s"
        elif axis not in fits:
            reason = "no fit (the response did not follow the command)"
        elif fits[axis].fit.r2 < MIN_R2:
            reason = f"fit r2 {fits[axis].fit.r2:.2f} < {MIN_R2}"
        elif not _usable(fits[axis].fit):
            f = fits[axis].fit
            reason = (
                f"fit not usable (tau {f.tau_s:.3g} s, gain {f.gain:.3g}, r2 {f.r2:.3g}); "
                "expected finite values, tau and gain above 0"
            )
        out[axis] = Verdict(reason is None, reason)
    return out


def _usable(fit: Any) -> bool:
    """Whether a fit's numbers can go into a scenario.

    Tau, gain, delay and r2 all finite, tau and gain above 0 (a NaN r2 compares False with
    every bound, so it is tested here).
    """
    values = (fit.tau_s, fit.gain, fit.delay_s, fit.r2)
    return all(math.isfinite(v) for v in values) and fit.tau_s > 0 and fit.gain > 0


def identified_fits(
    fits: Mapping[str, AxisFit], verdicts: Mapping[str, Verdict]
) -> dict[str, AxisFit]:
    """The fits of the identified axes only."""
    return {a: f for a, f in fits.items() if a in verdicts and verdicts[a].identified}


def fit_series(
    s: FitSeries, fit_delay: bool = True, on_axis: Callable[[str], None] | None = None
) -> dict[str, AxisFit]:
    """Fit every axis the flight excites.

    Every axis of :mod:`testbed.identification.model` that the flight excites (commands that
    barely moved, see :func:`excitation`, are not fitted).

    With ``fit_delay`` each axis also gets the input delay that fits best (else 0).
    ``on_axis`` is called with each axis's name once it is done (fitted or skipped), e.g. to
    advance a progress display.
    """
    inputs = inputs_from_command(s.command, s.euler_rad)
    responses = responses_from_state(s.euler_rad, s.body_rates_rad_s, s.velocity_m_s)
    exc = excitation(s)
    fits: dict[str, AxisFit] = {}
    for axis in inputs:
        e = exc.get(axis)
        skip = e is not None and (e.command_std < MIN_COMMAND_STD or e.excited_s < MIN_EXCITED_S)
        u, y = np.asarray(inputs[axis]), np.asarray(responses[axis])
        try:
            if not skip:
                fits[axis] = (
                    _best_delay(s.t_s, u, y)
                    if fit_delay
                    else AxisFit(fit_first_order(s.t_s, u, y), 0.0)
                )
        except FitError:
            pass  # an axis the flight did not excite
        finally:
            if on_axis is not None:
                on_axis(axis)
    return fits


def drone_fragment(axis_fits: Mapping[str, AxisFit]) -> dict[str, float]:
    """The ``[drone]`` keys the fits determine (tau in s, gains in the scenario's units).

    Roll and pitch share ``tilt_tau_s`` and ``euler_angle_max_deg`` (their mean); the drag
    axis gives ``linear_drag_per_s`` = 1 / tau.
    """
    fits = {a: f.fit for a, f in axis_fits.items()}
    out: dict[str, float] = {}
    tilt = [fits[a] for a in ("roll", "pitch") if a in fits]
    if tilt:
        out["tilt_tau_s"] = float(np.mean([f.tau_s for f in tilt]))
        out["euler_angle_max_deg"] = math.degrees(float(np.mean([f.gain for f in tilt])))
    if "yaw_rate" in fits:
        out["yaw_rate_tau_s"] = fits["yaw_rate"].tau_s
        out["control_yaw_deg_s"] = math.degrees(fits["yaw_rate"].gain)
    if "vz" in fits:
        out["vz_tau_s"] = fits["vz"].tau_s
        out["control_vz_max_m_s"] = fits["vz"].gain
    if "vx_drag" in fits:
        out["linear_drag_per_s"] = 1.0 / fits["vx_drag"].tau_s
    return out


def mean_fragment(fragments: list[dict[str, float]]) -> dict[str, float]:
    """Key-wise mean of several bodies' fragments (keys any body fitted)."""
    keys = sorted({k for f in fragments for k in f})
    return {k: float(np.mean([f[k] for f in fragments if k in f])) for k in keys}


def fit_summary(
    axis_fits: Mapping[str, AxisFit],
    verdicts: Mapping[str, Verdict] | None = None,
    exc: Mapping[str, Excitation] | None = None,
) -> dict[str, dict[str, Any]]:
    """Per axis: the fit beside tum_ardrone's reference (``compare_to_reference``), its delay.

    With ``verdicts`` also ``identified`` and ``reason`` for every judged axis (fitted or not),
    with ``exc`` its ``command_std`` and ``excited_s``.
    """
    out: dict[str, dict[str, Any]] = {
        k: dict(v)
        for k, v in compare_to_reference({a: f.fit for a, f in axis_fits.items()}).items()
    }
    for axis, f in axis_fits.items():
        out[axis]["delay_s"] = f.delay_s
    for axis, v in (verdicts or {}).items():
        row = out.setdefault(axis, {})
        row["identified"], row["reason"] = v.identified, v.reason
    for axis, e in (exc or {}).items():
        row = out.setdefault(axis, {})
        row["command_std"], row["excited_s"] = e.command_std, e.excited_s
    return out


def plot_fit(
    path: Path, body: str, s: FitSeries, fits: Mapping[str, AxisFit], start_s: float = 0.0
) -> None:
    """Measured responses against the fitted models, one panel per axis (PNG).

    Time on the axis is seconds from ``start_s`` (the bag's start, :attr:`Recorded.start_s`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.identification.model import simulate_first_order

    inputs = inputs_from_command(s.command, s.euler_rad)
    responses = responses_from_state(s.euler_rad, s.body_rates_rad_s, s.velocity_m_s)
    axes_fit = list(fits)
    fig, axes = plt.subplots(
        max(len(axes_fit), 1), 1, figsize=(8, 1.8 * max(len(axes_fit), 1) + 1), sharex=True
    )
    axes = np.atleast_1d(axes)
    for ax, axis in zip(axes, axes_fit, strict=False):
        f = fits[axis].fit
        y = responses[axis]
        model = simulate_first_order(
            s.t_s, inputs[axis], f.tau_s, f.gain, y0=float(y[0]), delay_s=fits[axis].delay_s
        )
        ax.plot(s.t_s - start_s, y, lw=1, label="measured")
        ax.plot(
            s.t_s - start_s, model, "--", lw=1, label=f"fit tau {f.tau_s:.3f} s, gain {f.gain:.3g}"
        )
        ax.set_ylabel(axis)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time from the bag's start (s)")
    axes[0].set_title(f"{body}: first-order fits from the bag")
    # Margins set for the figure's height (tight_layout would draw it once more to measure).
    height = fig.get_figheight()
    fig.subplots_adjust(
        left=0.12, right=0.98, top=1 - 0.4 / height, bottom=0.5 / height, hspace=0.3
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
