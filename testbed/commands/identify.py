"""``testbed identify [--scenario S] [--out DIR]``: identify the simulated AR.Drone's response.

Flies a full-command doublet on each axis of one simulated drone, fits a first-order model
with dead time per axis (:mod:`testbed.identification.model`, the same fit ``testbed fit`` runs on
lab bags), and writes ``summary.json`` (``axes.<axis>.tau_s``, ``.gain``, ``.delay_s``,
``.reference`` = tum_ardrone's values, ``.tau_ratio``, ``.gain_ratio``, ``.target`` = what the
scenario asks for, ``.tau_ratio_target``, ``.gain_ratio_target``, ``.within_25pct``),
``flights.npz`` (the series) and one PNG per axis (response, fit, reference model).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from scenarios import InputError, Scenario, load_scenario
from testbed.commands._common import add_out, add_quiet
from testbed.identification.model import (
    REFERENCE,
    TUM_CONTROL_LATENCY_S,
    FirstOrderFit,
    compare_to_reference,
    fit_axes,
    inputs_from_command,
    responses_from_state,
    simulate_first_order,
)
from testbed.identification.stepflight import DOUBLETS, AxisFlight, fly_axis
from testbed.progress import progress
from testbed.runs import open_run

NAME = "identify"
HELP = "fly step commands on each axis of a simulated AR.Drone and fit first-order models"

TOLERANCE = 0.25  # each fitted time constant and gain within 25 % of the reference


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument("--scenario", default="lab_2drone", help="shipped name or TOML path")
    parser.add_argument(
        "--axes", default=",".join(DOUBLETS), help=f"comma-separated subset of {list(DOUBLETS)}"
    )
    parser.add_argument("--gui", action="store_true", help="watch the flights in the PyBullet GUI")
    add_out(parser)
    add_quiet(parser)


def scenario_targets(s: Scenario) -> dict[str, tuple[float, float]]:
    """The response each axis should show, (tau_s, gain), from the ``[drone]`` section."""
    d = s.drone
    tilt = (d.tilt_tau_s, math.radians(d.euler_angle_max_deg))
    drag_gain = (
        s.physics.gravity_m_s2 / d.linear_drag_per_s if d.linear_drag_per_s > 0 else math.inf
    )
    return {
        "roll": tilt,
        "pitch": tilt,
        "vz": (d.vz_tau_s, d.control_vz_max_m_s),
        "yaw_rate": (d.yaw_rate_tau_s, math.radians(d.control_yaw_deg_s)),
        "vx_drag": (
            1.0 / d.linear_drag_per_s if d.linear_drag_per_s > 0 else math.inf,
            drag_gain,
        ),
    }


def _plot(path: str, flight: AxisFlight, fit: FirstOrderFit, u: np.ndarray, y: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = REFERENCE[flight.axis]
    t = flight.t_s
    a, b = flight.window_s
    sel = (t >= a) & (t <= b)
    tw, uw, yw = t[sel], u[sel], y[sel]
    fitted = simulate_first_order(tw, uw, fit.tau_s, fit.gain, float(yw[0]), fit.delay_s)
    reference = simulate_first_order(
        tw, uw, ref.tau_s, ref.gain, float(yw[0]), TUM_CONTROL_LATENCY_S
    )
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(tw, yw, "k", lw=2, label="simulated drone")
    ax.plot(
        tw,
        fitted,
        "C0--",
        label=f"fit: tau {fit.tau_s:.3f} s, gain {fit.gain:.3g}, delay {fit.delay_s:.3f} s",
    )
    ax.plot(
        tw,
        reference,
        "C3:",
        label=f"tum_ardrone: tau {ref.tau_s:.3f} s, gain {ref.gain:.3g}, delay {TUM_CONTROL_LATENCY_S} s",
    )
    ax2 = ax.twinx()
    ax2.step(tw, uw, "C2", where="post", alpha=0.4)
    ax2.set_ylabel("input", color="C2")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{flight.axis} ({ref.unit.split(' per ')[0]})")
    ax.set_title(f"{flight.axis}: doublet response against first-order models")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    scenario = load_scenario(args.scenario)
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    bad = [a for a in axes if a not in DOUBLETS]
    if bad or not axes:
        raise InputError(
            f"--axes: {','.join(bad) or '(empty)'}; expected a subset of {','.join(DOUBLETS)}"
        )
    targets = scenario_targets(scenario)
    with open_run(args.out, "identify", scenario) as run_folder:
        summary_axes: dict[str, dict[str, object]] = {}
        # Any: numpy's stub types **kwds beside allow_pickle (bool), and no key here is that.
        arrays: dict[str, Any] = {}
        for axis in progress(axes, desc="identify", quiet=args.quiet):
            flight = fly_axis(scenario, axis, gui=args.gui)
            inputs = inputs_from_command(flight.command, flight.euler_rad)
            responses = responses_from_state(
                flight.euler_rad, flight.body_rates_rad_s, flight.velocity_m_s
            )
            fit = fit_axes(
                flight.t_s, inputs, responses, windows={axis: flight.window_s}, delay_s=None
            )[axis]
            row = compare_to_reference({axis: fit}, targets)[axis]
            row["within_25pct"] = bool(
                abs(fit.tau_s / REFERENCE[axis].tau_s - 1.0) <= TOLERANCE
                and abs(fit.gain / REFERENCE[axis].gain - 1.0) <= TOLERANCE
            )
            row["window_s"] = list(flight.window_s)
            summary_axes[axis] = row
            _plot(str(run_folder.file(f"{axis}.png")), flight, fit, inputs[axis], responses[axis])
            for key in (
                "t_s",
                "command",
                "euler_rad",
                "body_rates_rad_s",
                "velocity_m_s",
                "position_m",
            ):
                arrays[f"{axis}__{key}"] = getattr(flight, key)
            run_folder.summary["axes"] = summary_axes
            run_folder.save_summary()
        np.savez_compressed(run_folder.file("flights.npz"), **arrays)
        run_folder.summary["all_within_25pct"] = all(
            bool(r["within_25pct"]) for r in summary_axes.values()
        )
    for axis, r in summary_axes.items():
        print(
            f"{axis:9s} tau {r['tau_s']:.3f} s (x{r['tau_ratio']:.2f} tum, x{r['tau_ratio_target']:.2f} scenario)"
            f"  gain {r['gain']:.3g} (x{r['gain_ratio']:.2f} tum, x{r['gain_ratio_target']:.2f} scenario)"
            f"  delay {r['delay_s']:.3f} s"
        )
    print(f"run folder: {run_folder.path}")
    return 0
