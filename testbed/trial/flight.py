"""The trial's flight loop: physics, firmware, mocap, filters, PD control and recording at their rates.

One :class:`FlightLoop` owns the continuous part of a trial (``shared/design/architecture.md``,
"one discrete step")::

    [physics, 240 Hz]   LabWorld.step: firmware emulation, rotor forces, PyBullet
    [mocap tick]        true poses -> MocapEmulator.capture (noise, latency, loss, occlusion)
    [control tick]      arrived frames -> FilterBank -> estimate -> PositionController -> send_command
    [ground truth tick] true state -> the bag (decimated)
    gust                ``[faults]`` world-frame force on every drone, switched on and off in time

The discrete loop (:mod:`testbed.trial.run`) only says where to fly (:meth:`FlightLoop.fly`) and
reads estimates; everything the lab would log goes into the recorder. Between events the
world is stepped several ticks at a time (the next tick of any loop), so that the Python
overhead per physics tick stays small. All arrays have one row per drone, in team order
(the scenario's ``[[uavs]]`` order), ENU metres, yaw about +z.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controllers import PositionController
from mocap import Estimate, FilterBank, MocapEmulator, mocap_rng
from scenarios import Scenario
from testbed.drone import CrashEvent, LabWorld, Mode
from testbed.drone.kernels import min_pair_distance
from testbed.recorder import Recorder

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# The mocap stream of a trial (testbed.drone uses 3001 for the link, tuning 5001).
STREAM_TRIAL_MOCAP = 7001
# Firmware modes as plain ints: compared on every control tick.
LANDED, HOVERING, FLYING, EMERGENCY = (
    int(m) for m in (Mode.LANDED, Mode.HOVERING, Mode.FLYING, Mode.EMERGENCY)
)
# Landing: descend from the highest level at firmware.landing_speed_m_s, plus this margin (s).
LANDING_MARGIN_S = 2.0
# Take-off: the firmware climbs at about 0.6 m/s (testbed.drone.firmware); allow this long.
TAKEOFF_TIMEOUT_S = 10.0


class DroneCrashError(RuntimeError):
    """A drone crashed (geofence, collision, flip, hard landing); the message is its reason."""

    def __init__(self, event: CrashEvent) -> None:
        super().__init__(f"{event.name} at t = {event.t_s:.2f} s: {event.reason}")
        self.event = event


@dataclass
class FlightLog:
    """Per control tick, for plots: time (k,), true and estimated positions and the controllers'
    references (the moving point of a move, then its waypoint), (k, n, 3)."""

    t_s: list[float] = field(default_factory=list)
    true_m: list[FloatArray] = field(default_factory=list)
    estimate_m: list[FloatArray] = field(default_factory=list)
    waypoint_m: list[FloatArray] = field(default_factory=list)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(t (k,), true (k, n, 3), estimate (k, n, 3), waypoint (k, n, 3)); NaN where no estimate."""
        if not self.t_s:
            empty = np.zeros((0, 0, 3))
            return np.zeros(0), empty, empty, empty
        return (
            np.asarray(self.t_s),
            np.stack(self.true_m),
            np.stack(self.estimate_m),
            np.stack(self.waypoint_m),
        )

    def estimate_rmse_m(self) -> float:
        """RMS of the estimated positions' error against the truth (m), over the ticks where
        every drone has an estimate; NaN without one."""
        _, true, est, _ = self.arrays()
        if not len(est):
            return math.nan
        err = (est - true).reshape(len(est), -1)
        whole = ~np.isnan(err).any(axis=1)
        if not whole.any():
            return math.nan
        return float(np.sqrt(np.mean(np.square(err[whole]).reshape(-1, 3).sum(axis=1))))


@dataclass(frozen=True)
class Leg:
    """How one flight to waypoints ended: settled (else timed out), when, and the errors then.

    ``error_m`` (n,) is the true distance from each drone to its waypoint at the end.
    """

    settled: bool
    t_end_s: float
    duration_s: float
    error_m: FloatArray


@dataclass(frozen=True)
class Ramp:
    """The controllers' moving reference of one leg: straight lines from ``start_m`` to
    ``goal_m`` (n, 3), drone i taking ``duration_s[i]`` seconds from ``t0_s`` (0: at the goal
    at once). Build with :meth:`line` or :meth:`hold`; :meth:`at` is called every control tick.
    """

    start_m: FloatArray
    goal_m: FloatArray
    t0_s: float
    end_s: float  # every drone at its goal from here on
    rate_per_s: FloatArray  # (n,) 1 / duration, 0 where the duration is 0
    floor: FloatArray  # (n,) 1 where the duration is 0 (at the goal at once), else 0

    @classmethod
    def hold(cls, goal_m: FloatArray) -> Ramp:
        """Stay at ``goal_m`` (n, 3)."""
        zero = np.zeros(len(goal_m))
        return cls(goal_m, goal_m, 0.0, -math.inf, zero, zero + 1.0)

    @classmethod
    def line(
        cls, start_m: FloatArray, goal_m: FloatArray, t0_s: float, duration_s: FloatArray
    ) -> Ramp:
        moving = duration_s > 0.0
        rate = np.divide(1.0, duration_s, out=np.zeros_like(duration_s), where=moving)
        end = t0_s + float(duration_s.max()) if moving.any() else -math.inf
        return cls(start_m, goal_m, t0_s, end, rate, (~moving).astype(float))

    @property
    def duration_s(self) -> float:
        """The longest of the drones' durations, seconds."""
        return max(self.end_s - self.t0_s, 0.0)

    def at(self, t_s: float) -> FloatArray:
        """(n, 3) m: the reference at ``t_s`` (the goal itself once every drone is there)."""
        if t_s >= self.end_s:
            return self.goal_m
        frac = np.maximum(np.minimum((t_s - self.t0_s) * self.rate_per_s, 1.0), self.floor)
        return self.start_m + frac[:, None] * (self.goal_m - self.start_m)


class FlightLoop:
    """The continuous loop of a trial around one :class:`LabWorld` (see the module doc).

    Build with :meth:`create`; close with :meth:`close` (or use it as a context manager).
    """

    def __init__(
        self,
        scenario: Scenario,
        world: LabWorld,
        emulator: MocapEmulator,
        bank: FilterBank,
        controller: PositionController,
        recorder: Recorder,
        *,
        pace: bool = False,
    ) -> None:
        self.s = scenario
        self.world = world
        self.emulator = emulator
        self.bank = bank
        self.controller = controller
        self.recorder = recorder
        self.pace = pace
        self.names = world.names
        self.n = world.n
        self.log = FlightLog()
        self.waypoints = np.array(world.state().position_m)
        self.waypoints[:, 2] = scenario.firmware.takeoff_altitude_m
        # Over the pads at take-off altitude: where the drones return to land if need be.
        self.home_m = self.waypoints.copy()
        self.estimate: Estimate = bank.estimate(world.t_s)
        self.min_separation_m = math.inf
        self.leg_errors: list[FloatArray] = []
        clock = world.clock
        self._d_mocap = clock.divisor("mocap")
        self._d_control = clock.divisor("control")
        self._d_gt = clock.divisor("ground_truth")
        self._record_gt = recorder.enabled and scenario.recording.ground_truth
        f = scenario.faults
        rate = scenario.physics.rate_hz
        self._gust_on = round(f.gust_start_s * rate) if f.gust_duration_s > 0 else -1
        self._gust_off = round((f.gust_start_s + f.gust_duration_s) * rate)
        self._gust_force = np.asarray(f.gust_force_n, dtype=float)
        self._wall0 = time.perf_counter()
        self._done_tick = -1
        # The moving reference of the current leg (see fly).
        self._ramp = Ramp.hold(self.waypoints)
        self._tol_p = scenario.trial.settle_position_tol_m
        self._tol_v = scenario.trial.settle_speed_tol_m_s

    @classmethod
    def create(cls, scenario: Scenario, recorder: Recorder, *, gui: bool = False) -> FlightLoop:
        """The lab world with the scenario's UAVs on their pads, its mocap, filters and PD control."""
        names = [u.name for u in scenario.uavs]
        world = LabWorld.create(scenario, names, gui=gui)
        try:
            emulator = MocapEmulator(
                scenario.mocap,
                names,
                scenario.world.capture_volume,
                mocap_rng(scenario.seed, STREAM_TRIAL_MOCAP),
            )
            bank = FilterBank.from_scenario(scenario, bodies=names)
            controller = PositionController.from_scenario(scenario, len(names))
        except BaseException:
            world.close()
            raise
        return cls(scenario, world, emulator, bank, controller, recorder, pace=gui)

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> FlightLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- time ------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.world.t_s

    def _ticks_to_next_event(self, tick: int) -> int:
        nxt = min(
            self._d_mocap - tick % self._d_mocap,
            self._d_control - tick % self._d_control,
            self._d_gt - tick % self._d_gt if self._record_gt else 1 << 30,
        )
        for edge in (self._gust_on, self._gust_off):
            if tick < edge:
                nxt = min(nxt, edge - tick)
        return nxt

    # -- one event -------------------------------------------------------------------------
    def _event(self, tick: int) -> bool:
        """The work of the loops due at ``tick`` (before the physics step); True at a control tick."""
        if tick == self._done_tick:  # a leg ended on this tick: its work is done
            return tick % self._d_control == 0
        self._done_tick = tick
        w = self.world
        t = tick / self.s.physics.rate_hz
        if tick == self._gust_on:
            w.set_external_force(self._gust_force)
            log.info("t=%.2f s: gust %s N on", t, self._gust_force.tolist())
        elif tick == self._gust_off and self._gust_on >= 0:
            w.set_external_force(np.zeros(3))
            log.info("t=%.2f s: gust off", t)
        st = None
        if tick % self._d_mocap == 0:
            if tick % self._d_control == 0 or (self._record_gt and tick % self._d_gt == 0):
                st = w.state()  # needed below anyway
                pos, quat = st.position_m, st.quaternion_xyzw
            else:
                pos, quat = w.poses()
            self.emulator.capture(t, pos, quat)
            if self.n > 1:
                closest = min_pair_distance(pos)
                if closest < self.min_separation_m:
                    self.min_separation_m = closest
        if self._record_gt and tick % self._d_gt == 0:
            st = st or w.state()
            self.recorder.record_ground_truth(t, st)
        if tick % self._d_control:
            return False
        st = st or w.state()
        frames = self.emulator.arrived(t)
        if len(frames):
            self.recorder.record_frames(frames)
            self.bank.update(frames)
        est = self.bank.estimate(t)
        self.estimate = est
        self.recorder.record_estimates(t, est)
        mode = st.mode
        airborne = ((mode == HOVERING) | (mode == FLYING)) & est.valid
        reference = self.reference(t)
        if airborne.all():  # the usual tick: the estimates as they are
            cmd = self.controller.command(
                t, est.position_m, est.velocity_m_s, est.yaw_rad, est.yaw_rate_rad_s, reference
            )
        else:
            self.controller.reset(~airborne)
            pos = np.where(airborne[:, None], est.position_m, self.waypoints)
            vel = np.where(airborne[:, None], est.velocity_m_s, 0.0)
            yaw = np.where(airborne, est.yaw_rad, 0.0)
            rate = np.where(airborne, est.yaw_rate_rad_s, 0.0)
            cmd = self.controller.command(t, pos, vel, yaw, rate, reference)
            # Zero (the firmware's hover) for drones not flying or without an estimate yet.
            cmd[~airborne] = 0.0
        w.send_command(cmd)
        self.recorder.record_commands(t, self.names, cmd)
        # No copies: the state's and estimate's arrays are fresh each tick, and the
        # waypoints are replaced, never changed in place.
        self.log.t_s.append(t)
        self.log.true_m.append(st.position_m)
        self.log.estimate_m.append(est.position_m)
        self.log.waypoint_m.append(reference)
        return True

    def _step_to_next_event(self) -> None:
        w = self.world
        events = w.step(self._ticks_to_next_event(w.tick))
        if events:
            raise DroneCrashError(events[0])
        if self.pace:
            lag = w.t_s - (time.perf_counter() - self._wall0)
            if lag > 0:
                time.sleep(lag)

    def run_for(self, seconds: float) -> None:
        """Run every loop for ``seconds`` of simulation time, holding the waypoints."""
        end = self.world.tick + round(seconds * self.s.physics.rate_hz)
        while self.world.tick < end:
            self._event(self.world.tick)
            self._step_to_next_event()

    def reference(self, t_s: float) -> FloatArray:
        """(n, 3) m: where the controllers are asked to be at ``t_s`` (see :meth:`fly`)."""
        return self._ramp.at(t_s)

    # -- what the trial asks ---------------------------------------------------------------
    def settled(self) -> bool:
        """Every drone's estimate within the ``[trial]`` tolerances of its waypoint, at rest."""
        est = self.estimate
        if not est.valid.all():
            return False
        err = est.position_m - self.waypoints
        v = est.velocity_m_s
        return bool(
            (np.einsum("ij,ij->i", err, err) <= self._tol_p**2).all()
            and (np.einsum("ij,ij->i", v, v) <= self._tol_v**2).all()
        )

    def fly(
        self,
        waypoints_m: FloatArray,
        timeout_s: float | None = None,
        start_m: FloatArray | None = None,
    ) -> Leg:
        """Fly every drone to ``waypoints_m`` (n, 3) until all are settled or the timeout passes.

        With ``start_m`` (n, 3) the controllers follow a reference that moves along the
        straight line from ``start_m`` at most at ``[trial] reference_speed_xy_m_s`` and
        ``reference_speed_z_m_s`` (all axes arriving together), so that the drones fly the
        straight paths the move order was planned on, rather than a step response that cuts
        corners (vertical lags lateral) and overshoots long moves. The timeout
        (``step_timeout_s`` by default) counts from the reference's arrival.
        """
        goal = np.array(waypoints_m, dtype=float).reshape(self.n, 3)
        self.waypoints = goal
        self.world.show_targets(goal)
        timeout = self.s.trial.step_timeout_s if timeout_s is None else timeout_s
        t0 = self.world.t_s
        if start_m is None:
            self._ramp = Ramp.hold(goal)
        else:
            start = np.array(start_m, dtype=float).reshape(self.n, 3)
            delta = goal - start
            tr = self.s.trial
            duration = np.maximum(
                np.linalg.norm(delta[:, :2], axis=1) / tr.reference_speed_xy_m_s,
                np.abs(delta[:, 2]) / tr.reference_speed_z_m_s,
            )
            self._ramp = Ramp.line(start, goal, t0, duration)
        timeout += self._ramp.duration_s
        end = self.world.tick + round(timeout * self.s.physics.rate_hz)
        ok = False
        while True:
            tick = self.world.tick
            if self._event(tick) and self.settled():
                ok = True
                break
            if tick >= end:
                break
            self._step_to_next_event()
        truth = self.world.state().position_m
        error = np.linalg.norm(truth - self.waypoints, axis=1)
        self.leg_errors.append(error)
        return Leg(ok, self.world.t_s, self.world.t_s - t0, error)

    def takeoff(self) -> None:
        """Take off from the pads and hover at ``firmware.takeoff_altitude_m`` above them."""
        self.world.takeoff()
        self.recorder.record_request(self.world.t_s, self.names, "takeoff")
        end = self.world.tick + round(TAKEOFF_TIMEOUT_S * self.s.physics.rate_hz)
        while self.world.tick < end:
            self._event(self.world.tick)
            mode = self.world.state().mode
            if ((mode == HOVERING) | (mode == FLYING)).all():
                return
            self._step_to_next_event()
        modes = [Mode(int(m)).name for m in self.world.state().mode]
        raise RuntimeError(f"take-off did not complete in {TAKEOFF_TIMEOUT_S} s (modes {modes})")

    def land(self, max_s: float | None = None, *, ignore_crashes: bool = False) -> bool:
        """Land every drone where it is; simulate until all are landed (or ``max_s``). True if landed."""
        self.world.land()
        self.recorder.record_request(self.world.t_s, self.names, "land")
        # The waypoint (for the logs) becomes the floor under each drone.
        self.waypoints = np.array(self.world.state().position_m)
        self.waypoints[:, 2] = self.world.airframe.hull_half_height_m
        self._ramp = Ramp.hold(self.waypoints)
        if max_s is None:
            top = self.s.grid.nz * self.s.grid.level_height_m
            max_s = top / self.s.firmware.landing_speed_m_s + LANDING_MARGIN_S
        end = self.world.tick + round(max_s * self.s.physics.rate_hz)
        while self.world.tick < end:
            self._event(self.world.tick)
            mode = self.world.state().mode
            if ((mode == LANDED) | (mode == EMERGENCY)).all():
                return True
            try:
                self._step_to_next_event()
            except DroneCrashError:
                if not ignore_crashes:
                    raise
        return False

    # -- figures ---------------------------------------------------------------------------
    def tracking_rmse_m(self) -> float:
        """RMS over legs and drones of the true distance to the waypoint at each leg's end (m)."""
        if not self.leg_errors:
            return math.nan
        e = np.concatenate(self.leg_errors)
        return float(np.sqrt(np.mean(e**2)))

    def estimate_rmse_m(self) -> float:
        """RMS of the filter estimate's position error against the truth at control ticks (m)."""
        return self.log.estimate_rmse_m()

    def mocap_counts(self) -> dict[str, int]:
        """Frames captured, delivered to the filters, lost, outside the volume, rejected by the gate."""
        c = self.emulator.counts()
        est = self.bank.estimate(self.world.t_s)
        return {
            "captured": int(c.captured.sum()),
            "frames": int(est.frames.sum()),
            "lost": int(c.lost.sum() + c.outside_volume.sum()),
            "occluded": int(c.occluded.sum()),
            "rejected": int(est.rejected.sum()),
            "reinits": int(est.reinits.sum()),
        }

    def link_counts(self) -> dict[str, int]:
        """Command packets sent and lost on the link."""
        return {"sent": int(self.world.link.sent), "lost": int(self.world.link.lost)}
