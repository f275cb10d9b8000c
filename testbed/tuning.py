"""Gain tuning: design from specs, fly step responses in the full simulated loop, sweep gains.

The full loop of one flight (one drone, :class:`testbed.drone.LabWorld`, physics rate)::

    mocap tick:    true pose -> MocapEmulator.capture (noise, latency, losses)
    control tick:  arrived frames -> FilterBank -> estimate -> PositionController -> send_command

With ``[mocap] enabled = false`` the controller reads the true state instead. The drone
starts hovering at the start point, holds it for ``HOLD_S`` (the filter initialises), then
the waypoint steps by 1 m east (lateral) or 0.5 m up (vertical); the response is the true
position relative to the start, measured with ``control.step_info``.

A sweep flies a grid of (kp, kd) around the design, each candidate in its own world, the
candidates spread over worker processes; the linear predictions of all candidates come from
one batched numpy evaluation (:func:`controllers.design.evaluate`).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import control
import numpy as np

from controllers import Design, PDGains, PositionController
from controllers.design import evaluate, spec_step
from controllers.plant import Array, Axis
from mocap import FilterBank, MocapEmulator, mocap_rng
from scenarios import Scenario
from testbed.drone import LabWorld

log = logging.getLogger(__name__)

HOLD_S = 1.0
START_M = (-0.5, 0.0, 0.8)
FLOWN_AXES: tuple[Axis, ...] = ("xy", "z")
# Independent random stream for the tuning flights' mocap (testbed.drone uses 3001).
STREAM_TUNE_MOCAP = 5001


@dataclass(frozen=True)
class Flight:
    """One step-response flight: the axis, the gains of that axis, the step and its length."""

    axis: Axis
    kp: float
    kd: float
    step: float
    duration_s: float
    label: str = ""


@dataclass(frozen=True)
class FlownStep:
    """A flown step: time after the step (N,) s, response (N,) in m, commands (N, 4).

    ``metrics`` are ``control.step_info``'s figures (``Overshoot`` in %, times in s);
    ``crashed`` is the crash reason, empty if none; ``cpu_s`` the flight's CPU time.
    """

    flight: Flight
    t: Array
    y: Array
    command: Array
    metrics: dict[str, float]
    crashed: str
    cpu_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        m = self.metrics
        return {
            "overshoot_pct": m.get("Overshoot", math.nan),
            "settling_s": m.get("SettlingTime", math.nan),
            "rise_s": m.get("RiseTime", math.nan),
            "peak_time_s": m.get("PeakTime", math.nan),
            "final_error": float(self.flight.step - self.y[-20:].mean())
            if self.y.size
            else math.nan,
            "peak_command": float(np.abs(self.command).max()) if self.command.size else math.nan,
            "crashed": self.crashed,
        }


def flight_gains(s: Scenario, flight: Flight) -> PDGains:
    """The scenario's gains with the flown axis's kp, kd replaced."""
    g = PDGains.from_scenario(s)
    if flight.axis == "xy":
        return replace(g, kp_xy=flight.kp, kd_xy=flight.kd)
    if flight.axis == "z":
        return replace(g, kp_z=flight.kp, kd_z=flight.kd)
    return replace(g, kp_yaw=flight.kp, kd_yaw=flight.kd)


def _step_vector(flight: Flight) -> Array:
    out = np.zeros(3)
    out[0 if flight.axis == "xy" else 2] = flight.step
    return out


def fly_step(s: Scenario, flight: Flight) -> FlownStep:
    """Fly one step response in the full loop (PyBullet, firmware, link, mocap, filter)."""
    cpu0 = time.process_time()
    name = s.uavs_by_rank()[0].name
    start = np.array([START_M])
    target = start + _step_vector(flight)
    gains = flight_gains(s, flight)
    ctl = PositionController(gains, 1, s.controller.rate_hz)
    use_mocap = s.mocap.enabled
    emu = bank = None
    if use_mocap:
        emu = MocapEmulator(
            s.mocap, [name], s.world.capture_volume, mocap_rng(s.seed, STREAM_TUNE_MOCAP)
        )
        bank = FilterBank.from_scenario(s, bodies=[name])
    axis_index = 0 if flight.axis == "xy" else 2
    times: list[float] = []
    ys: list[float] = []
    cmds: list[Array] = []
    crashed = ""
    with LabWorld.create(s, [name], initial_positions=start, airborne=True) as w:
        end = HOLD_S + flight.duration_s
        while w.t_s < end - 1e-9 and not crashed:
            t = w.t_s
            if emu is not None and w.is_tick("mocap"):
                st = w.state()
                emu.capture(t, st.position_m, st.quaternion_xyzw)
            if w.is_tick("control"):
                waypoint = target if t >= HOLD_S - 1e-9 else start
                cmd = _control(ctl, w, emu, bank, t, waypoint)
                w.send_command(cmd)
                if t >= HOLD_S - 1e-9:
                    times.append(t - HOLD_S)
                    ys.append(float(w.state().position_m[0, axis_index] - start[0, axis_index]))
                    cmds.append(cmd[0].copy())
            events = w.step()
            if events:
                crashed = events[0].reason
    t_arr, y_arr = np.asarray(times), np.asarray(ys)
    metrics = _metrics(t_arr, y_arr, flight.step) if not crashed else {}
    cpu = time.process_time() - cpu0
    return FlownStep(flight, t_arr, y_arr, np.asarray(cmds).reshape(-1, 4), metrics, crashed, cpu)


def _control(
    ctl: PositionController,
    w: LabWorld,
    emu: MocapEmulator | None,
    bank: FilterBank | None,
    t: float,
    waypoint: Array,
) -> Array:
    if emu is None or bank is None:
        st = w.state()
        return ctl.command(
            t, st.position_m, st.velocity_m_s, st.yaw_rad, st.body_rates_rad_s[:, 2], waypoint
        )
    bank.update(emu.arrived(t))
    est = bank.estimate(t)
    if not est.valid.all():
        # No accepted frame yet: zero commands keep the firmware hovering.
        return np.zeros((1, 4))
    return ctl.command(
        t, est.position_m, est.velocity_m_s, est.yaw_rad, est.yaw_rate_rad_s, waypoint
    )


def _metrics(t: Array, y: Array, step: float) -> dict[str, float]:
    if t.size < 2:
        return {}
    info = control.step_info(y, timepts=t, final_output=step)
    return {k: float(v) for k, v in info.items()}


def design_flights(s: Scenario, design: Design, axes: Iterable[Axis] = FLOWN_AXES) -> list[Flight]:
    """The design's step flights, one per flown axis, as long as its predicted step response."""
    out = []
    for axis in axes:
        d = design.axes[axis]
        out.append(
            Flight(
                axis,
                d.gains.kp,
                d.gains.kd,
                spec_step(axis, d.spec),
                float(d.prediction.t[-1]),
                "design",
            )
        )
    return out


def sweep_flights(
    design: Design, factors: Array, axes: Iterable[Axis] = FLOWN_AXES
) -> list[Flight]:
    """A grid of ``kp * f1, kd * f2`` for every pair of ``factors`` (k,), per flown axis."""
    out = []
    for axis in axes:
        d = design.axes[axis]
        step = spec_step(axis, d.spec)
        duration = float(d.prediction.t[-1])
        for fp in factors:
            for fd in factors:
                out.append(
                    Flight(
                        axis,
                        d.gains.kp * float(fp),
                        d.gains.kd * float(fd),
                        step,
                        duration,
                        f"kp x{fp:.3g} kd x{fd:.3g}",
                    )
                )
    return out


def predict_flights(design: Design, flights: list[Flight]) -> list[dict[str, Any]]:
    """Linear predictions of every flight, batched per axis (one numpy evaluation each)."""
    rows: list[dict[str, Any]] = [{} for _ in flights]
    for axis in {f.axis for f in flights}:
        idx = [i for i, f in enumerate(flights) if f.axis == axis]
        d = design.axes[axis]
        kp = np.array([flights[i].kp for i in idx])
        kd = np.array([flights[i].kd for i in idx])
        c = evaluate(
            d.plant,
            kp,
            kd,
            step=flights[idx[0]].step,
            duration_s=flights[idx[0]].duration_s,
            ki=d.gains.ki,
            filter_tau_s=d.gains.filter_tau_s,
        )
        for j, i in enumerate(idx):
            rows[i] = {**c.metrics.row(j), "phase_margin_deg": float(c.pm_deg[j])}
    return rows


def _fly_job(job: tuple[Scenario, Flight]) -> FlownStep:
    return fly_step(*job)


def _warm(_: int) -> int:
    return 0


def fly_many(
    s: Scenario,
    flights: list[Flight],
    workers: int,
    on_done: Callable[[int], None] | None = None,
    pool: ProcessPoolExecutor | None = None,
) -> list[FlownStep]:
    """Fly every flight, in ``workers`` processes (1: in this process), in the given order.

    ``pool``: an already started pool (:func:`make_pool`) to use instead of a new one.
    """
    jobs = [(s, f) for f in flights]
    if workers <= 1 and pool is None:
        out = []
        for job in jobs:
            out.append(_fly_job(job))
            if on_done is not None:
                on_done(1)
        return out
    own = pool is None
    executor = make_pool(workers) if pool is None else pool
    try:
        out = []
        for r in executor.map(_fly_job, jobs, chunksize=1):
            out.append(r)
            if on_done is not None:
                on_done(1)
        return out
    finally:
        if own:
            executor.shutdown()


def make_pool(workers: int) -> ProcessPoolExecutor:
    """A process pool with its workers started (spawned: no PyBullet state is inherited)."""
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    list(pool.map(_warm, range(workers)))
    return pool


def acceptance(design: Design, flown: dict[Axis, FlownStep]) -> dict[str, Any]:
    """The issue's bounds: overshoot within 5 points of the spec, settling within 25 % of the prediction."""
    out: dict[str, Any] = {}
    for axis, fl in flown.items():
        d = design.axes[axis]
        sim = fl.summary()
        pred = d.prediction.as_dict()
        os_err = abs(sim["overshoot_pct"] - d.spec.overshoot_pct)
        ts_rel = abs(sim["settling_s"] - pred["settling_s"]) / pred["settling_s"]
        out[axis] = {
            "overshoot_error_points": os_err,
            "settling_relative_error": ts_rel,
            "overshoot_ok": bool(os_err <= 5.0),
            "settling_ok": bool(ts_rel <= 0.25),
        }
    out["passed"] = all(v["overshoot_ok"] and v["settling_ok"] for v in out.values())
    return out
