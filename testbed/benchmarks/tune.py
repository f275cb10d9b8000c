"""``testbed bench tune``: candidate evaluations per second in the gain sweep, 1 against 2 workers.

Two ways a candidate (kp, kd) is evaluated:

* simulated: one step-response flight in the full loop (PyBullet, firmware, link, mocap,
  filter), as ``testbed tune`` sweeps: 4 candidates side by side per world, the same 16
  candidates flown with 1 worker process and with 2 (pools started before the clock runs;
  the set-ups alternate, best of 3 rounds each). ``speedup_2_workers`` = time 1 / time 2,
  ``candidates_per_s`` = flights per wall second with 2 workers; against one candidate per
  world (1 worker, once) ``speedup_4_per_world``; ``cpu_s_per_candidate`` is a flight's CPU
  time, steadier than wall time on a shared machine;
* the command: ``tune_wall_s_warm`` / ``tune_cpu_s_warm``, wall and CPU seconds (children
  included) of ``testbed tune SCENARIO --quiet`` in a fresh process, as a user runs it, with
  the numba caches warm (``--quick``: ``--grid 0``, no sweep); its parts side by side:
  ``design_s_serial`` (``controllers.design_scenario``, one axis after the other) against
  ``design_s_pool`` (the axes side by side in a warm 2-worker pool, as tune does), and
  ``pool_start_s_spawn`` against ``pool_start_s_fork`` (2 workers started and warm);
* predicted: the batched numpy evaluation (step metrics and phase margins of the sampled,
  delayed loop) of a grid of candidates, ``numpy_candidates_per_s``, against one
  python-control ``step_info`` per candidate (``step_info_candidates_per_s``).

``--quick`` (the test suite's smoke run) flies 2 candidates once per set-up (the grid's
diagonal), in the 2-worker pool whose spawn it timed, and a smaller predicted grid.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import control
import numpy as np

from controllers import Gains, closed_loop, design_scenario
from controllers.design import evaluate, spec_step
from scenarios import Scenario, load_scenario
from testbed.tuning.flights import Flight, design_in_pool, fly_many, make_pool, sweep_flights

NAME = "tune"
HELP = "tuning sweep: candidates per second (PyBullet flights, batched numpy) and 2-worker speed-up"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add this benchmark's options to the ``testbed bench`` parser."""
    parser.add_argument("--tune-scenario", default="lab_2drone", help="scenario for bench tune")


def _time_flights(
    scenario: Scenario,
    flights: list[Flight],
    workers: int,
    per_world: int,
    pool: ProcessPoolExecutor | None = None,
) -> tuple[float, float]:
    """(wall seconds, CPU seconds summed over the flights) of flying ``flights``.

    ``pool``: an already started pool of ``workers`` to fly in (else one is started, before
    the clock runs, and shut down after).
    """
    if workers == 1:
        t0 = time.perf_counter()
        flown = fly_many(scenario, flights, 1, per_world=per_world)
        return time.perf_counter() - t0, sum(f.cpu_s for f in flown)
    if pool is not None:
        t0 = time.perf_counter()
        flown = fly_many(scenario, flights, workers, pool=pool, per_world=per_world)
        return time.perf_counter() - t0, sum(f.cpu_s for f in flown)
    with make_pool(workers) as pool:
        t0 = time.perf_counter()
        flown = fly_many(scenario, flights, workers, pool=pool, per_world=per_world)
        return time.perf_counter() - t0, sum(f.cpu_s for f in flown)


def _tune_command(scenario: str, quick: bool) -> tuple[float, float]:
    """(wall s, CPU s of it and its workers) of ``testbed tune SCENARIO --quiet``, fresh process."""
    with tempfile.TemporaryDirectory(prefix="bench-tune-") as tmp:
        argv = [sys.executable, "-m", "testbed", "tune", scenario, "--quiet", "--out", tmp]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(
            [*argv, "--grid", "0"] if quick else argv,
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _design_and_pools(
    scenario: Scenario, keep_spawned: bool = False
) -> tuple[dict[str, float], ProcessPoolExecutor | None]:
    """The tune command's start in this process: pools spawned and forked, the pool design.

    Call it before this process flies (a forked pool must not inherit a PyBullet client).
    ``keep_spawned``: return the spawned 2-worker pool still running (the quick run flies in
    it instead of starting another); the fork comes first then, since forking beside a live
    pool's threads is unsafe. Returns the figures and that pool (else None).
    """
    out: dict[str, float] = {}
    kept = None
    for method in ("fork", "spawn") if keep_spawned else ("spawn", "fork"):
        t0 = time.perf_counter()
        pool = make_pool(2, method)
        out[f"pool_start_s_{method}"] = time.perf_counter() - t0
        if method == "fork":
            t0 = time.perf_counter()
            design_in_pool(scenario, pool)
            out["design_s_pool"] = time.perf_counter() - t0
        if keep_spawned and method == "spawn":
            kept = pool
        else:
            pool.shutdown()
    return out, kept


def run(args: argparse.Namespace) -> dict[str, float]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    quick = bool(getattr(args, "quick", False))
    scenario = load_scenario(getattr(args, "tune_scenario", "lab_2drone"))
    t0 = time.perf_counter()
    design = design_scenario(scenario, axes=("xy", "z", "yaw"))
    design_serial = time.perf_counter() - t0
    pools, spawned = _design_and_pools(scenario, keep_spawned=quick)
    start = {"design_s_serial": design_serial, **pools}
    factors = np.array([0.8, 1.25]) if quick else np.geomspace(0.8, 1.25, 4)
    flights = sweep_flights(design, factors, axes=("xy",))
    if quick:
        # The smoke run: the grid's diagonal only (kp and kd scaled alike), 2 real flights.
        flights = flights[:: len(factors) + 1]
    # Alternate the set-ups and keep each one's best round: the machine is shared, and a
    # burst of someone else's work should not decide the ratios.
    rounds = 1 if quick else 3
    best = {key: (float("inf"), float("inf")) for key in ("w1_p1", "w1_p4", "w2_p4")}
    try:
        for r in range(rounds):
            for key, workers, per_world in (("w1_p4", 1, 4), ("w2_p4", 2, 4), ("w1_p1", 1, 1)):
                if key == "w1_p1" and r > 0:
                    continue  # the slow reference once
                pool = spawned if workers == 2 else None
                wall, cpu = _time_flights(scenario, flights, workers, per_world, pool)
                best[key] = (min(best[key][0], wall), min(best[key][1], cpu))
    finally:
        if spawned is not None:
            spawned.shutdown()
    n = len(flights)
    (t_single, cpu_single), (t1, cpu1), (t2, _) = best["w1_p1"], best["w1_p4"], best["w2_p4"]

    d = design.axes["xy"]
    m = 500 if quick else 4000
    rng = np.random.default_rng(scenario.seed)
    kp = d.gains.kp * rng.uniform(0.5, 2.0, m)
    kd = d.gains.kd * rng.uniform(0.5, 2.0, m)
    kw = {
        "step": spec_step("xy", d.spec),
        "duration_s": float(d.prediction.t[-1]),
        "ki": d.gains.ki,
        "filter_tau_s": d.gains.filter_tau_s,
    }
    evaluate(d.plant, kp[:10], kd[:10], **kw)  # warm-up
    t0 = time.perf_counter()
    evaluate(d.plant, kp, kd, **kw)
    t_numpy = time.perf_counter() - t0
    k = 10 if quick else 40
    timepts = d.prediction.t
    t0 = time.perf_counter()
    for i in range(k):
        control.step_info(
            closed_loop(d.plant, Gains(kp[i], kd[i], d.gains.ki, d.gains.filter_tau_s))[0, 0],
            timepts=timepts,
        )
    t_info = time.perf_counter() - t0
    tune_wall, tune_cpu = _tune_command(getattr(args, "tune_scenario", "lab_2drone"), quick)
    return {
        "tune_wall_s_warm": tune_wall,
        "tune_cpu_s_warm": tune_cpu,
        **start,
        "speedup_design_pool": start["design_s_serial"] / start["design_s_pool"],
        "candidates_flown": n,
        "rounds": rounds,
        "flight_sim_s": float(flights[0].duration_s + 1.0),
        "candidates_per_s": n / t2,
        "candidates_per_s_1_worker": n / t1,
        "candidates_per_s_1_worker_1_per_world": n / t_single,
        "speedup_2_workers": t1 / t2,
        "speedup_4_per_world": t_single / t1,
        "cpu_s_per_candidate": cpu1 / n,
        "cpu_s_per_candidate_1_per_world": cpu_single / n,
        "numpy_candidates_per_s": m / t_numpy,
        "step_info_candidates_per_s": k / t_info,
        "numpy_speedup_vs_step_info": (m / t_numpy) / (k / t_info),
    }
