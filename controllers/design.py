"""From specifications (overshoot, settling, phase margin, command saturation) to PD gains.

Per axis, in two stages:

1. Pole placement on the continuous plant (no sampling, latency or derivative filter): the
   dominant closed-loop pair is put at ``zeta``, ``wn`` from the specification
   (``zeta = -ln(OS) / sqrt(pi^2 + ln(OS)^2)``, ``wn = 4 / (zeta Ts)`` for a 2 % band). For a
   double integrator this is the textbook ``kp = wn^2 / K``, ``kd = 2 zeta wn / K``; with the
   firmware's attitude lag the loop is third order and the third pole falls where it must.
2. The sampled, delayed loop with the runtime's derivative filter: thousands of (kp, kd)
   around the placement are simulated together (:mod:`controllers.batch`); among those that
   meet every specification the one whose settling time is nearest the specified one wins
   (the least aggressive gains that meet it), then the grid is refined around it.

Specifications that no PD meets raise :class:`InfeasibleSpecError` naming the one that fails
and the closest value that can be met with the others held.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.analysis import Prediction, predict
from controllers.batch import (
    Metrics,
    closed_loop_stable,
    phase_margins,
    simulate_steps,
    step_metrics,
)
from controllers.loop import Gains
from controllers.plant import (
    AXES,
    Array,
    Axis,
    AxisPlant,
    DiscretePlant,
    axis_plants,
    discretise,
    loop_latency_s,
)
from scenarios import InputError, Scenario
from scenarios.control import Spec

log = logging.getLogger(__name__)

OVERSHOOT_TOL_PCT = 1.0
SPEC_FIELDS = {
    "overshoot": "overshoot_pct",
    "settling": "settling_s",
    "pm": "phase_margin_deg",
    "sat": "saturation",
    "step": "step",
}


class InfeasibleSpecError(InputError):
    """No PD gains meet a specification; the message names it and the closest achievable."""


def spec_step(axis: Axis, spec: Spec) -> float:
    """The design step in plant units: metres for xy and z, radians for yaw (spec in degrees)."""
    return math.radians(spec.step) if axis == "yaw" else spec.step


def zeta_from_overshoot(overshoot_pct: float) -> float:
    """Damping ratio of a second-order system with that step overshoot (1 for none)."""
    if overshoot_pct <= 0:
        return 1.0
    lo = math.log(overshoot_pct / 100.0)
    return -lo / math.sqrt(math.pi**2 + lo**2)


def place_pd(plant: AxisPlant, zeta: float, wn: float) -> Gains:
    """kp, kd that put a closed-loop pole pair at ``-zeta wn +- j wn sqrt(1 - zeta^2)``.

    The loop is ``u = kp (r - y) - kd v`` on the continuous plant; its characteristic
    polynomial ``det(sI - A) + kp Ny(s) + kd Nv(s)`` is linear in the gains, so one complex
    root gives two real equations. ``zeta >= 1`` places a double real pole at ``-wn``.
    """
    n = plant.A.shape[0]
    s0 = complex(-zeta * wn, wn * math.sqrt(1 - zeta**2)) if zeta < 1.0 else complex(-wn, 0.0)
    resolvent = np.linalg.solve(s0 * np.eye(n) - plant.A, plant.B.astype(complex))
    den = np.linalg.det(s0 * np.eye(n) - plant.A)
    ny = den * (plant.C[0] @ resolvent)
    nv = den * (plant.C[1] @ resolvent)
    if zeta < 1.0:
        M = np.array([[ny.real, nv.real], [ny.imag, nv.imag]])
        rhs = -np.array([den.real, den.imag])
    else:
        # A double root: the polynomial and its derivative vanish; derivative by finite step.
        h = 1e-6 * max(wn, 1.0)
        s1 = s0 + h
        res1 = np.linalg.solve(s1 * np.eye(n) - plant.A, plant.B.astype(complex))
        den1 = np.linalg.det(s1 * np.eye(n) - plant.A)
        dny = (den1 * (plant.C[0] @ res1) - ny) / h
        dnv = (den1 * (plant.C[1] @ res1) - nv) / h
        dden = (den1 - den) / h
        M = np.array([[ny.real, nv.real], [dny.real, dnv.real]])
        rhs = -np.array([den.real, dden.real])
    kp, kd = np.linalg.solve(M, rhs)
    return Gains(float(kp), float(kd))


@dataclass(frozen=True)
class Candidates:
    """Evaluated candidates: gains (m,), their step metrics and phase margins (deg)."""

    kp: Array
    kd: Array
    metrics: Metrics
    pm_deg: Array

    def masks(self, spec: Spec) -> dict[str, np.ndarray]:
        """Which candidates meet each specification (stable ones only)."""
        m = self.metrics
        ok = m.stable
        with np.errstate(invalid="ignore"):
            return {
                "overshoot_pct": ok
                & (np.abs(m.overshoot_pct - spec.overshoot_pct) <= OVERSHOOT_TOL_PCT),
                "settling_s": ok & (m.settling_s <= spec.settling_s),
                "phase_margin_deg": ok & (self.pm_deg >= spec.phase_margin_deg),
                "saturation": ok & (m.peak_command <= spec.saturation + 1e-12),
            }


def evaluate(
    p: DiscretePlant,
    kp: Array,
    kd: Array,
    *,
    step: float,
    duration_s: float,
    ki: float = 0.0,
    filter_tau_s: float = 0.0,
) -> Candidates:
    """Step metrics and phase margins of every (kp[i], kd[i]) on the sampled, delayed plant."""
    kw = {"step": step, "duration_s": duration_s, "ki": ki, "filter_tau_s": filter_tau_s}
    metrics = _step_metrics(p, kp, kd, kw)
    with np.errstate(all="ignore"):
        pm, _wc = phase_margins(p, kp, kd, ki=ki, filter_tau_s=filter_tau_s)
    return Candidates(np.asarray(kp, float), np.asarray(kd, float), metrics, pm)


def _step_metrics(p: DiscretePlant, kp: Array, kd: Array, kw: dict[str, Any]) -> Metrics:
    """Step metrics of every candidate (NaN where the closed loop is unstable).

    ``kw``: ``step``, ``duration_s``, ``ki``, ``filter_tau_s`` as for :func:`evaluate`.
    """
    stable = closed_loop_stable(p, kp, kd, ki=kw["ki"], filter_tau_s=kw["filter_tau_s"])
    with np.errstate(all="ignore"):
        batch = simulate_steps(p, kp, kd, **kw)
        return step_metrics(batch, final=kw["step"], stable=stable)


def _concat(a: Candidates, b: Candidates) -> Candidates:
    ma, mb = a.metrics, b.metrics
    metrics = Metrics(
        *(np.concatenate([getattr(ma, f), getattr(mb, f)]) for f in Metrics.__dataclass_fields__)
    )
    return Candidates(
        np.concatenate([a.kp, b.kp]),
        np.concatenate([a.kd, b.kd]),
        metrics,
        np.concatenate([a.pm_deg, b.pm_deg]),
    )


def _overshoot(p: DiscretePlant, kp: Array, kd: Array, kw: dict[str, Any]) -> Array:
    """Overshoot (%) of each candidate; +inf where the closed loop is unstable."""
    os_pct = _step_metrics(p, kp, kd, kw).overshoot_pct
    return np.where(np.isfinite(os_pct), os_pct, np.inf)


def overshoot_curve(
    p: DiscretePlant,
    kp: Array,
    kd_scan: Array,
    target_pct: float,
    kw: dict[str, Any],
    iterations: int = 18,
) -> tuple[Array, Candidates]:
    """For every ``kp`` the smallest ``kd`` whose step overshoot is ``target_pct``.

    ``kd_scan`` (increasing, shape (k,)) brackets the crossing: the first scanned ``kd``
    below the target and the one before it, then a bisection, all ``kp`` at once. Returns
    kd (m,) (NaN where no ``kd`` in the scan reaches the target) and the scan's candidates.
    """
    KP, KD = np.meshgrid(kp, kd_scan, indexing="ij")
    scan = evaluate(p, KP.ravel(), KD.ravel(), **kw)
    os_all = scan.metrics.overshoot_pct
    os_scan = np.where(np.isfinite(os_all), os_all, np.inf).reshape(KP.shape)
    target = max(target_pct, 0.05)
    below = os_scan <= target
    has = below.any(axis=1)
    j = np.argmax(below, axis=1)
    hi = kd_scan[j]
    lo = np.where(j > 0, kd_scan[np.maximum(j - 1, 0)], 0.0)
    # Already below the target with the smallest scanned kd: bisect down towards kd = 0.
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        os_mid = _overshoot(p, kp, mid, kw)
        under = os_mid <= target
        hi = np.where(under, mid, hi)
        lo = np.where(under, lo, mid)
    kd = np.where(has, hi, np.nan)
    return kd, scan


def _pick(c: Candidates, spec: Spec) -> int | None:
    masks = c.masks(spec)
    ok = np.logical_and.reduce(list(masks.values()))
    if not ok.any():
        return None
    ts = c.metrics.settling_s
    cost = np.abs(ts - spec.settling_s) / spec.settling_s + 0.05 * np.abs(
        c.metrics.overshoot_pct - spec.overshoot_pct
    )
    cost = np.where(ok, cost, np.inf)
    return int(np.argmin(cost))


_LABELS = {
    "overshoot_pct": ("overshoot", "%"),
    "settling_s": ("settling time", "s"),
    "phase_margin_deg": ("phase margin", "deg"),
    "saturation": ("saturation", "(|command| peak)"),
}


def _refusal(axis: Axis, spec: Spec, c: Candidates, source: str) -> InfeasibleSpecError:
    masks = c.masks(spec)
    m = c.metrics
    for name in ("settling_s", "overshoot_pct", "phase_margin_deg", "saturation"):
        others = np.logical_and.reduce([v for k, v in masks.items() if k != name])
        if not others.any():
            continue
        label, unit = _LABELS[name]
        if name == "settling_s":
            best = float(np.nanmin(np.where(others, m.settling_s, np.nan)))
            closest = f"the fastest that meets the others is {best:.2f} s"
        elif name == "overshoot_pct":
            vals = np.where(others, m.overshoot_pct, np.nan)
            best = float(vals[np.nanargmin(np.abs(vals - spec.overshoot_pct))])
            closest = f"the closest that meets the others is {best:.1f} %"
        elif name == "phase_margin_deg":
            best = float(np.nanmax(np.where(others, c.pm_deg, np.nan)))
            closest = f"the largest that meets the others is {best:.1f} deg"
        else:
            best = float(np.nanmin(np.where(others, m.peak_command, np.nan)))
            closest = f"meeting the others needs a peak command of {best:.2f}"
        value = getattr(spec, name)
        return InfeasibleSpecError(
            f"{source}: controller.spec_{axis}.{name}: {label} {value:g} {unit} cannot be met by "
            f"any PD on this plant; {closest}"
        )
    met = [k for k, v in masks.items() if v.any()]
    return InfeasibleSpecError(
        f"{source}: controller.spec_{axis}: no PD meets these specifications together "
        f"(each alone is met only for {', '.join(met) or 'none'}); expected looser specifications"
    )


@dataclass(frozen=True)
class AxisDesign:
    """The designed gains of one axis, the placement they started from, and the prediction."""

    axis: Axis
    spec: Spec
    gains: Gains
    placement: Gains
    prediction: Prediction
    evaluated: int
    plant: DiscretePlant = field(repr=False)

    def as_dict(self) -> dict[str, Any]:
        """The design as a flat dict: gains, pole-placement start, spec, candidates evaluated."""
        return {
            "kp": self.gains.kp,
            "kd": self.gains.kd,
            "ki": self.gains.ki,
            "derivative_filter_tau_s": self.gains.filter_tau_s,
            "placement_kp": self.placement.kp,
            "placement_kd": self.placement.kd,
            "spec": self.spec.model_dump(),
            "candidates_evaluated": self.evaluated,
        }


def design_axis(
    axis: Axis,
    plant: AxisPlant,
    dplant: DiscretePlant,
    spec: Spec,
    *,
    ki: float = 0.0,
    filter_tau_s: float = 0.0,
    source: str = "<scenario>",
) -> AxisDesign:
    """Design kp, kd for one axis to ``spec``; raise :class:`InfeasibleSpecError` if no PD can."""
    step = spec_step(axis, spec)
    zeta = zeta_from_overshoot(spec.overshoot_pct)
    wn = 4.0 / (zeta * spec.settling_s)
    start = place_pd(plant, zeta, wn)
    kp0 = start.kp if start.kp > 0 else 1.0
    kd0 = start.kd if start.kd > 0 else 0.3 * kp0
    duration = max(3.0 * spec.settling_s, spec.settling_s + 8.0)
    kw: dict[str, Any] = {
        "step": step,
        "duration_s": duration,
        "ki": ki,
        "filter_tau_s": filter_tau_s,
    }
    kd_scan = kd0 * np.logspace(-2.0, 1.5, 28)
    kp = kp0 * np.logspace(-1.5, 1.5, 48)
    kd, seen = overshoot_curve(dplant, kp, kd_scan, spec.overshoot_pct, kw)
    evaluated = seen.kp.size
    chosen: tuple[float, float] | None = None
    for span in (None, 1.15, 1.02):
        if span is not None:
            assert chosen is not None
            kp = chosen[0] * np.linspace(1 / span, span, 31)
            kd, _ = overshoot_curve(dplant, kp, kd_scan, spec.overshoot_pct, kw)
        keep = np.isfinite(kd)
        curve = evaluate(dplant, kp[keep], kd[keep], **kw)
        evaluated += int(keep.sum())
        seen = _concat(seen, curve)
        i = _pick(curve, spec)
        if i is None:
            if chosen is None:
                raise _refusal(axis, spec, seen, source)
            break
        chosen = (float(curve.kp[i]), float(curve.kd[i]))
    assert chosen is not None
    gains = Gains(chosen[0], chosen[1], ki, filter_tau_s)
    prediction = predict(dplant, gains, step, duration)
    log.info("designed %s: kp %.4g kd %.4g (%d candidates)", axis, gains.kp, gains.kd, evaluated)
    return AxisDesign(axis, spec, gains, start, prediction, evaluated, dplant)


@dataclass(frozen=True)
class Design:
    """Gains for every axis of one scenario, at ``rate_hz`` with ``latency_s`` modelled."""

    axes: dict[Axis, AxisDesign]
    rate_hz: int
    latency_s: float

    def overrides(self) -> dict[str, float]:
        """Dotted scenario keys with the designed gains (for ``scenarios.with_overrides``)."""
        out: dict[str, float] = {}
        for axis, d in self.axes.items():
            out[f"controller.kp_{axis}"] = round(d.gains.kp, 6)
            out[f"controller.kd_{axis}"] = round(d.gains.kd, 6)
        return out

    def as_dict(self) -> dict[str, Any]:
        """The rate, latency and every axis's design as a dict (for the run folder)."""
        return {
            "rate_hz": self.rate_hz,
            "latency_s": self.latency_s,
            **{axis: d.as_dict() for axis, d in self.axes.items()},
        }

    def predicted(self) -> dict[str, Any]:
        """Every axis's predicted step response as a dict."""
        return {axis: d.prediction.as_dict() for axis, d in self.axes.items()}


def scenario_specs(s: Scenario) -> dict[Axis, Spec]:
    """The scenario's requested step response per axis (``xy``, ``z``, ``yaw``)."""
    c = s.controller
    return {"xy": c.spec_xy, "z": c.spec_z, "yaw": c.spec_yaw}


def discrete_plants(s: Scenario) -> dict[Axis, DiscretePlant]:
    """The three plants sampled at ``controller.rate_hz`` with the loop latency."""
    latency = loop_latency_s(s)
    return {
        axis: discretise(p, s.controller.rate_hz, latency) for axis, p in axis_plants(s).items()
    }


def design_scenario(
    s: Scenario, source: str = "<scenario>", axes: tuple[Axis, ...] = AXES
) -> Design:
    """Design every axis of ``s`` from its ``[controller]`` specs, keeping its ``ki`` and filter."""
    plants = axis_plants(s)
    dplants = discrete_plants(s)
    specs = scenario_specs(s)
    c = s.controller
    ki = {"xy": c.ki_xy, "z": c.ki_z, "yaw": 0.0}
    out = {
        axis: design_axis(
            axis,
            plants[axis],
            dplants[axis],
            specs[axis],
            ki=ki[axis],
            filter_tau_s=c.derivative_filter_tau_s,
            source=source,
        )
        for axis in axes
    }
    return Design(out, c.rate_hz, loop_latency_s(s))
