"""``testbed tune SCENARIO [--spec ...] [--out DIR] [--apply FILE]``: design, fly, sweep PD gains."""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from controllers.design import SPEC_FIELDS
from controllers.plant import AXES
from scenarios import InputError, load_scenario, to_toml, with_overrides
from testbed.commands._common import add_out, add_quiet, parse_kv
from testbed.progress import bar
from testbed.runs import check_output_file, open_run, write_text_atomic
from testbed.summary_keys import SummaryKeys
from testbed.tuning.flights import (
    FLOWN_AXES,
    MAX_PER_WORLD,
    acceptance,
    design_flights,
    design_in_pool,
    fly_plan,
    make_pool,
    predict_flights,
    sweep_flights,
)
from testbed.tuning.plots import plot_bode, plot_steps, plot_sweep

NAME = "tune"
HELP = "design PD gains from specs, fly step responses in the simulator, sweep gains around them"

log = logging.getLogger(__name__)

#: The keys of the summary this command writes (read by ``testbed sweep``).
SUMMARY_KEYS = SummaryKeys.of(
    always=("design", "predicted", "simulated", "acceptance", "sweep", "sweep_factors"),
    sometimes=("applied",),  # --apply
)


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    parser.add_argument(
        "--spec",
        default="",
        help="specs as KEY=NUMBER,...; keys overshoot (%%), settling (s), pm (deg), sat "
        "(|command|), step (m or deg); lateral by default, prefix z. or yaw. for the others "
        "(e.g. overshoot=10,settling=4,pm=45,z.settling=6)",
    )
    parser.add_argument(
        "--grid", type=int, default=5, help="sweep grid points per gain (0: no sweep)"
    )
    parser.add_argument(
        "--span", type=float, default=1.4, help="sweep from gain / SPAN to gain * SPAN"
    )
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="worker processes for flights"
    )
    parser.add_argument(
        "--per-world",
        type=int,
        default=MAX_PER_WORLD,
        help=f"sweep candidates flown side by side in one world (1 to {MAX_PER_WORLD})",
    )
    parser.add_argument(
        "--apply", type=Path, default=None, help="write the scenario with the designed gains here"
    )
    add_out(parser)
    add_quiet(parser)


def spec_overrides(text: str) -> dict[str, float]:
    """``--spec`` pairs to dotted scenario keys (``z.settling=6`` -> ``controller.spec_z.settling_s``)."""
    out: dict[str, float] = {}
    for key, value in parse_kv(text, "--spec").items():
        axis, _, name = key.rpartition(".")
        axis = axis or "xy"
        if axis not in AXES or name not in SPEC_FIELDS:
            raise InputError(
                f"--spec: {key!r}: expected [xy.|z.|yaw.]KEY with KEY one of {', '.join(SPEC_FIELDS)}"
            )
        out[f"controller.spec_{axis}.{SPEC_FIELDS[name]}"] = value
    return out


def _sweep_rows(
    flights: list[Any], predicted: list[dict[str, Any]], flown: list[Any]
) -> list[dict[str, Any]]:
    rows = []
    for f, p, r in zip(flights, predicted, flown, strict=True):
        rows.append(
            {
                "axis": f.axis,
                "kp": f.kp,
                "kd": f.kd,
                "label": f.label,
                "predicted": p,
                "simulated": r.summary(),
            }
        )
    return rows


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    base = load_scenario(args.scenario)
    if args.grid < 0 or args.span < 1.0 or args.workers < 1:
        raise InputError("--grid, --span, --workers: expected grid >= 0, span >= 1, workers >= 1")
    if not 1 <= args.per_world <= MAX_PER_WORLD:
        raise InputError(f"--per-world: {args.per_world}; expected 1 to {MAX_PER_WORLD}")
    scenario = with_overrides(base, spec_overrides(args.spec), "--spec")
    if args.apply is not None:
        check_output_file(args.apply, "--apply")  # before the flights, not after them
    with open_run(args.out, NAME, scenario) as run:
        # The workers first (forked: this process has its imports done and no PyBullet
        # client), so that they are ready for the design's axes and no flight waits for one.
        pool = make_pool(args.workers, "fork") if args.workers > 1 else None
        try:
            design = design_in_pool(scenario, pool, source=str(args.scenario))
            run.summary["design"] = design.as_dict()
            run.summary["predicted"] = design.predicted()
            run.save_summary()
            flights = design_flights(scenario, design)
            factors = (
                np.geomspace(1 / args.span, args.span, args.grid)
                if args.grid > 1
                else np.ones(args.grid)
            )
            sweep = sweep_flights(design, factors) if args.grid else []
            # Counted in candidates flown, from the first flight on (the pool is warm).
            with bar(
                len(flights) + len(sweep), desc="tune: candidates flown", quiet=args.quiet
            ) as progress:
                flown_design, flown_sweep = fly_plan(
                    scenario,
                    flights,
                    sweep,
                    pool,
                    per_world=args.per_world,
                    on_done=progress.update,
                    meanwhile=lambda: plot_bode(run.file("bode.png"), design),
                    lead=args.workers,
                )
        finally:
            if pool is not None:
                pool.shutdown()
        flown = flown_design + flown_sweep
        by_axis = {f.flight.axis: f for f in flown[: len(flights)]}
        run.summary["simulated"] = {axis: by_axis[axis].summary() for axis in FLOWN_AXES}
        run.summary["acceptance"] = acceptance(design, by_axis)
        run.summary["sweep"] = _sweep_rows(
            sweep, predict_flights(design, sweep), flown[len(flights) :]
        )
        run.summary["sweep_factors"] = factors
        plot_steps(run.file("step_responses.png"), design, by_axis)
        if sweep:
            plot_sweep(run.file("sweep.png"), run.summary["sweep"], design, factors)
        if args.apply is not None:
            tuned = with_overrides(scenario, design.overrides(), "tune --apply")
            args.apply.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(args.apply, to_toml(tuned))
            run.summary["applied"] = {"file": args.apply, "gains": design.overrides()}
        acc = run.summary["acceptance"]
        # The gains and the run folder are the result: printed with --quiet too (the bar is not).
        for axis in (*FLOWN_AXES, "yaw"):
            d = design.axes[axis]
            pred = d.prediction.as_dict()
            line = (
                f"{axis:>3}: kp {d.gains.kp:.4g} kd {d.gains.kd:.4g}  predicted overshoot "
                f"{pred['overshoot_pct']:.1f} % settling {pred['settling_s']:.2f} s "
                f"PM {pred['phase_margin_deg']:.1f} deg"
            )
            if axis in by_axis:
                sim = by_axis[axis].summary()
                line += (
                    f" | simulated overshoot {sim['overshoot_pct']:.1f} % "
                    f"settling {sim['settling_s']:.2f} s"
                )
            print(line)
        print(f"acceptance {'passed' if acc['passed'] else 'FAILED'}; run folder {run.path}")
    return 0
