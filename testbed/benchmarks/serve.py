"""``testbed bench serve``: what ``testbed serve`` costs, and how fast it can run.

Everything real: a private ``roscore``, ``testbed serve`` as its own process, and
``rosbag record -a`` subscribed to every topic (a lab records its graph; subscribers are what
makes a publisher serialise and send). Two drones (``lab_2drone``).

- ``cpu_share_real_time_2_drones``: CPU seconds of the serve process and of its bag writer
  process while serving (after their start-up), per wall second, at real time. Target: at most
  :data:`TARGET_CPU_SHARE` of one core. ``cpu_share_serve_process`` and
  ``cpu_share_bag_writer`` are the two parts. On a machine too busy for serve to keep up
  (``real_time_kept_up`` false) a wall second holds less than a simulated second of work:
  ``cpu_s_per_simulated_s`` (the same CPU seconds per simulated second) is then the figure
  to compare; when serve keeps up the two are equal.
- ``unpaced_real_time_factor``: on sim time, serve unpaced (a factor far above what it
  reaches): simulated seconds per wall second it achieved.
- ``max_real_time_factor`` (not with ``--quick``): the highest factor serve is seen to keep
  up with: paced runs on sim time at :data:`KEEP_UP_FRACTIONS` of the unpaced factor, highest
  first; the first that never fell behind by more than
  :data:`testbed.ros.serve_node.KEEP_UP_LAG_S` (0 when none did).
  ``max_real_time_factor_fraction`` is its fraction of the unpaced factor. An unpaced burst
  is not a pace: a whole run at a factor also has ``rosbag record`` and the ROS plumbing
  keep up, on the same two cores.
- ``latency_ms_p50``, ``latency_ms_p99``: from a mocap message's arrival to the command it
  causes, measured by the ROS plant (:func:`testbed.ros.plant.measure_latency`) in its own
  process against the served lab, when that module is there (not with ``--quick``).

The machine is shared: figures swing with its load, which is reported (``load_avg_1min``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from scenarios import InputError
from testbed.ros.graph import MasterClient
from testbed.ros.master import RosMaster, wait_for_master

NAME = "serve"
HELP = "testbed serve: CPU share of one core at real time (2 drones), highest real-time factor"
TARGET_CPU_SHARE = 0.25
SCENARIO = "lab_2drone"
UNPACED_FACTOR = 1000.0
# Paced runs at these fractions of the unpaced factor, highest first, find the highest kept.
KEEP_UP_FRACTIONS = (0.8, 0.65, 0.5, 0.35, 0.25)
READY_PARAM = "/testbed_serve/ready"
READY_TIMEOUT_S = 180.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add this benchmark's options to the ``testbed bench`` parser."""
    parser.add_argument(
        "--serve-seconds",
        type=float,
        default=None,
        help="simulated seconds of each serve run (default 20, 4 with --quick)",
    )


def _serve(
    master: RosMaster, folder: Path, duration_s: float, factor: float | None
) -> dict[str, Any]:
    """One ``testbed serve --duration`` run; its summary."""
    out = folder / f"serve-{len(list(folder.glob('serve-*')))}"
    argv = [sys.executable, "-m", "testbed", "serve", SCENARIO, "--quiet"]
    argv += ["--duration", f"{duration_s:g}", "--out", str(out)]
    if factor is not None:
        argv += ["--real-time-factor", f"{factor:g}"]
    log = out.with_suffix(".log")
    with log.open("wb") as f:
        proc = subprocess.run(argv, env=master.env(), stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-3:]
        raise RuntimeError(f"testbed serve exited {proc.returncode}: {' | '.join(tail)}")
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary


def _recorder(master: RosMaster, folder: Path) -> subprocess.Popen[bytes]:
    """``rosbag record -a`` into ``folder``: a subscriber to every served topic."""
    return subprocess.Popen(
        ["rosbag", "record", "-a", "-q", "-O", str(folder / "all.bag")],
        env=master.env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _latency(master: RosMaster, folder: Path, seconds: float) -> dict[str, Any]:
    """The ROS plant's latency figures against a served lab (both in their own processes)."""
    try:
        import testbed.ros.plant as plant
    except ImportError:
        return {}
    if not hasattr(plant, "measure_latency"):
        return {}
    client = MasterClient(master.uri)
    out = folder / "serve-latency"
    serve = subprocess.Popen(
        [sys.executable, "-m", "testbed", "serve", SCENARIO, "--quiet", "--out", str(out)],
        env=master.env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while client.get_param(READY_PARAM) is not True:
            if serve.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("testbed serve did not get ready for the latency run")
            time.sleep(0.2)
        code = (
            "import json, sys; from scenarios import load_scenario; "
            "from testbed.ros.plant import measure_latency; "
            "from testbed.ros.topics import driver_topics, resolve_topic_map; "
            f"s = load_scenario({SCENARIO!r}); "
            "t = driver_topics(resolve_topic_map(s, None), [u.name for u in s.uavs]); "
            f"print(json.dumps(measure_latency(s, t, {seconds!r})))"
        )
        done = subprocess.run(
            [sys.executable, "-c", code], env=master.env(), capture_output=True, text=True
        )
        if done.returncode != 0:
            tail = done.stderr.strip().splitlines()[-1:] or ["(no output)"]
            raise RuntimeError(f"measure_latency failed: {tail[0]}")
        figures: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    finally:
        serve.send_signal(signal.SIGTERM)
        serve.wait(timeout=120)
    return {k: figures[k] for k in ("latency_ms_p50", "latency_ms_p99") if k in figures}


def _highest_kept(
    master: RosMaster, folder: Path, seconds: float, unpaced: float
) -> dict[str, float]:
    """The highest of :data:`KEEP_UP_FRACTIONS` of ``unpaced`` that a paced run kept up with."""
    for fraction in KEEP_UP_FRACTIONS:
        factor = round(fraction * unpaced, 2)
        if factor <= 1.0:
            break
        if bool(_serve(master, folder, seconds, factor)["kept_up"]):
            return {"max_real_time_factor": factor, "max_real_time_factor_fraction": fraction}
    return {"max_real_time_factor": 0.0, "max_real_time_factor_fraction": 0.0}


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Measure and return the figures (see the module doc)."""
    quick = bool(getattr(args, "quick", False))
    seconds = getattr(args, "serve_seconds", None) or (4.0 if quick else 20.0)
    if not 0 < seconds < 3600:
        raise InputError(f"--serve-seconds: {seconds}; expected 0 to 3600 simulated seconds")
    with tempfile.TemporaryDirectory(prefix="bench-serve-") as tmp:
        folder = Path(tmp)
        with RosMaster.start(folder / "roscore") as master:
            wait_for_master(master.uri, 10.0)
            client = MasterClient(master.uri)
            rec = _recorder(master, folder)
            try:
                real = _serve(master, folder, seconds, None)
                client.set_param("/use_sim_time", True)
                fast = _serve(master, folder, seconds, UNPACED_FACTOR)
                unpaced = float(fast["achieved_real_time_factor"])
                out: dict[str, Any] = {"unpaced_real_time_factor": unpaced}
                if not quick:
                    out.update(_highest_kept(master, folder, seconds, unpaced))
                client.delete_param("/use_sim_time")
            finally:
                _stop(rec)
            # The latency run starts one more served lab and a plant: not in a smoke run.
            latency = {} if quick else _latency(master, folder, min(seconds, 5.0))
    wall = float(real["wall_s_serving"])
    serve_share = float(real["cpu_s"]) / wall
    writer_share = float(real["writer_cpu_s_serving"]) / wall
    figures: dict[str, Any] = {
        "cpu_share_real_time_2_drones": serve_share + writer_share,
        "cpu_share_serve_process": serve_share,
        "cpu_share_bag_writer": writer_share,
        "cpu_s_per_simulated_s": (float(real["cpu_s"]) + float(real["writer_cpu_s_serving"]))
        / float(real["sim_s"]),
        "cpu_share_target": TARGET_CPU_SHARE,
        "real_time_kept_up": bool(real["kept_up"]),
        **out,
        **latency,
        "serve_sim_s": seconds,
        "load_avg_1min": os.getloadavg()[0],
    }
    return figures
