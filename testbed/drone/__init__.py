"""The AR.Drone 2.0 in PyBullet: airframe, firmware emulation, command link, lab world, safety.

Public API (see :mod:`testbed.drone.world` for signatures and command signs)::

    from testbed.drone import LabWorld, DroneStart, MultiRateClock, Mode, WorldState, CrashEvent
"""

from testbed.drone.clock import MultiRateClock, RateError
from testbed.drone.state import NAVDATA_STATE, CrashEvent, DroneStart, Mode, WorldState
from testbed.drone.world import LabWorld

__all__ = [
    "NAVDATA_STATE",
    "CrashEvent",
    "DroneStart",
    "LabWorld",
    "Mode",
    "MultiRateClock",
    "RateError",
    "WorldState",
]
