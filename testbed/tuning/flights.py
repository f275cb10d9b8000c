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

``testbed tune`` starts its worker pool first (:func:`make_pool`, forked so the workers
inherit this process's imports), designs the axes side by side in it
(:func:`design_in_pool`), then flies the design's flights and the sweep as one stream of jobs
(:func:`fly_plan`) while this process draws the Bode plot.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import control
import numpy as np

from controllers import Design, PDGains, PositionController, design_scenario
from controllers.design import AxisDesign, evaluate, spec_step
from controllers.plant import AXES, Array, Axis, loop_latency_s
from mocap import FilterBank, MocapEmulator, mocap_rng
from scenarios import Scenario
from scenarios.streams import Stream
from testbed.drone import LabWorld, scene

log = logging.getLogger(__name__)

HOLD_S = 1.0
START_M = (-0.5, 0.0, 0.8)
# Side-by-side flights: lanes 0.6 m apart in y (twice world.min_separation_m's default),
# at most 4 so that they stay inside the capture volume's +-1.25 m.
LANE_M = 0.6
MAX_PER_WORLD = 4
FLOWN_AXES: tuple[Axis, ...] = ("xy", "z")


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
        """The flight's step metrics for the summary."""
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
    return fly_steps(s, [flight])[0]


def world_starts(k: int) -> Array:
    """Start points (k, 3) of ``k`` drones flown side by side, ``LANE_M`` apart along y."""
    start = np.tile(np.asarray(START_M), (k, 1))
    start[:, 1] += (np.arange(k) - (k - 1) / 2) * LANE_M
    return start


def fly_steps(s: Scenario, flights: Sequence[Flight]) -> list[FlownStep]:
    """Fly several candidates of one axis at once, one drone each in one world, side by side.

    The drones do not interact (no aerodynamic coupling in the model) and step along x or z,
    so their lanes ``LANE_M`` apart in y stay apart; each has its own gains, mocap stream and
    filter. One flight is the scenario's first UAV alone at ``START_M``.
    """
    k = len(flights)
    if k < 1 or k > MAX_PER_WORLD or len({_world_key(f) for f in flights}) != 1:
        raise ValueError(
            f"expected 1 to {MAX_PER_WORLD} flights of one axis, step and duration, got {k}"
        )
    cpu0 = time.process_time()
    first = flights[0]
    names = [s.uavs_by_rank()[0].name] if k == 1 else [f"tune{i + 1}" for i in range(k)]
    start = world_starts(k)
    target = start + _step_vector(first)
    ctl = PositionController([flight_gains(s, f) for f in flights], k, s.controller.rate_hz)
    emu = bank = None
    if s.mocap.enabled:
        emu = MocapEmulator(
            s.mocap, names, s.world.capture_volume, mocap_rng(s.seed, Stream.TUNE_MOCAP)
        )
        bank = FilterBank.from_scenario(s, bodies=names)
    axis_index = 0 if first.axis == "xy" else 2
    times: list[float] = []
    ys: list[Array] = []
    cmds: list[Array] = []
    crashed = [""] * k
    with LabWorld.create(s, names, initial_positions=start, airborne=True) as w:
        end = HOLD_S + first.duration_s
        while w.t_s < end - 1e-9 and not all(crashed):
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
                    ys.append(w.state().position_m[:, axis_index] - start[:, axis_index])
                    cmds.append(cmd.copy())
            for event in w.step():
                crashed[event.drone] = event.reason
    cpu = (time.process_time() - cpu0) / k
    t_arr = np.asarray(times)
    y_all = np.asarray(ys).reshape(-1, k)
    c_all = np.asarray(cmds).reshape(-1, k, 4)
    out = []
    for i, f in enumerate(flights):
        y = y_all[:, i]
        metrics = _metrics(t_arr, y, f.step) if not crashed[i] else {}
        out.append(FlownStep(f, t_arr, y, c_all[:, i], metrics, crashed[i], cpu))
    return out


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
    # Until a drone's filter has a frame, zero commands keep its firmware hovering.
    pos = np.where(est.valid[:, None], est.position_m, waypoint)
    vel = np.where(est.valid[:, None], est.velocity_m_s, 0.0)
    yaw = np.where(est.valid, est.yaw_rad, 0.0)
    rate = np.where(est.valid, est.yaw_rate_rad_s, 0.0)
    cmd = ctl.command(t, pos, vel, yaw, rate, waypoint)
    cmd[~est.valid] = 0.0
    return cmd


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


def _fly_job(job: tuple[Scenario, list[Flight]]) -> list[FlownStep]:
    return fly_steps(*job)


def _warm(hold_s: float) -> int:
    """Make a worker ready.

    Make a worker ready: its imports done (unpickling this function did them) and one
    PyBullet client opened and closed; holding a moment makes every worker take one.
    """
    scene.pb.disconnect(physicsClientId=scene.connect(False))
    time.sleep(hold_s)
    return os.getpid()


def _world_key(f: Flight) -> tuple[Axis, float, float]:
    """What flights flown side by side in one world must share: axis, step and duration."""
    return f.axis, f.step, f.duration_s


def _chunks(flights: list[Flight], per_world: int) -> list[list[Flight]]:
    """Consecutive flights of the same axis, step and duration, ``per_world`` at most each."""
    out: list[list[Flight]] = []
    for f in flights:
        if out and len(out[-1]) < per_world and _world_key(out[-1][0]) == _world_key(f):
            out[-1].append(f)
        else:
            out.append([f])
    return out


def fly_many(
    s: Scenario,
    flights: list[Flight],
    workers: int,
    on_done: Callable[[int], None] | None = None,
    pool: ProcessPoolExecutor | None = None,
    per_world: int = 1,
) -> list[FlownStep]:
    """Fly every flight, in ``workers`` processes (1: in this process), in the given order.

    ``per_world`` > 1 flies up to that many candidates side by side in one world
    (:func:`fly_steps`). ``pool``: an already started pool (:func:`make_pool`) to use.
    """
    jobs = [(s, chunk) for chunk in _chunks(flights, max(1, min(per_world, MAX_PER_WORLD)))]
    out: list[FlownStep] = []
    if workers <= 1 and pool is None:
        for job in jobs:
            out.extend(_fly_job(job))
            if on_done is not None:
                on_done(len(job[1]))
        return out
    own = pool is None
    executor = make_pool(workers) if pool is None else pool
    try:
        for done in executor.map(_fly_job, jobs, chunksize=1):
            out.extend(done)
            if on_done is not None:
                on_done(len(done))
        return out
    finally:
        if own:
            executor.shutdown()


def make_pool(workers: int, start_method: str = "spawn") -> ProcessPoolExecutor:
    """A process pool with its workers started and warm (imports done, PyBullet opened once).

    Args:
        workers: worker processes.
        start_method: ``spawn`` (each worker imports numpy, scipy, python-control and
            PyBullet itself, about 3 s of CPU each) or ``fork`` (the workers are copies of this
            process with its imports done; only safe before this process opens a PyBullet
            client or starts threads, as ``testbed tune`` creates its pool first thing).

    Returns:
        The started pool (shut it down, or use it as a context manager).
    """
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context(start_method)
    )
    # Workers start on demand; without this the second one would import numpy, scipy,
    # python-control and PyBullet inside the first timed sweep.
    pids: set[int] = set()
    for _ in range(5):
        pids |= set(pool.map(_warm, [0.2] * workers))
        if len(pids) >= workers:
            break
    return pool


def _design_job(job: tuple[Scenario, str, Axis]) -> AxisDesign:
    s, source, axis = job
    return design_scenario(s, source=source, axes=(axis,)).axes[axis]


def design_in_pool(
    s: Scenario, pool: ProcessPoolExecutor | None, source: str = "<scenario>"
) -> Design:
    """:func:`controllers.design_scenario` with its axes designed side by side.

    The axes are independent searches (each about 2 s of CPU); the first ones go to the
    ``pool``'s workers while this process designs the last. Same result as
    ``design_scenario(s, source)`` (the same functions on the same inputs); without a pool
    it is that call.

    Raises:
        controllers.design.InfeasibleSpecError: an axis's spec cannot be met (from the
            first such axis in axis order).
    """
    if pool is None:
        return design_scenario(s, source=source)
    axes = AXES
    futures = [pool.submit(_design_job, (s, source, a)) for a in axes[:-1]]
    try:
        last = _design_job((s, source, axes[-1]))
    except Exception:
        for f in futures:
            f.result()  # an earlier axis's refusal comes first, as in design_scenario
        raise
    out = {a: f.result() for a, f in zip(axes[:-1], futures, strict=True)}
    out[axes[-1]] = last
    c = s.controller
    return Design(out, c.rate_hz, loop_latency_s(s))


def _count_landed(on_done: Callable[[int], None], k: int) -> Callable[[Future[Any]], None]:
    """A done-callback that reports ``k`` candidates when its world was flown."""

    def landed(f: Future[Any]) -> None:
        if not f.cancelled() and f.exception() is None:
            on_done(k)

    return landed


def fly_plan(
    s: Scenario,
    flights: list[Flight],
    sweep: list[Flight],
    pool: ProcessPoolExecutor | None,
    *,
    per_world: int = 1,
    on_done: Callable[[int], None] | None = None,
    meanwhile: Callable[[], None] | None = None,
    lead: int = 2,
) -> tuple[list[FlownStep], list[FlownStep]]:
    """Fly the design's flights and the sweep as one stream of jobs (no worker waits between).

    The ``flights`` fly one to a world, the ``sweep`` ``per_world`` candidates side by side.

    Args:
        s: the scenario flown.
        flights: flights flown alone, e.g. :func:`design_flights`.
        sweep: flights flown ``per_world`` to a world (:func:`sweep_flights`).
        pool: a started pool (:func:`make_pool`); None flies in this process.
        per_world: sweep candidates per world (1 to ``MAX_PER_WORLD``).
        on_done: called with the number of candidates of each finished world, in order.
        meanwhile: work for this process while the pool flies (e.g. a plot), called once
            after every job is queued (before the first flight when there is no pool).
        lead: sweep worlds queued before the design's flights (one per worker).

    Returns:
        (the flown ``flights``, the flown ``sweep``), each in the given order.
    """
    alone = [(s, [f]) for f in flights]
    side = [(s, c) for c in _chunks(sweep, max(1, min(per_world, MAX_PER_WORLD)))]
    # Queued: a first sweep world per worker, then the (longer) design flights, then the rest,
    # so the first worlds to land are typical ones (a fair ETA) and the long ones start early.
    head = min(len(side), lead) if pool is not None else 0
    order = side[:head] + alone + side[head:]
    landed: dict[int, list[FlownStep]] = {}
    if pool is None:
        if meanwhile is not None:
            meanwhile()
        for k, job in enumerate(order):
            landed[k] = _fly_job(job)
            if on_done is not None:
                on_done(len(job[1]))
    else:
        futures = [pool.submit(_fly_job, job) for job in order]  # every job queued now
        if on_done is not None:
            # Counted as each world lands (the pool's result thread), not in queue order,
            # and while this process does ``meanwhile``.
            for f, job in zip(futures, order, strict=True):
                f.add_done_callback(_count_landed(on_done, len(job[1])))
        try:
            if meanwhile is not None:
                meanwhile()
            for k, f in enumerate(futures):
                landed[k] = f.result()
        finally:
            for f in futures:
                f.cancel()  # after a failure: none of the rest is flown
    flown = [landed[k] for k in range(len(order))]
    # Back from queue order to (design flights, sweep in order).
    by_design = [x for chunk in flown[head : head + len(alone)] for x in chunk]
    by_sweep = [x for chunk in flown[:head] + flown[head + len(alone) :] for x in chunk]
    return by_design, by_sweep


def acceptance(design: Design, flown: dict[Axis, FlownStep]) -> dict[str, Any]:
    """The acceptance bounds: overshoot within 5 points of the spec, settling within 25 % of the prediction."""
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
