"""Step-command flights of one simulated drone, per axis, for identification.

``fly_axis(scenario, axis) -> AxisFlight`` flies a fresh one-drone world: airborne hover, then
a doublet of full commands on that axis (a step up, a step the other way, a step back), sent
at every command tick, and returns the time series :mod:`testbed.identification.model` fits.
The capture-volume geofence is off for these flights (a drag doublet needs metres of room).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from scenarios import InputError, Scenario
from testbed.drone.world import LabWorld

FloatArray = NDArray[np.float64]

# Per axis: command column, the doublet's segment lengths (s) and the hover before it.
DOUBLETS: dict[str, tuple[int, tuple[float, ...]]] = {
    "roll": (0, (0.8, 0.8, 0.8)),
    "pitch": (1, (0.8, 0.8, 0.8)),
    "vz": (2, (1.5, 2.5, 1.5)),
    "yaw_rate": (3, (0.6, 0.6, 0.6)),
    "vx_drag": (1, (1.0, 2.0, 1.0)),
}
LEAD_IN_S = 0.5
TAIL_S = 0.5


@dataclass(frozen=True)
class AxisFlight:
    """Recorded series of one step flight, sampled at every physics tick.

    Attributes:
        axis: the identified axis (a key of :data:`DOUBLETS`).
        t_s: (k,) times; command (k, 4) as applied by the firmware; euler_rad (k, 3);
        body_rates_rad_s (k, 3); velocity_m_s (k, 3); position_m (k, 3).
        window_s: the span the first-order model applies to (the doublet itself).
    """

    axis: str
    t_s: FloatArray
    command: FloatArray
    euler_rad: FloatArray
    body_rates_rad_s: FloatArray
    velocity_m_s: FloatArray
    position_m: FloatArray
    window_s: tuple[float, float]


def doublet(axis: str, t_s: float, amplitude: float = 1.0) -> FloatArray:
    """The (4,) command of ``axis``'s doublet at time ``t_s``."""
    col, segments = DOUBLETS[axis]
    cmd = np.zeros(4)
    edges = LEAD_IN_S + np.cumsum((0.0, *segments))
    for k in range(len(segments)):
        if edges[k] <= t_s < edges[k + 1]:
            cmd[col] = amplitude * (1.0 if k % 2 == 0 else -1.0)
    return cmd


def fly_axis(
    scenario: Scenario, axis: str, amplitude: float = 1.0, gui: bool = False
) -> AxisFlight:
    """Fly ``axis``'s doublet on one airborne drone at the capture volume's centre."""
    if axis not in DOUBLETS:
        raise InputError(f"axis: {axis!r}; expected one of {', '.join(DOUBLETS)}")
    _, segments = DOUBLETS[axis]
    duration = LEAD_IN_S + sum(segments) + TAIL_S
    lo = np.asarray(scenario.world.capture_volume.min_m)
    hi = np.asarray(scenario.world.capture_volume.max_m)
    start = 0.5 * (lo + hi)
    start[2] = max(scenario.firmware.takeoff_altitude_m, 0.9) if axis == "vz" else start[2]
    # Row k: the state at t_k and the command the firmware applies during [t_k, t_k+1),
    # the zero-order-hold pairing the first-order fit assumes.
    rows: list[tuple[float, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = []
    with LabWorld.create(
        scenario, 1, initial_positions=start[None, :], airborne=True, geofence=False, gui=gui
    ) as world:
        ticks = round(duration * scenario.physics.rate_hz)
        s = world.state()
        for _ in range(ticks):
            if world.is_tick("command"):
                world.send_command(doublet(axis, world.t_s, amplitude)[None, :])
            world.step()
            rows.append(
                (
                    s.t_s,
                    world.firmware.command[0].copy(),
                    s.euler_rad[0],
                    s.body_rates_rad_s[0],
                    s.velocity_m_s[0],
                    s.position_m[0],
                )
            )
            s = world.state()
    t = np.array([r[0] for r in rows])
    end = LEAD_IN_S + sum(segments)
    return AxisFlight(
        axis=axis,
        t_s=t,
        command=np.array([r[1] for r in rows]),
        euler_rad=np.array([r[2] for r in rows]),
        body_rates_rad_s=np.array([r[3] for r in rows]),
        velocity_m_s=np.array([r[4] for r in rows]),
        position_m=np.array([r[5] for r in rows]),
        window_s=(LEAD_IN_S - 0.3, end),
    )
