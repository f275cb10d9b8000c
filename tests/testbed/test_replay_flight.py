"""A short simulated flight recorded by the recorder (a helper of the replay and fit tests)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mocap.emulator import MocapEmulator, mocap_rng
from mocap.filters import FilterBank
from scenarios import Scenario
from testbed.drone import LabWorld
from testbed.drone.state import WorldState
from testbed.recorder import Recorder, open_recorder

Profile = Callable[[float, int], np.ndarray]


def command_profile(t: float, i: int) -> np.ndarray:
    """Steps on every axis, different per drone, hover phases included; drone column order."""
    phase = int(t / 0.75) + i
    pattern = np.array(
        [
            [0.4, 0.0, 0.0, 0.0],
            [0.0, -0.4, 0.3, 0.0],
            [-0.3, 0.3, 0.0, 0.5],
            [0.0, 0.0, -0.3, -0.5],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )
    return pattern[phase % len(pattern)]


def excitation_profile(t: float, i: int) -> np.ndarray:
    """One axis at a time (4 s each), steps of +-0.5 every second; never all zero (no hover)."""
    axis = min(int(t / 4.0), 3)
    k = int(t)
    c = np.zeros(4)
    c[axis] = 0.5 if k % 2 == 0 else -0.5
    return c


def sense_and_record(
    w: LabWorld, emu: MocapEmulator, bank: FilterBank, rec: Recorder
) -> WorldState:
    """One tick's sensing, as the trial does it: mocap capture at mocap ticks, arrived frames
    into the filters, frames and ground truth into the bag. Returns the world state."""
    t = w.t_s
    st = w.state()
    assert not st.crashed.any(), st.crash_reason
    if w.is_tick("mocap"):
        emu.capture(t, st.position_m, st.quaternion_xyzw)
    frames = emu.arrived(t)
    if len(frames):
        rec.record_frames(frames)
        bank.update(frames)
    rec.record_ground_truth(t, st)
    return st


def fly_and_record(
    scenario: Scenario,
    folder: Path,
    seconds: float,
    fmt: str = "mcap",
    names: Sequence[str] | None = None,
    profile: Profile = command_profile,
) -> Path:
    """Fly drones from hover with ``profile`` (recording all), return the bag path."""
    names = tuple(names or (u.name for u in scenario.uavs_by_rank()))
    pads = np.array([[-0.6, 0.0, 0.9], [0.6, 0.0, 0.9]])[: len(names)]
    emu = MocapEmulator(
        scenario.mocap, names, scenario.world.capture_volume, mocap_rng(scenario.seed)
    )
    bank = FilterBank.from_scenario(scenario, names)
    with (
        LabWorld.create(
            scenario, names, initial_positions=pads, airborne=True, geofence=False
        ) as w,
        open_recorder(folder, scenario, fmt=fmt) as rec,
    ):
        while w.t_s < seconds:
            t = w.t_s
            sense_and_record(w, emu, bank, rec)
            if w.is_tick("control"):
                cmd = np.array([profile(t, i) for i in range(len(names))])
                w.send_command(cmd)
                rec.record_commands(t, names, cmd)
                rec.record_estimates(t, bank.estimate(t))
            w.step()
        assert rec.path is not None
        return rec.path
