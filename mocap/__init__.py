"""The lab's motion capture, emulated and filtered; ROS pose messages of its frames.

Imports only :mod:`scenarios` (never PyBullet or the testbed)::

    from mocap import Frame, FrameBatch, MocapEmulator, FilterBank
    emu = MocapEmulator.from_scenario(scenario)          # bodies = scenario's UAV names
    bank = FilterBank.from_scenario(scenario)
    emu.capture(t, positions, quaternions)               # at each mocap tick: (n, 3), (n, 4)
    bank.update(emu.arrived(t_now))                      # frames that have arrived by t_now
    est = bank.estimate(t_now)                           # est.position_m (n, 3), est.yaw_rad (n,)

Frame <-> ``geometry_msgs/PoseStamped``: :mod:`mocap.bags.rosmsg`.
"""

from mocap.emulator import EmulatorCounts, MocapEmulator, mocap_rng
from mocap.filters import Estimate, FilterBank, NoiseModel
from mocap.frames import Frame, FrameBatch, quaternion_from_yaw, yaw_from_quaternion

__all__ = [
    "EmulatorCounts",
    "Estimate",
    "FilterBank",
    "Frame",
    "FrameBatch",
    "MocapEmulator",
    "NoiseModel",
    "mocap_rng",
    "quaternion_from_yaw",
    "yaw_from_quaternion",
]
