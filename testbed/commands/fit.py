"""``testbed fit BAG [--out DIR] [--quiet]``: fit the drone's response model from a bag's commands and poses."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import tomli_w

from scenarios import InputError, ScenarioError, to_toml, with_overrides
from testbed.commands._bag_input import add_bag_input, read_bag
from testbed.commands._common import add_out, add_quiet
from testbed.identification.fit import (
    drone_fragment,
    excitation,
    fit_series,
    fit_summary,
    flying_span,
    identified_fits,
    judge_axes,
    mean_fragment,
    plot_fit,
    series_from_record,
)
from testbed.identification.model import AXES
from testbed.progress import bar
from testbed.replay.pipeline import resolve_scenario
from testbed.runs import open_run

NAME = "fit"
HELP = "fit the AR.Drone's per-axis response from a bag; writes a [drone] fragment for tune"
FRAGMENT = "drone_fit.toml"
FITTED_SCENARIO = "scenario_fitted.toml"


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    add_bag_input(parser)
    add_out(parser)
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    with open_run(args.out, NAME) as run:
        s = run.summary
        # The fit uses poses, commands and requests: the recorded odometry stays unread.
        rec = read_bag(run, args, skip=("estimate", "ground_truth"))
        scenario, source = resolve_scenario(rec, args.scenario, args.bag)
        s["scenario"], s["scenario_source"] = scenario.name, source
        # The scenario fitted with, which the fragment extends (so tune can fly the fragment).
        run.write_text("scenario.toml", to_toml(scenario))
        with_cmds = [b for b in rec.bodies if len(b.commands)]
        if not with_cmds:
            have = ", ".join(
                f"{b.body}: {b.topics.get('cmd_vel') or 'no cmd_vel'}" for b in rec.bodies
            )
            raise InputError(
                f"{args.bag}: no recorded commands to fit ({have}); expected /<body>/cmd_vel"
            )
        bodies: dict[str, Any] = {}
        fragments = []
        kept: dict[str, list[str]] = {}
        left_out: dict[str, dict[str, str]] = {}
        # Every body's series first: too little data is a user error, one line before any bar.
        spans = [flying_span(b, scenario.firmware.takeoff_altitude_m) for b in with_cmds]
        all_series = [
            series_from_record(b, scenario.link.latency_s, str(args.bag), span)
            for b, span in zip(with_cmds, spans, strict=True)
        ]
        # One step per axis of each body and one for its plot.
        steps = len(with_cmds) * (len(AXES) + 1)
        with bar(steps, desc="fit", quiet=args.quiet) as progress:
            for b, span, series in zip(with_cmds, spans, all_series, strict=True):
                progress.set_description(f"fit {b.body}")
                fits = fit_series(series, on_axis=lambda axis: progress.update(1))
                exc = excitation(series)
                verdicts = judge_axes(exc, fits)
                good = identified_fits(fits, verdicts)
                fragments.append(drone_fragment(good))
                kept[b.body] = [a for a, v in verdicts.items() if v.identified]
                left_out[b.body] = {
                    a: str(v.reason) for a, v in verdicts.items() if not v.identified
                }
                bodies[b.body] = {
                    "axes": fit_summary(fits, verdicts, exc),
                    "drone": fragments[-1],
                    "span_s": [float(series.t_s[0]), float(series.t_s[-1])],
                    "span_from_requests": span is not None,
                }
                plot_fit(run.file(f"fit_{b.body}.png"), b.body, series, good, rec.start_s)
                progress.update(1)
        s["bodies"] = bodies
        s["identified"], s["not_identified"] = kept, left_out
        fragment = mean_fragment(fragments)
        s["drone"] = fragment
        s["kept_keys"] = sorted(fragment)
        run.write_text(FRAGMENT, fragment_text(str(args.bag), scenario.name, fragment))
        status = 0
        try:
            fitted = with_overrides(scenario, {f"drone.{k}": v for k, v in fragment.items()})
            run.write_text(FITTED_SCENARIO, to_toml(fitted))
            s["fitted_scenario"] = FITTED_SCENARIO
        except (ScenarioError, OSError) as exc:
            # Said on the console and in the exit status, not only in the summary.
            s["fitted_scenario_error"] = str(exc)
            run.fail(f"{FITTED_SCENARIO} not written: {exc}")
            print(f"testbed fit: {FITTED_SCENARIO} not written: {exc}", file=sys.stderr)
            status = 1
        for body in kept:
            print(f"{body}: kept {', '.join(kept[body]) or 'no axis'}")
            for axis, reason in left_out[body].items():
                print(f"  left out {axis}: not identified ({reason})")
        for key, value in fragment.items():
            print(f"  drone.{key:<22} {value:.4g}")
        if not fragment:
            print("no axis identified: the fragment is empty, the scenario's [drone] stays")
        print(f"[drone] fragment: {run.file(FRAGMENT)} (testbed tune {run.file(FRAGMENT)})")
    return status


def fragment_text(bag: str, scenario_name: str, fragment: dict[str, float]) -> str:
    """The text of ``drone_fit.toml``: the fitted ``[drone]`` keys as a scenario.

    It extends the scenario fitted with (``scenario.toml`` beside it), so ``testbed tune
    drone_fit.toml`` flies them, and another scenario can take its ``[drone]`` table as it is.
    """
    head = (
        f"# [drone] values fitted from {bag} by testbed fit, over the scenario fitted with\n"
        "# (scenario.toml beside this file): testbed tune <this file> flies them.\n"
    )
    body = {"extends": "scenario.toml", "name": f"{scenario_name}_fitted", "drone": fragment}
    return head + tomli_w.dumps(body)
