"""A short simulated flight recorded by the recorder (a helper of the replay and fit tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap.emulator import MocapEmulator
from mocap.filters import FilterBank
from scenarios import Scenario
from testbed.drone import LabWorld
from testbed.recorder import open_recorder


def command_profile(t: float, i: int) -> np.ndarray:
    """Steps and ramps on every axis, different per drone; columns in the drone's order."""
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


def fly_and_record(scenario: Scenario, folder: Path, seconds: float, fmt: str = "mcap") -> Path:
    """Fly the scenario's drones from hover with :func:`command_profile`; return the bag path."""
    names = tuple(u.name for u in scenario.uavs_by_rank())
    pads = np.array([[-0.5, 0.0, 0.9], [0.5, 0.0, 0.9]])[: len(names)]
    emu = MocapEmulator.from_scenario(scenario)
    bank = FilterBank.from_scenario(scenario, names)
    with (
        LabWorld.create(
            scenario, names, initial_positions=pads, airborne=True, geofence=False
        ) as w,
        open_recorder(folder, scenario, fmt=fmt) as rec,
    ):
        order = [emu.bodies.index(n) for n in names]
        while w.t_s < seconds:
            t = w.t_s
            st = w.state()
            if w.is_tick("mocap"):
                pos = np.zeros((len(emu.bodies), 3))
                quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(emu.bodies), 1))
                pos[order] = st.position_m
                quat[order] = st.quaternion_xyzw
                emu.capture(t, pos, quat)
            frames = emu.arrived(t)
            if len(frames):
                rec.record_frames(frames)
                bank.update(frames)
            rec.record_ground_truth(t, st)
            if w.is_tick("control"):
                cmd = np.array([command_profile(t, i) for i in range(len(names))])
                w.send_command(cmd)
                rec.record_commands(t, names, cmd)
                rec.record_estimates(t, bank.estimate(t))
            w.step()
        assert rec.path is not None
        return rec.path
