"""``testbed bench trial``: real-time factor of the full two-drone lab trial, and where the time goes.

Measured side by side in one run, on the same trial (``lab_2drone``, the same pretrained
policy, seed and episodes, so the same flight):

- ``rtf_trial_full``: physics 400 Hz, firmware 200 Hz, link, control 50 Hz, mocap 100 Hz, filters,
  learner and the bag (simulated seconds per wall second of the flight, training excluded);
- ``rtf_trial_no_recording``: the same trial with ``recording.enabled = false``;
- ``rtf_trial_live``: the full trial with ``--live``'s Foxglove server streaming to a viewer
  subscribed to every channel (:mod:`testbed.live.probe`, its own process), and
  ``live_cost_fraction`` = ``1 - rtf_trial_live / rtf_trial_full`` (target: at most 0.10);
- ``rtf_trial_filterpy_filters``: the full trial with ``filter.backend = "filterpy"``, one
  filterpy ``KalmanFilter`` per body, the reference path of the filters that ``lab_2drone``
  runs compiled (``backend = "compiled"``, equal to filterpy's within 1e-9, ``mocap/filter_kernel.py``);
- ``rtf_bare_physics``: ``testbed bench physics``'s bare PyBullet loop (two bodies, same force and
  state calls; :func:`testbed.benchmarks.physics.time_bare`, the best of three), and ``ratio_to_bare_physics``
  = ``rtf_trial_full / rtf_bare_physics``; ``rtf_world_only``: the lab world alone (firmware,
  link, safety, a crude P loop; :func:`testbed.benchmarks.physics.time_world`);
- ``share_*``: one more (instrumented) run of the full trial timing each part: the lab world
  (PyBullet, firmware, link, safety), mocap emulator, filter bank, PD controller, recorder,
  learner decisions, and the rest (the trial loop itself). Shares of the flight's wall time,
  and ``ms_per_sim_s_*``: the same parts in wall milliseconds per simulated second (the
  target, 40x, leaves 25 ms per simulated second for all of them together).

``cpu_*`` divide by the trial process's CPU time instead of wall time, steadier on a shared
machine (though on a virtual machine shared with other work the CPU's own speed swings
too); the bag writer process's CPU (on the other core) is ``writer_cpu_ms_per_sim_s``.

A warm-up trial runs first. The full and the live trial then take turns :data:`LIVE_REPEATS`
times, in alternating order, and each keeps its best; the other cases take turns
:data:`REPEATS` times (once each with ``--quick``). Why so many turns for full and live: the
live view costs a few per cent, while a flight of ~3 s on this virtual machine swings by
10-30 % from one run to the next even when nothing else runs (three full flights in a row:
40.8, 36.4 and 46.1x); the best of eight of each is the flight that such swings missed, and
the alternating order gives neither case the quieter end of a drifting load. With four turns
``live_cost_fraction`` ranged from -0.03 to 0.12 over runs minutes apart.
Target: ``rtf_trial_full`` >= 40 on 2 cores.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from controllers import PositionController
from learner.agents import Team
from mocap import FilterBank, MocapEmulator
from scenarios import Scenario, load_scenario, with_overrides
from testbed.benchmarks.physics import time_bare, time_world
from testbed.drone import LabWorld
from testbed.live.server import LiveView, start_live
from testbed.recorder import Recorder, open_recorder
from testbed.trial.flight import FlightLoop
from testbed.trial.run import TrialOptions, TrialResult, prepare_team, run_trial

NAME = "trial"
HELP = "real-time factor of the full two-drone HIL trial, without recording, and vs bare physics"
TARGET_RTF = 40.0
REPEATS = 2
# Turns of the full and the live trial (see the module doc), one with --quick.
LIVE_REPEATS = 8

# (class, method, part) timed in the instrumented run.
PARTS: tuple[tuple[type, str, str], ...] = (
    (LabWorld, "step", "world"),
    (LabWorld, "state", "world"),
    (MocapEmulator, "capture", "mocap_emulator"),
    (MocapEmulator, "arrived", "mocap_emulator"),
    (FilterBank, "update", "filters"),
    (FilterBank, "estimate", "filters"),
    (PositionController, "command", "controller"),
    (Recorder, "record_frames", "recorder"),
    (Recorder, "record_commands", "recorder"),
    (Recorder, "record_estimates", "recorder"),
    (Recorder, "record_ground_truth", "recorder"),
    (Recorder, "record_decision", "recorder"),
    (Team, "act", "learner"),
    (Team, "observe", "learner"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add this benchmark's options to the ``testbed bench`` parser."""
    parser.add_argument(
        "--trial-scenario",
        default="lab_2drone",
        help="scenario for bench trial (default lab_2drone)",
    )


@contextlib.contextmanager
def timed_parts(acc: dict[str, float]) -> Iterator[None]:
    """Accumulate wall time per part in ``acc`` while inside (methods wrapped, then restored)."""
    saved: list[tuple[type, str, Callable[..., Any]]] = []
    for cls, name, part in PARTS:
        original = cls.__dict__[name]
        saved.append((cls, name, original))

        def wrapper(*a: Any, _f: Callable[..., Any] = original, _p: str = part, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                acc[_p] += time.perf_counter() - t0

        setattr(cls, name, functools.wraps(original)(wrapper))
    try:
        yield
    finally:
        for cls, name, original in saved:
            setattr(cls, name, original)


def _children_cpu_s() -> float:
    """CPU seconds of the child processes that have ended (the bag writer, once closed)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def fly(
    s: Scenario, policy: Path, folder: Path, episodes: int, live: LiveView | None = None
) -> tuple[float, float, float, float]:
    """One trial flown with ``policy``.

    (simulated s, flight wall s, flight CPU s, CPU s of the bag writer process from its start to
    its end, 0 without one).
    """
    team, game, info = prepare_team(s, policy, folder)
    options = TrialOptions(episodes, learn=True, first_episode=int(info["episodes_done"]))
    result = TrialResult()
    child0 = _children_cpu_s()
    with open_recorder(folder, s, live=live) as rec, FlightLoop.create(s, rec) as loop:
        cpu0 = time.process_time()
        run_trial(loop, game, team, options, result)
        cpu = time.process_time() - cpu0
    return loop.t_s, result.flight_wall_s, cpu, _children_cpu_s() - child0


def fly_live(
    s: Scenario, policy: Path, folder: Path, episodes: int
) -> tuple[float, float, float, float]:
    """:func:`fly` with ``--live``'s server streaming to a viewer subscribed to every channel.

    The viewer is :mod:`testbed.live.probe` in its own process (as Foxglove would be); the
    flight starts once it has subscribed to the scene.
    """
    live = start_live(0)
    probe = subprocess.Popen(
        [sys.executable, "-m", "testbed.live.probe", str(live.port), "600"],
        stdout=subprocess.DEVNULL,
    )
    try:
        view = LiveView(live, s)
        deadline = time.monotonic() + 30.0
        while not view.watched() and time.monotonic() < deadline:
            time.sleep(0.02)
        if not view.watched():  # an unwatched flight would not measure the live view
            raise RuntimeError(
                f"bench trial: the viewer (testbed.live.probe on port {live.port}) did not "
                "subscribe within 30 s"
            )
        return fly(s, policy, folder, episodes, live=view)
    finally:
        live.stop()
        probe.terminate()
        probe.wait(timeout=30)


def run(args: argparse.Namespace) -> dict[str, float]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    s = load_scenario(getattr(args, "trial_scenario", "lab_2drone"))
    episodes = 1 if args.quick else s.trial.episodes
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-trial-") as tmp:
        root = Path(tmp)
        (root / "policy").mkdir()
        prepare_team(s, None, root / "policy")
        policy = root / "policy" / "policy.npz"
        others = (
            ("no_recording", with_overrides(s, {"recording.enabled": False})),
            ("filterpy_filters", with_overrides(s, {"filter.backend": "filterpy"})),
        )
        # A first trial warms caches (imports, typestores, PyBullet); then the cases take turns
        # and each keeps its best, since the machine is shared (see the module doc).
        (root / "warm").mkdir()
        fly(s, policy, root / "warm", 1)
        best: dict[str, tuple[float, float, float, float]] = {}
        pairs, repeats = (1, 1) if args.quick else (LIVE_REPEATS, REPEATS)
        for rep in range(max(pairs, repeats)):
            turns: list[tuple[str, Scenario]] = []
            if rep < pairs:
                turns += [("full", s), ("live", s)] if rep % 2 == 0 else [("live", s), ("full", s)]
            if rep < repeats:
                turns += others
            for label, scenario in turns:
                folder = root / f"{label}{rep}"
                folder.mkdir()
                if label == "live":
                    flown = fly_live(scenario, policy, folder, episodes)
                else:
                    flown = fly(scenario, policy, folder, episodes)
                if label not in best or flown[1] < best[label][1]:
                    best[label] = flown
        for label, (sim, wall, cpu, _) in best.items():
            out[f"rtf_trial_{label}"] = sim / wall
            out[f"cpu_rtf_trial_{label}"] = sim / max(cpu, 1e-9)
            out[f"sim_s_trial_{label}"] = sim
        # --live with a viewer watching costs this fraction of the full trial's speed.
        out["live_cost_fraction"] = 1.0 - out["rtf_trial_live"] / out["rtf_trial_full"]
        # The bag writer's own CPU, on the other core (start-up and imports included).
        out["writer_cpu_ms_per_sim_s"] = 1e3 * best["full"][3] / best["full"][0]
        bare_s = 2.0 if args.quick else 20.0
        # Best of three: the bare loop's speed swings by a third from run to run on a shared
        # machine, and the fastest is the conservative reference for the ratio.
        bare_runs = [time_bare(s, len(s.uavs), bare_s) for _ in range(1 if args.quick else 3)]
        bare, bare_cpu = max(r[0] for r in bare_runs), max(r[1] for r in bare_runs)
        out["rtf_bare_physics"] = bare
        out["cpu_rtf_bare_physics"] = bare_cpu
        out["ratio_to_bare_physics"] = out["rtf_trial_full"] / bare
        world, world_cpu = time_world(s, len(s.uavs), bare_s)
        out["rtf_world_only"] = world
        out["cpu_rtf_world_only"] = world_cpu
        out["cpu_ratio_to_bare_physics"] = out["cpu_rtf_trial_full"] / bare_cpu
        acc: dict[str, float] = defaultdict(float)
        folder = root / "instrumented"
        folder.mkdir()
        with timed_parts(acc):
            sim, wall, _, _ = fly(s, policy, folder, episodes)
        for part in dict.fromkeys(p for _, _, p in PARTS):
            out[f"share_{part}"] = acc[part] / wall
            out[f"ms_per_sim_s_{part}"] = 1e3 * acc[part] / sim
        rest = max(0.0, wall - sum(acc.values()))
        out["share_trial_loop_rest"] = rest / wall
        out["ms_per_sim_s_trial_loop_rest"] = 1e3 * rest / sim
        # At the target every part together has 1000 / TARGET_RTF ms per simulated second.
        out["ms_per_sim_s_instrumented"] = 1e3 * wall / sim
    out["target_rtf"] = TARGET_RTF
    out["episodes"] = float(episodes)
    return out
