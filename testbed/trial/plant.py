"""What a trial needs of the lab, behind one interface: the simulated lab or the ROS graph.

The trial (:class:`testbed.trial.flight.FlightLoop`: filters, PD control, safety, recording
and summary) talks to its plant only through :class:`Plant`::

    plant.start()            # the events begin now (after setup, e.g. training the team)
    t = plant.sense()        # the plant's own work at this event; the control time when due
    frames = plant.arrived() # mocap frames that arrived since the last call (FrameBatch)
    plant.send_command(cmd)  # (n, 4) normalised cmd_vel values, one row per drone
    plant.takeoff() / land() / reset()   # ardrone_autonomy's requests
    plant.navdata()          # firmware state and battery per drone
    plant.truth()            # the true state (simulation), None on a real lab
    plant.advance()          # on to the next event (physics ticks, or the wall or /clock)

:class:`SimPlant` is today's simulated lab (a :class:`testbed.drone.LabWorld` and its
:class:`mocap.MocapEmulator`, stepped tick by tick between events); ``testbed.ros.plant``
has the plant that is whatever answers on the lab's ROS topics. Arrays have one row per
drone in team order (the scenario's ``[[uavs]]``), ENU metres, yaw about +z.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mocap import FrameBatch, MocapEmulator, mocap_rng
from scenarios import Scenario
from scenarios.streams import Stream
from testbed.drone import CrashEvent, LabWorld
from testbed.drone.kernels import min_pair_distance
from testbed.drone.state import WorldState

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

# The mocap sub-stream of a trial (the registry: scenarios.streams).
STREAM_TRIAL_MOCAP = Stream.TRIAL_MOCAP


class DroneCrashError(RuntimeError):
    """A drone crashed (geofence, collision, flip, hard landing); the message is its reason."""

    def __init__(self, event: CrashEvent) -> None:
        super().__init__(f"{event.name} at t = {event.t_s:.2f} s: {event.reason}")
        self.event = event


class PlantLostError(RuntimeError):
    """The plant stopped answering (a driver or the master gone); the message says which."""


class SafetyStopError(RuntimeError):
    """A safety rule landed drones (mocap silence, low battery, geofence, no take-off).

    The message is the rule and the drones.
    """


@dataclass(frozen=True)
class Navdata:
    """What each drone's firmware reports.

    Attributes:
        mode: (n,) int8 :class:`testbed.drone.Mode` values (landed, taking off, ...).
        battery_percent: (n,) battery charge in percent; NaN where the plant has none.
    """

    mode: NDArray[np.int8]
    battery_percent: FloatArray


class Plant(Protocol):
    """The lab as the trial sees it (see the module doc).

    Times in seconds on the plant's clock (simulation time, or the ROS clock since the plant
    started).
    """

    names: tuple[str, ...]
    # The smallest distance between two drones seen so far (m; inf for one drone); settable,
    # so that a caller can count afresh for one manoeuvre.
    min_separation_m: float

    @property
    def t_s(self) -> float:
        """The plant's time now, seconds."""
        ...

    @property
    def event(self) -> int:
        """An index of the current event, increasing with each :meth:`advance`."""
        ...

    @property
    def floor_z_m(self) -> float:
        """A landed drone's body height above the floor, m."""
        ...

    def deadline_s(self, seconds: float) -> float:
        """The plant time ``seconds`` from now, on the plant's own time grid."""
        ...

    def start(self) -> None:
        """Begin the plant's events now (after any setup, e.g. training the team)."""
        ...

    def sense(self) -> float | None:
        """Do the plant's own work due at the current event (once per event).

        Returns:
            The control time (s) when the control loop is due at this event, else None.
        """
        ...

    def arrived(self) -> FrameBatch:
        """Mocap frames that arrived since the last call, in arrival order."""
        ...

    def positions_m(self) -> FloatArray:
        """(n, 3) m: where the drones are: the truth in simulation, the last mocap pose else."""
        ...

    def truth(self) -> WorldState | None:
        """The true state at the current event; None where there is no ground truth."""
        ...

    def navdata(self) -> Navdata:
        """Each drone's firmware state and battery at the current event."""
        ...

    def send_command(self, command: FloatArray) -> None:
        """Send (n, 4) normalised commands (cmd_vel: pitch, roll, climb, yaw rate in [-1, 1])."""
        ...

    def takeoff(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to take off."""
        ...

    def land(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to land."""
        ...

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to leave emergency."""
        ...

    def show_targets(self, points_m: FloatArray) -> None:
        """Show target points (k, 3) where the plant can (the simulation's GUI)."""
        ...

    def advance(self) -> None:
        """Run the plant to its next event.

        Raises:
            DroneCrashError: a simulated drone crashed.
            PlantLostError: the plant stopped answering.
            SafetyStopError: a safety rule landed drones.
        """
        ...

    def mocap_counts(self) -> dict[str, int]:
        """Frames captured (or received), lost (or outside the volume) and occluded."""
        ...

    def link_counts(self) -> dict[str, int]:
        """Command packets sent and lost on the link."""
        ...

    def figures(self) -> dict[str, object]:
        """The plant's own figures for the trial summary (``plant``: its kind, and more)."""
        ...

    def close(self) -> None:
        """Release the plant (idempotent)."""
        ...


class SimPlant:
    """The simulated lab: a :class:`LabWorld` and the trial's :class:`MocapEmulator`.

    Between events the world is stepped several physics ticks at a time (to the next tick
    of the mocap, control or ground-truth loop, or a gust edge), so that the Python
    overhead per physics tick stays small. ``on_truth(t_s, state)`` receives the true state
    at every ground-truth tick (the bag's ground truth), when given.
    """

    def __init__(
        self,
        scenario: Scenario,
        world: LabWorld,
        emulator: MocapEmulator,
        *,
        on_truth: Callable[[float, WorldState], None] | None = None,
        pace: bool = False,
    ) -> None:
        self.s = scenario
        self.world = world
        self.emulator = emulator
        self.names = world.names
        self.n = world.n
        self.pace = pace
        self._on_truth = on_truth
        clock = world.clock
        self._rate = scenario.physics.rate_hz
        self._dt = clock.dt_s()
        self._d_mocap = clock.divisor("mocap")
        self._d_control = clock.divisor("control")
        self._d_gt = clock.divisor("ground_truth")
        f = scenario.faults
        self._gust_on = round(f.gust_start_s * self._rate) if f.gust_duration_s > 0 else -1
        self._gust_off = round((f.gust_start_s + f.gust_duration_s) * self._rate)
        self._gust_force = np.asarray(f.gust_force_n, dtype=float)
        self._min_sep = math.inf
        self._state: WorldState | None = None  # the state read at the current event
        self._state_tick = -1
        self._wall0 = time.perf_counter()

    @classmethod
    def create(
        cls,
        scenario: Scenario,
        *,
        gui: bool = False,
        on_truth: Callable[[float, WorldState], None] | None = None,
    ) -> SimPlant:
        """The lab world with the scenario's UAVs on their pads and the trial's mocap."""
        names = [u.name for u in scenario.uavs]
        world = LabWorld.create(scenario, names, gui=gui)
        try:
            emulator = MocapEmulator(
                scenario.mocap,
                names,
                scenario.world.capture_volume,
                mocap_rng(scenario.seed, STREAM_TRIAL_MOCAP),
            )
        except BaseException:
            world.close()
            raise
        return cls(scenario, world, emulator, on_truth=on_truth, pace=gui)

    def close(self) -> None:
        """Release the plant (idempotent)."""
        self.world.close()

    # -- time ------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """The plant's time now, seconds."""
        return self.world.t_s

    @property
    def event(self) -> int:
        """An index of the current event, increasing with each :meth:`advance`."""
        return self.world.tick

    @property
    def min_separation_m(self) -> float:
        """The closest two drones may come before the safety check calls it a crash, m."""
        return self._min_sep

    @min_separation_m.setter
    def min_separation_m(self, value: float) -> None:
        self._min_sep = value

    @property
    def floor_z_m(self) -> float:
        """A landed drone's body height above the floor, m."""
        return self.world.airframe.hull_half_height_m

    def deadline_s(self, seconds: float) -> float:
        # On the tick grid, so that "before the deadline" counts whole physics ticks.
        """The plant time ``seconds`` from now, on the plant's own time grid."""
        return (self.world.tick + round(seconds * self._rate)) * self._dt

    def start(self) -> None:
        """Begin the plant's events now (after any setup, e.g. training the team)."""
        pass  # simulated time stands still while nothing steps it

    def _ticks_to_next_event(self, tick: int) -> int:
        nxt = min(
            self._d_mocap - tick % self._d_mocap,
            self._d_control - tick % self._d_control,
            self._d_gt - tick % self._d_gt if self._on_truth is not None else 1 << 30,
        )
        for edge in (self._gust_on, self._gust_off):
            if tick < edge:
                nxt = min(nxt, edge - tick)
        return nxt

    # -- one event -------------------------------------------------------------------------
    def _current_state(self) -> WorldState:
        w = self.world
        if self._state is None or self._state_tick != w.tick:
            self._state = w.state()
            self._state_tick = w.tick
        return self._state

    def sense(self) -> float | None:
        """Do the plant's own work due at the current event (once per event)."""
        w = self.world
        tick = w.tick
        t = tick / self._rate
        if tick == self._gust_on:
            w.set_external_force(self._gust_force)
            log.info("t=%.2f s: gust %s N on", t, self._gust_force.tolist())
        elif tick == self._gust_off and self._gust_on >= 0:
            w.set_external_force(np.zeros(3))
            log.info("t=%.2f s: gust off", t)
        record_gt = self._on_truth is not None and tick % self._d_gt == 0
        control = tick % self._d_control == 0
        if tick % self._d_mocap == 0:
            if control or record_gt:
                st = self._current_state()  # needed below anyway
                pos, quat = st.position_m, st.quaternion_xyzw
            else:
                pos, quat = w.poses()
            self.emulator.capture(t, pos, quat)
            if self.n > 1:
                closest = min_pair_distance(pos)
                if closest < self._min_sep:
                    self._min_sep = closest
        if record_gt and self._on_truth is not None:
            self._on_truth(t, self._current_state())
        return t if control else None

    def arrived(self) -> FrameBatch:
        """Mocap frames that arrived since the last call, in arrival order."""
        return self.emulator.arrived(self.world.tick / self._rate)

    def positions_m(self) -> FloatArray:
        """(n, 3) m: the drones' true positions."""
        return self._current_state().position_m

    def truth(self) -> WorldState:
        """The true state at the current event."""
        return self._current_state()

    def navdata(self) -> Navdata:
        """Each drone's firmware state and battery at the current event."""
        st = self._current_state()
        return Navdata(st.mode, np.full(self.n, math.nan))

    # -- ground station --------------------------------------------------------------------
    def send_command(self, command: FloatArray) -> None:
        """Send (n, 4) normalised commands (cmd_vel: pitch, roll, climb, yaw rate in [-1, 1])."""
        self.world.send_command(command)

    def takeoff(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to take off."""
        self.world.takeoff(mask)

    def land(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to land."""
        self.world.land(mask)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Ask the (masked, default all) drones to leave emergency."""
        self.world.reset(mask)

    def show_targets(self, points_m: FloatArray) -> None:
        """Show target points (k, 3) where the plant can (the simulation's GUI)."""
        self.world.show_targets(points_m)

    def advance(self) -> None:
        """Run the plant to its next event."""
        w = self.world
        events = w.step(self._ticks_to_next_event(w.tick))
        if events:
            raise DroneCrashError(events[0])
        if self.pace:
            lag = w.t_s - (time.perf_counter() - self._wall0)
            if lag > 0:
                time.sleep(lag)

    # -- figures ---------------------------------------------------------------------------
    def mocap_counts(self) -> dict[str, int]:
        """Frames captured (or received), lost (or outside the volume) and occluded."""
        c = self.emulator.counts()
        return {
            "captured": int(c.captured.sum()),
            "lost": int(c.lost.sum() + c.outside_volume.sum()),
            "occluded": int(c.occluded.sum()),
        }

    def link_counts(self) -> dict[str, int]:
        """Command packets sent and lost on the link."""
        return {"sent": int(self.world.link.sent), "lost": int(self.world.link.lost)}

    def figures(self) -> dict[str, object]:
        """The plant's own figures for the trial summary (``plant``: its kind, and more)."""
        return {"plant": "sim"}
