"""``testbed bench physics``: real-time factor of the lab world, with and without the firmware.

For 1, 2 and 4 drones the world flies hover then a waypoint circuit (a simple P position loop
at the control rate sends the commands), with the firmware emulation, command link and
safety checks. Beside it, a bare PyBullet loop with the same bodies, the same force, torque
and state-read calls made the same way (functions bound once, client ids positional) but no
firmware, link or safety gives the reference; ``ratio_2_drones`` = world RTF / bare RTF for
two drones (the share of PyBullet's own speed the world keeps).

RTF = simulated seconds per wall second (``rtf_*``); ``cpu_rtf_*`` divides by the process's CPU
time instead, which is steadier on a machine shared with other work. Each case runs
``REPEATS`` times and the best run is reported (the others were slowed by other work).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from scenarios import Scenario, load_scenario
from testbed.drone import LabWorld, scene
from testbed.drone.airframe import Airframe

NAME = "physics"
HELP = "real-time factor of the PyBullet lab world (1, 2, 4 drones) against a bare PyBullet loop"

WAYPOINT_GAIN = 0.8  # command per metre of position error (a crude P loop, enough to fly)
REPEATS = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add this benchmark's options to the ``testbed bench`` parser."""
    parser.add_argument(
        "--physics-scenario", default="lab_2drone", help="scenario for bench physics"
    )


def _positions(s: Scenario, n: int) -> np.ndarray:
    xs = np.linspace(-1.2, 1.2, n) if n > 1 else np.zeros(1)
    return np.stack((xs, np.zeros(n), np.full(n, 0.8)), axis=1)


def _waypoints(n: int, t_s: float, start: np.ndarray) -> np.ndarray:
    # Each drone flies a 0.3 m square around its start, 2 s per leg.
    corners = np.array([[0.3, 0.0], [0.3, 0.3], [0.0, 0.3], [0.0, 0.0]])
    leg = int(t_s // 2.0) % 4
    out = start.copy()
    out[:, :2] += corners[leg]
    return out


def time_world(s: Scenario, n: int, seconds: float) -> tuple[float, float]:
    """(wall RTF, CPU RTF) of ``n`` drones hovering (first quarter) then flying waypoints."""
    start = _positions(s, n)
    with LabWorld.create(s, n, initial_positions=start, airborne=True) as world:
        ticks = round(seconds * s.physics.rate_hz)
        hover_ticks = ticks // 4
        cmd = np.zeros((n, 4))
        wall0, cpu0 = time.perf_counter(), time.process_time()
        for k in range(ticks):
            if world.is_tick("control"):
                if k < hover_ticks:
                    cmd[:] = 0.0
                else:
                    st = world.state()
                    err = _waypoints(n, world.t_s, start) - st.position_m
                    yaw = st.yaw_rad
                    fwd = np.cos(yaw) * err[:, 0] + np.sin(yaw) * err[:, 1]
                    left = -np.sin(yaw) * err[:, 0] + np.cos(yaw) * err[:, 1]
                    cmd[:, 0] = np.clip(WAYPOINT_GAIN * left - 0.5 * st.velocity_m_s[:, 1], -1, 1)
                    cmd[:, 1] = np.clip(WAYPOINT_GAIN * fwd - 0.5 * st.velocity_m_s[:, 0], -1, 1)
                    cmd[:, 2] = np.clip(WAYPOINT_GAIN * err[:, 2], -1, 1)
                world.send_command(cmd)
            world.step()
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        if world.crashed.any():
            raise RuntimeError(f"bench physics: a drone crashed: {world.crash_reason}")
    return seconds / wall, seconds / max(cpu, 1e-9)


def time_bare(s: Scenario, n: int, seconds: float) -> tuple[float, float]:
    """The same bodies, forces and state reads in a plain PyBullet loop (hover force only).

    The PyBullet calls are made as :meth:`testbed.drone.LabWorld.step` makes them (functions
    bound once, client ids positional: keyword parsing costs about 0.7 us a call), so that
    the ratio to the world measures the world's own work, not a slower way of calling.

    Args:
        s: the scenario (physics rate, gravity, airframe, field markers).
        n: drones.
        seconds: simulated time, seconds.

    Returns:
        (simulated s per wall s, simulated s per CPU s of this process).
    """
    pb = scene.pb
    airframe = Airframe.from_section(s.drone)
    client = scene.connect(False)
    try:
        scene.configure(client, s.physics.rate_hz, s.physics.gravity_m_s2)
        scene.add_floor(client)
        scene.add_field_markers(client, s)
        start = _positions(s, n)
        bodies = [
            scene.add_drone(client, airframe, start[i], np.array([0.0, 0.0, 0.0, 1.0]), i)
            for i in range(n)
        ]
        weight = [0.0, 0.0, airframe.mass_kg * s.physics.gravity_m_s2]
        no_torque = [0.0, 0.0, 0.0]
        ticks = round(seconds * s.physics.rate_hz)
        apply_force, apply_torque = pb.applyExternalForce, pb.applyExternalTorque
        get_pose, get_vel, step = (
            pb.getBasePositionAndOrientation,
            pb.getBaseVelocity,
            pb.stepSimulation,
        )
        world_frame = pb.WORLD_FRAME
        pos = [get_pose(b, client)[0] for b in bodies]
        wall0, cpu0 = time.perf_counter(), time.process_time()
        for _ in range(ticks):
            for i, b in enumerate(bodies):
                apply_force(b, -1, weight, pos[i], world_frame, client)
                apply_torque(b, -1, no_torque, world_frame, client)
            step(client)
            for i, b in enumerate(bodies):
                pos[i] = get_pose(b, client)[0]
                get_vel(b, client)
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
    finally:
        pb.disconnect(physicsClientId=client)
    return seconds / wall, seconds / max(cpu, 1e-9)


def _best(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return max(r[0] for r in runs), max(r[1] for r in runs)


def run(args: argparse.Namespace) -> dict[str, float]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    s = load_scenario(getattr(args, "physics_scenario", "lab_2drone"))
    seconds = 2.0 if args.quick else 10.0
    repeats = 1 if args.quick else REPEATS
    out: dict[str, float] = {}
    for n, key in ((1, "rtf_1_drone"), (2, "rtf_2_drones"), (4, "rtf_4_drones")):
        wall, cpu = _best([time_world(s, n, seconds) for _ in range(repeats)])
        out[key] = wall
        out[f"cpu_{key}"] = cpu
    wall, cpu = _best([time_bare(s, 2, seconds) for _ in range(repeats)])
    out["rtf_bare_2_drones"] = wall
    out["cpu_rtf_bare_2_drones"] = cpu
    out["ratio_2_drones"] = out["rtf_2_drones"] / wall
    out["physics_hz"] = float(s.physics.rate_hz)
    out["firmware_hz"] = float(s.firmware.rate_hz)
    out["simulated_s_per_run"] = seconds
    out["runs_per_case"] = float(repeats)
    return out
