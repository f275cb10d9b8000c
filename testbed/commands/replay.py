"""``testbed replay BAG [--topics MAP.toml] [--scenario S] [--out DIR]``: replay a recorded bag."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from scenarios import to_toml
from testbed.commands._bag_input import add_bag_input, read_bag
from testbed.commands._common import add_out, add_quiet
from testbed.replay.pipeline import (
    check_decisions,
    plot_resim,
    plot_tracks,
    resimulate,
    resolve_scenario,
    run_filters,
    stream_gaps,
)
from testbed.runs import open_run

NAME = "replay"
HELP = "read a ROS 1 or ROS 2 bag (lab or testbed): filter its poses, re-simulate its commands"


def register(parser: argparse.ArgumentParser) -> None:
    add_bag_input(parser)
    add_out(parser)
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    with open_run(args.out, NAME) as run:
        s = run.summary
        rec = read_bag(run, args, listing=True)
        scenario, source = resolve_scenario(rec, args.scenario, args.bag)
        s["scenario"] = scenario.name
        s["scenario_source"] = source
        run.file("scenario.toml").write_text(to_toml(scenario))
        tracks = run_filters(scenario, rec, quiet=args.quiet)
        bodies: dict[str, dict[str, Any]] = {}
        for b in rec.bodies:
            f = b.frames
            tr = tracks[b.body]
            duration = float(np.ptp(f.capture_time_s)) if len(f) else 0.0
            rate_hz, lost = stream_gaps(f.capture_time_s)
            bodies[b.body] = {
                "topics": {k: v for k, v in b.topics.items() if v is not None},
                "duration_s": duration,
                "frames": len(f),
                "lost_frames": lost,
                "mocap_rate_hz": rate_hz,
                "rejected_frames": tr.rejected,
                "commands": len(b.commands),
                "ground_truth": len(b.ground_truth),
            }
        s["bodies"] = bodies
        plot_tracks(run.file("tracks.png"), rec, tracks)
        resim = resimulate(scenario, rec, quiet=args.quiet)
        if resim:
            s["resim_rmse_m"] = {name: r.rmse_m for name, r in resim.items()}
            for name, r in resim.items():
                bodies[name]["resim_rmse_m"] = r.rmse_m
                bodies[name]["resim_reference"] = r.reference
            plot_resim(run.file("resim.png"), resim)
        decisions = check_decisions(scenario, rec.decisions)
        if decisions:
            s["decisions"] = decisions
        for name, info in bodies.items():
            rmse = info.get("resim_rmse_m")
            shown = (
                ""
                if rmse is None
                else "  resim RMSE x/y/z " + "/".join(f"{v:.3f}" for v in rmse) + " m"
            )
            print(
                f"{name}: {info['frames']} frames, {info['lost_frames']} lost, {info['duration_s']:.1f} s{shown}"
            )
        if decisions:
            print(f"decisions: {decisions['count']}, mismatches {decisions['mismatches']}")
        print(f"run folder: {run.path}")
    return 0
