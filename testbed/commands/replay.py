"""``testbed replay BAG [--topics MAP.toml] [--scenario S] [--live [PORT]] [--out DIR]``: replay a bag.

``--live [PORT]`` streams the bag to Foxglove at its own pace once it is analysed
(:mod:`testbed.live.replay`; default port 8765; a busy port: one line, exit 2, before any work).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from scenarios import to_toml
from testbed.commands._bag_input import add_bag_input, read_bag
from testbed.commands._common import add_out, add_quiet
from testbed.live.replay import stream_recorded
from testbed.live.server import LiveServer, LiveView, add_live, start_live
from testbed.replay.pipeline import (
    check_decisions,
    checked_frames,
    plot_resim,
    plot_tracks,
    resimulate,
    resolve_scenario,
    run_filters,
    stream_gaps,
    uav_mismatch,
)
from testbed.runs import open_run

NAME = "replay"
HELP = "read a ROS 1 or ROS 2 bag (lab or testbed): filter its poses, re-simulate its commands"


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    add_bag_input(parser)
    add_out(parser)
    add_quiet(parser)
    add_live(parser)


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    live = start_live(args.live) if getattr(args, "live", None) is not None else None
    try:
        return _run(args, live)
    finally:
        if live is not None:
            live.stop()


def _run(args: argparse.Namespace, live: LiveServer | None) -> int:
    """The replay, with the live server already listening (or None)."""
    with open_run(args.out, NAME) as run:
        s = run.summary
        rec = read_bag(run, args, listing=True)
        scenario, source = resolve_scenario(rec, args.scenario, args.bag)
        s["scenario"] = scenario.name
        s["scenario_source"] = source
        s["scenario_mismatch"] = uav_mismatch(scenario, rec)
        run.write_text("scenario.toml", to_toml(scenario))
        # Frames with NaN poses are dropped (counted); stamps going back are counted.
        rec, checks = checked_frames(rec)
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
                "invalid_frames": checks[b.body].invalid,
                "backwards_stamps": checks[b.body].backwards,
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
            plot_resim(run.file("resim.png"), resim, rec.start_s)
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
            flagged = "".join(
                f", {info[key]} {label}"
                for key, label in (
                    ("invalid_frames", "invalid (NaN pose, dropped)"),
                    ("backwards_stamps", "stamps going back"),
                )
                if info[key]
            )
            print(
                f"{name}: {info['frames']} frames, {info['lost_frames']} lost{flagged}, "
                f"{info['duration_s']:.1f} s{shown}"
            )
        if decisions:
            print(f"decisions: {decisions['count']}, mismatches {decisions['mismatches']}")
        if live is not None:
            s["live"] = live.url
            print(f"live: {live.url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
            s["live_steps"] = stream_recorded(LiveView(live, scenario), rec)
        print(f"run folder: {run.path}")
    return 0
