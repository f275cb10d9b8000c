"""``testbed bench bags``: bag write and read speed per format, and recording's share of a trial.

Side by side in one run, per format (mcap, sqlite3, ros1):

- ``write_msgs_per_s_<fmt>``: the recorder's path with the inline writer (frames,
  commands, estimates and ground truth packed to bytes and written by rosbags in this
  process), a trial's mix of messages;
- ``read_msgs_per_s_<fmt>``: reading that bag back with deserialising (what replay does);
  ``read_raw_msgs_per_s_<fmt>``: without deserialising;
- ``replay_read_msgs_per_s``: the replay's whole reading pass (``read_recorded``: decoding
  into frames and arrays) on the mcap bag.

The wrapper that times the recorder's calls reads two clocks per call; that cost, calibrated
on a no-op call, is taken out of both the recorder's and the loop's time.
Times are the main thread's CPU time (``time.thread_time``; PyBullet DIRECT runs in it), which
a machine shared with other work disturbs less than wall time (``*_wall`` figures beside).

``recording_share_of_trial``: a loop stands in for the trial's (``testbed bench trial`` has
the real one): 2 drones in the LabWorld (physics 240 Hz, firmware, link), the mocap
emulator at its rate, and at the control rate the frames arrived, the filter bank and a
P-D loop on the estimates flying a slow circle; the recorder is called as the trial calls
it (``testbed.trial.flight``: ground truth at its rate, frames, estimates and commands at
the control rate). The recorder's own time inside that loop (summed around its calls) over
the loop's time.

Inline against process writer (``_inline_vs_process``, mcap, alternating runs in one
invocation): ``us_per_msg_parent_<writer>`` and ``recording_ms_per_sim_s_<writer>`` (the
recording process's CPU time in the recorder's calls, per message and per simulated
second, medians with ``_range`` [min, max] and ``_by_call`` per recorder method),
``open_ms_<writer>`` and ``close_ms_<writer>`` (wall time that opening and closing the
recorder blocked), ``writer_process_cpu_ms_per_sim_s`` (the writer process's own CPU time,
start-up included, spent on the other core).
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mocap.bags import BAG_FORMATS, open_bag, read_recorded
from mocap.emulator import MocapEmulator, mocap_rng
from mocap.filters import FilterBank
from scenarios import load_scenario
from testbed.drone import LabWorld
from testbed.recorder import open_recorder

NAME = "bags"
HELP = "bag write/read messages per second per format; recording's share of a trial loop"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add this benchmark's options to the ``testbed bench`` parser."""
    parser.add_argument(
        "--bags-seconds", type=float, default=None, help="simulated seconds of the trial loop"
    )


class _Timed:
    """A recorder wrapper that sums the time spent in its calls.

    Wraps a :class:`Recorder`, summing the time spent in its calls (wall and thread CPU),
    in all and per method (``by_method``: CPU seconds).
    """

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.seconds = 0.0
        self.cpu_seconds = 0.0
        self.calls = 0
        self.by_method: dict[str, float] = {}
        self.calls_by_method: dict[str, int] = {}

    def __getattr__(self, name: str) -> Any:
        fn = getattr(self.rec, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                cpu = time.thread_time() - c0
                self.seconds += time.perf_counter() - t0
                self.cpu_seconds += cpu
                self.calls += 1
                self.by_method[name] = self.by_method.get(name, 0.0) + cpu
                self.calls_by_method[name] = self.calls_by_method.get(name, 0) + 1

        return timed


class _Nothing:
    def nothing(self) -> None:
        return None


def _timing_overhead(n: int = 20000) -> tuple[float, float]:
    """(wall, CPU) seconds that :class:`_Timed` itself adds to one call (its clock reads)."""
    bare = _Nothing()
    t0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(n):
        bare.nothing()
    base_w, base_c = time.perf_counter() - t0, time.thread_time() - c0
    timed = _Timed(bare)
    for _ in range(n):
        timed.nothing()
    return max(timed.seconds - base_w, 0.0) / n, max(timed.cpu_seconds - base_c, 0.0) / n


def _trial_loop(
    folder: Path, seconds: float, record: bool, fmt: str = "mcap", writer: str = "inline"
) -> dict[str, Any]:
    """The stand-in trial loop; returns wall time, recorder time, ticks and messages.

    ``writer``: the scenario's ``recording.writer`` (``inline`` or ``process``). Besides the
    loop's figures: how long opening the recorder blocked (``open_s``), closing it
    (``close_s``: a writer process writes what it still holds, then exits) and the writer
    process's CPU time (``child_cpu_s``, from the rusage of reaped children).
    """
    from scenarios import with_overrides

    scenario = with_overrides(load_scenario("lab_2drone"), {"recording.writer": writer})
    names = tuple(u.name for u in scenario.uavs_by_rank())
    emu = MocapEmulator(
        scenario.mocap, names, scenario.world.capture_volume, mocap_rng(scenario.seed)
    )
    bank = FilterBank.from_scenario(scenario, names)
    pads = np.array([[-0.6, 0.0, 0.9], [0.6, 0.0, 0.9]])
    cmd = np.zeros((2, 4))
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    with (
        LabWorld.create(
            scenario, names, initial_positions=pads, airborne=True, geofence=False
        ) as w,
        contextlib.ExitStack() as stack,
    ):
        t_open = time.perf_counter()
        raw_rec = stack.enter_context(
            open_recorder(folder, scenario if record else _disabled(scenario), fmt=fmt)
        )
        open_s = time.perf_counter() - t_open
        rec = _Timed(raw_rec)
        gt_every = scenario.physics.rate_hz // scenario.recording.ground_truth_hz
        ticks = 0
        t0, c0 = time.perf_counter(), time.thread_time()
        while w.t_s < seconds:
            t = w.t_s
            st = w.state()
            if w.is_tick("mocap"):
                emu.capture(t, st.position_m, st.quaternion_xyzw)
            if ticks % gt_every == 0:  # the trial's pattern (testbed.trial.flight)
                rec.record_ground_truth(t, st)
            if w.is_tick("control"):
                frames = emu.arrived(t)
                if len(frames):
                    bank.update(frames)
                    rec.record_frames(frames)
                est = bank.estimate(t)
                # A P-D loop on the estimates around a slow circle keeps both drones flying
                # inside the capture volume (yaw held near 0, so world = body axes).
                target = pads + 0.3 * np.array([np.cos(0.5 * t), np.sin(0.5 * t), 0.0])
                err = np.where(est.valid[:, None], target - est.position_m, 0.0)
                vel = np.where(est.valid[:, None], est.velocity_m_s, 0.0)
                cmd[:, 0] = np.clip(0.5 * err[:, 1] - 0.35 * vel[:, 1], -1, 1)  # left = +y
                cmd[:, 1] = np.clip(0.5 * err[:, 0] - 0.35 * vel[:, 0], -1, 1)  # forward = +x
                cmd[:, 2] = np.clip(0.6 * err[:, 2], -1, 1)
                w.send_command(cmd)
                rec.record_commands(t, names, cmd)
                rec.record_estimates(t, est)
            w.step()
            ticks += 1
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        messages = sum(raw_rec.counts.values())
        t_close = time.perf_counter()
        stack.close()
        close_s = time.perf_counter() - t_close
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    child_cpu = (children1.ru_utime + children1.ru_stime) - (
        children0.ru_utime + children0.ru_stime
    )
    # The wrapper's own clock reads are not the recorder's: take them out (calibrated).
    over_w, over_c = _timing_overhead()
    by_method = {k: max(v - over_c * rec.calls_by_method[k], 0.0) for k, v in rec.by_method.items()}
    return {
        "open_s": open_s,
        "close_s": close_s,
        "child_cpu_s": child_cpu,
        "by_method_cpu_s": by_method,
        "wall_s": wall - over_w * rec.calls,
        "cpu_s": cpu - over_c * rec.calls,
        "recorder_s": max(rec.seconds - over_w * rec.calls, 0.0),
        "recorder_cpu_s": max(rec.cpu_seconds - over_c * rec.calls, 0.0),
        "timing_overhead_us_per_call": 1e6 * over_c,
        "ticks": ticks,
        "messages": messages,
    }


def _disabled(scenario: Any) -> Any:
    from scenarios import with_overrides

    return with_overrides(scenario, {"recording.enabled": False})


def _read_rates(path: Path) -> tuple[float, float, int]:
    """(decoded, raw) messages per second of CPU time, and the message count."""
    with open_bag(path) as bag:
        t0 = time.thread_time()
        n = sum(1 for _ in bag.messages())
        t_dec = time.thread_time() - t0
        t0 = time.thread_time()
        n_raw = sum(1 for _ in bag.messages(deserialize=False))
        t_raw = time.thread_time() - t0
    return n / t_dec, n_raw / t_raw, n


def _inline_vs_process(tmp: Path, seconds: float, rounds: int) -> dict[str, Any]:
    """The recorder's cost to the recording process, inline against a writer process.

    The recorder's cost to the recording process, bag written inline against by a writer
    process, in alternating runs of the stand-in loop (mcap): medians and [min, max].
    """
    runs: dict[str, list[dict[str, Any]]] = {"inline": [], "process": []}
    _trial_loop(tmp / "warm_process", 0.5, True, "mcap", "process")
    for k in range(rounds):
        for writer in ("inline", "process") if k % 2 == 0 else ("process", "inline"):
            runs[writer].append(_trial_loop(tmp / f"{writer}_{k}", seconds, True, "mcap", writer))
    out: dict[str, Any] = {}
    for writer, rs in runs.items():
        us_msg = [1e6 * r["recorder_cpu_s"] / r["messages"] for r in rs]
        ms_sim = [1e3 * r["recorder_cpu_s"] / seconds for r in rs]
        out[f"us_per_msg_parent_{writer}"] = float(np.median(us_msg))
        out[f"us_per_msg_parent_{writer}_range"] = [min(us_msg), max(us_msg)]
        out[f"recording_ms_per_sim_s_{writer}"] = float(np.median(ms_sim))
        out[f"recording_ms_per_sim_s_{writer}_range"] = [min(ms_sim), max(ms_sim)]
        out[f"recording_share_of_trial_loop_{writer}"] = float(
            np.median([r["recorder_cpu_s"] / r["cpu_s"] for r in rs])
        )
        out[f"open_ms_{writer}"] = float(np.median([1e3 * r["open_s"] for r in rs]))
        out[f"close_ms_{writer}"] = float(np.median([1e3 * r["close_s"] for r in rs]))
        methods = rs[0]["by_method_cpu_s"].keys()
        out[f"recording_ms_per_sim_s_{writer}_by_call"] = {
            m: float(np.median([1e3 * r["by_method_cpu_s"][m] / seconds for r in rs]))
            for m in methods
        }
    out["writer_process_cpu_ms_per_sim_s"] = float(
        np.median([1e3 * r["child_cpu_s"] / seconds for r in runs["process"]])
    )
    out["inline_vs_process_note"] = (
        "recording process's main-thread CPU in the recorder's calls (the process writer packs "
        "and hands over; the writer process's own CPU is writer_process_cpu_ms_per_sim_s, on "
        "the other core, its start-up included); open/close: wall ms, close includes the "
        "writer process finishing"
    )
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    quick = bool(getattr(args, "quick", False))
    seconds = getattr(args, "bags_seconds", None) or (3.0 if quick else 20.0)
    out: dict[str, Any] = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench_bags_"))
    try:
        for fmt in BAG_FORMATS:
            # Warm-up: rosbags generates its (de)serialisers on first use.
            _trial_loop(tmp / f"warm_{fmt}", 0.5, True, fmt)
            r = _trial_loop(tmp / fmt, seconds, True, fmt)
            out[f"write_msgs_per_s_{fmt}"] = r["messages"] / r["recorder_cpu_s"]
            bag = next(p for p in (tmp / fmt).iterdir() if p.name.startswith("trial"))
            dec, raw, n = _read_rates(bag)
            out[f"read_msgs_per_s_{fmt}"] = dec
            out[f"read_raw_msgs_per_s_{fmt}"] = raw
            if fmt == "mcap":
                out["recording_share_of_trial_inline"] = r["recorder_cpu_s"] / r["cpu_s"]
                out["recording_share_of_trial_inline_wall"] = r["recorder_s"] / r["wall_s"]
                out["trial_loop_us_per_tick"] = 1e6 * r["cpu_s"] / r["ticks"]
                out["recorder_us_per_tick"] = 1e6 * r["recorder_cpu_s"] / r["ticks"]
                out["timing_overhead_us_per_call"] = r["timing_overhead_us_per_call"]
                out["messages_per_sim_s"] = r["messages"] / seconds
                with open_bag(bag) as b:
                    t0 = time.thread_time()
                    read_recorded(b)
                    out["replay_read_msgs_per_s"] = n / (time.thread_time() - t0)
        out.update(_inline_vs_process(tmp, seconds, rounds=2 if quick else 3))
        base = _trial_loop(tmp / "none", seconds, False)
        out["trial_loop_unrecorded_us_per_tick"] = 1e6 * base["cpu_s"] / base["ticks"]
        # The same share seen from outside: the loop with recording against without (noisier).
        out["recording_overhead_vs_unrecorded"] = 1.0 - (
            out["trial_loop_unrecorded_us_per_tick"] / out["trial_loop_us_per_tick"]
        )
        out["simulated_s"] = seconds
        out["recording_share_of_trial"] = out["recording_share_of_trial_loop_process"]
        out["recording_share_note"] = (
            "the default (process) writer's share; _inline: the inline writer's; in a 2-drone "
            "LabWorld + mocap + filter loop calling the recorder as the trial does (module doc; "
            "testbed bench trial has the trial itself)"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
