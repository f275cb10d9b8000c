"""``testbed bench fit``: ``testbed fit`` on a two-drone trial bag, and its cost search side by side.

Figures (one run, same machine, same bag):

- ``fit_wall_s_trial_bag``: wall seconds of ``testbed fit BAG --quiet`` as a user runs it (a
  fresh process: imports, reading the bag, the fits, plots, summary); ``fit_cpu_s_trial_bag``
  its CPU seconds. The bag is ``--fit-bag``, else one a ``testbed trial lab_2drone`` records
  first (``--quick``: one episode); ``bag_flight_s`` and ``fit_samples`` say how long it is.
- ``fit_ms_per_delay_compiled`` / ``fit_ms_per_delay_numpy``: milliseconds for the search
  over tau at one input delay (coarse grid, then the bounded search) on one axis of that
  bag's series, with the compiled costs (``testbed.identification.kernels``) and with the
  numpy reference costs (the fit as first written); ``speedup_fit_compiled`` is their ratio.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocap.bags import open_bag, read_recorded
from scenarios import load_scenario
from testbed.identification.fit import FIT_STEP_S, flying_span, series_from_record
from testbed.identification.model import _fit_tau, _fit_tau_numpy, inputs_from_command

NAME = "fit"
HELP = "testbed fit on a 2-drone trial bag (wall, CPU) and its cost search, compiled vs numpy"

TAU_BOUNDS_S = (0.005, 20.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--fit-bag``: an existing bag to fit (default: record a lab_2drone trial first)."""
    parser.add_argument(
        "--fit-bag", type=Path, default=None, help="bag for bench fit (default: fly a trial)"
    )


def _testbed(*argv: str) -> tuple[float, float]:
    """(wall s, CPU s of the child) of ``testbed ARGV`` in a fresh interpreter."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "testbed", *argv],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _trial_bag(folder: Path, quick: bool) -> Path:
    out = folder / "trial"
    argv = ["trial", "lab_2drone", "--quiet", "--out", str(out)]
    _testbed(*([*argv, "--episodes", "1"] if quick else argv))
    return out / "trial"


def _time_search(u: np.ndarray, y: np.ndarray, delays: list[int], numpy_costs: bool) -> float:
    """Milliseconds per delay of the tau search over ``delays`` (samples)."""
    search = _fit_tau_numpy if numpy_costs else _fit_tau
    t0 = time.perf_counter()
    for d in delays:
        search(u, y, FIT_STEP_S, d, TAU_BOUNDS_S)
    return (time.perf_counter() - t0) * 1e3 / len(delays)


def run(args: argparse.Namespace) -> dict[str, float | int]:
    """Measure the figures of the module doc."""
    quick = bool(getattr(args, "quick", False))
    with tempfile.TemporaryDirectory(prefix="bench-fit-") as tmp:
        folder = Path(tmp)
        bag = getattr(args, "fit_bag", None) or _trial_bag(folder, quick)
        with open_bag(bag) as b:
            rec = read_recorded(b)
        scenario = load_scenario("lab_2drone")
        body = next(b for b in rec.bodies if len(b.commands))
        span = flying_span(body, scenario.firmware.takeoff_altitude_m)
        series = series_from_record(body, scenario.link.latency_s, str(bag), span)
        flight_s = float(body.frames.capture_time_s.max() - body.frames.capture_time_s.min())
        if not quick:
            _testbed("fit", str(bag), "--quiet", "--out", str(folder / "warm"))  # numba caches
        wall, cpu = _testbed("fit", str(bag), "--quiet", "--out", str(folder / "fit"))
    # The search on the roll axis (the command column that moves most in a trial), over the
    # first seconds of the series so that the numpy reference stays short.
    k = min(len(series.t_s), 2000 if quick else 15000)
    u = np.ascontiguousarray(inputs_from_command(series.command, series.euler_rad)["roll"][:k])
    y = np.ascontiguousarray(-series.euler_rad[:k, 0])
    delays = [0, 20] if quick else [0, 10, 20, 40]
    _time_search(u, y, delays[:1], numpy_costs=False)  # compiled kernels loaded
    compiled = _time_search(u, y, delays, numpy_costs=False)
    reference = _time_search(u, y, delays, numpy_costs=True)
    return {
        "fit_wall_s_trial_bag": wall,
        "fit_cpu_s_trial_bag": cpu,
        "bag_flight_s": flight_s,
        "fit_samples": len(series.t_s),
        "fit_search_samples": k,
        "fit_ms_per_delay_compiled": compiled,
        "fit_ms_per_delay_numpy": reference,
        "speedup_fit_compiled": reference / compiled,
    }
