"""The trial's flight loop: mocap frames, filters, PD control and recording at their rates.

One :class:`FlightLoop` owns the continuous part of a trial around one plant
(:class:`testbed.trial.plant.Plant`: the simulated lab, or the lab's ROS graph)::

    [plant]             SimPlant: physics 240 Hz, firmware, mocap capture, ground truth, gusts;
                        RosPlant: the drivers' and the mocap's topics
    [control tick]      arrived frames -> FilterBank -> estimate -> PositionController
                        -> plant.send_command

The discrete loop (:mod:`testbed.trial.run`) only says where to fly (:meth:`FlightLoop.fly`) and
reads estimates; everything the lab would log goes into the recorder. All arrays have one
row per drone, in team order (the scenario's ``[[uavs]]`` order), ENU metres, yaw about +z.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controllers import PositionController
from mocap import Estimate, FilterBank, FrameBatch
from scenarios import Scenario
from testbed.drone import LabWorld, Mode
from testbed.recorder import Recorder
from testbed.trial.figures import MissionSpan, flight_figures, tilt_deg
from testbed.trial.kernels import airborne_mask, all_settled
from testbed.trial.plant import STREAM_TRIAL_MOCAP, DroneCrashError, Plant, SimPlant
from testbed.trial.reference import Feedforward, LegReference, Limits

__all__ = ["STREAM_TRIAL_MOCAP", "DroneCrashError", "FlightLog", "FlightLoop", "Leg"]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Firmware modes as plain ints: compared on every control tick.
LANDED, HOVERING, FLYING, EMERGENCY = (
    int(m) for m in (Mode.LANDED, Mode.HOVERING, Mode.FLYING, Mode.EMERGENCY)
)
# Landing: descend from the highest level at firmware.landing_speed_m_s, plus this margin (s).
LANDING_MARGIN_S = 2.0
# Take-off: the firmware climbs at about 0.6 m/s (testbed.drone.firmware); allow this long.
TAKEOFF_TIMEOUT_S = 10.0


@dataclass
class FlightLog:
    """Per control tick, for plots.

    Time (k,), true and estimated positions and the controllers' references (the moving point of
    a move, then its waypoint), (k, n, 3).
    """

    t_s: list[float] = field(default_factory=list)
    true_m: list[FloatArray] = field(default_factory=list)
    estimate_m: list[FloatArray] = field(default_factory=list)
    waypoint_m: list[FloatArray] = field(default_factory=list)
    quaternion_xyzw: list[FloatArray] = field(default_factory=list)

    def tilts(self) -> FloatArray:
        """(k, n) the true tilt at each tick in degrees; NaN without a true attitude."""
        if not self.quaternion_xyzw:
            return np.zeros((0, 0))
        # Converted once here, not per tick (the tick only keeps the state's array).
        return tilt_deg(np.stack(self.quaternion_xyzw))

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
        """RMS of the estimated positions' error against the truth (m).

        RMS of the estimated positions' error against the truth (m), over the ticks where
        every drone has an estimate; NaN without one.
        """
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


def _warm_up(scenario: Scenario, names: tuple[str, ...], recorder: Recorder) -> None:
    """Load (or compile) the kernels before the plant's clock runs.

    One filter update, estimate and PD command on throwaway instances, and the recorder's
    packers on that estimate, so that the compiled kernels are loaded (or compiled) before
    the plant's clock runs: on a real-time plant the first control tick must not stall for
    seconds. The arrays are handed over as the flight hands them (contiguous), so the flight
    needs no other specialisation.
    """
    n = len(names)
    bank = FilterBank.from_scenario(scenario, bodies=list(names))
    pos = np.zeros((n, 3))
    quat = np.zeros((n, 4))
    quat[:, 3] = 1.0
    zero = np.zeros(n)
    bank.update(FrameBatch.of_arrays(names, np.arange(n), zero, zero, pos, quat))
    est = bank.estimate(0.01)
    recorder.warm_up(est)
    ctl = PositionController.from_scenario(scenario, n)
    ctl.command(0.01, est.position_m, est.velocity_m_s, est.yaw_rad, est.yaw_rate_rad_s, pos)
    c = np.ascontiguousarray  # as FlightLoop.settled passes them
    all_settled(c(est.position_m), pos, c(est.velocity_m_s), c(est.valid), 0.1, 0.1)
    mode = np.zeros(n, np.int8)
    airborne_mask(mode, est.valid, HOVERING, FLYING, np.zeros(n, dtype=bool))
    mode.setflags(write=False)  # the simulated plant's modes are read-only copies
    airborne_mask(mode, est.valid, HOVERING, FLYING, np.zeros(n, dtype=bool))


class FlightLoop:
    """The continuous loop of a trial around one :class:`Plant` (see the module doc).

    Build with :meth:`create` (the simulated lab) or hand it a plant; close with
    :meth:`close` (or use it as a context manager), which closes the plant.
    """

    def __init__(
        self,
        scenario: Scenario,
        plant: Plant,
        bank: FilterBank,
        controller: PositionController,
        recorder: Recorder,
    ) -> None:
        _warm_up(scenario, plant.names, recorder)
        plant.start()
        self.s = scenario
        self.plant = plant
        self.bank = bank
        self.controller = controller
        self.recorder = recorder
        self.names = plant.names
        self.n = len(plant.names)
        self.log = FlightLog()
        self.waypoints = np.array(plant.positions_m())
        self.waypoints[:, 2] = scenario.firmware.takeoff_altitude_m
        # Over the pads at take-off altitude: where the drones return to land if need be.
        self.home_m = self.waypoints.copy()
        self.estimate: Estimate = bank.estimate(plant.t_s)
        self.leg_errors: list[FloatArray] = []
        self._done_event = -1
        self._done_control = False
        self._no_truth = np.full((self.n, 3), math.nan)
        # The moving reference of the current leg and the feedforward onto it (see fly).
        self._ramp = LegReference.hold(self.waypoints)
        self._limits = Limits.from_scenario(scenario)
        self._ff = Feedforward.from_scenario(scenario)
        self._no_attitude = np.full((self.n, 4), math.nan)
        #: From the end of the take-off to the landing request (the flight figures' span).
        self.mission = MissionSpan()
        self._tol_p = scenario.trial.settle_position_tol_m
        self._tol_v = scenario.trial.settle_speed_tol_m_s
        self._airborne = np.zeros(self.n, dtype=bool)  # the control tick's mask (scratch)

    @classmethod
    def create(cls, scenario: Scenario, recorder: Recorder, *, gui: bool = False) -> FlightLoop:
        """The simulated lab with the trial's filters and PD control.

        The simulated lab (:class:`SimPlant`: the UAVs on their pads, the trial's mocap)
        with the trial's filters and PD control.
        """
        record_gt = recorder.enabled and scenario.recording.ground_truth
        plant = SimPlant.create(
            scenario, gui=gui, on_truth=recorder.record_ground_truth if record_gt else None
        )
        return cls.around(scenario, plant, recorder)

    @classmethod
    def around(cls, scenario: Scenario, plant: Plant, recorder: Recorder) -> FlightLoop:
        """The trial's filters and PD control around ``plant`` (closed if this fails)."""
        try:
            bank = FilterBank.from_scenario(scenario, bodies=list(plant.names))
            controller = PositionController.from_scenario(scenario, len(plant.names))
            return cls(scenario, plant, bank, controller, recorder)
        except BaseException:
            plant.close()
            raise

    @property
    def world(self) -> LabWorld:
        """The simulated world (only with a :class:`SimPlant`)."""
        if not isinstance(self.plant, SimPlant):
            raise AttributeError(f"a {type(self.plant).__name__} has no simulated world")
        return self.plant.world

    @property
    def min_separation_m(self) -> float:
        """The smallest distance between two drones so far (m), as the plant saw it."""
        return self.plant.min_separation_m

    @min_separation_m.setter
    def min_separation_m(self, value: float) -> None:
        # Tests restart the count for one manoeuvre.
        self.plant.min_separation_m = value

    def close(self) -> None:
        """Release the plant."""
        self.plant.close()

    def __enter__(self) -> FlightLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- time ------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """The plant's time now, seconds."""
        return self.plant.t_s

    # -- one event -------------------------------------------------------------------------
    def _event(self) -> bool:
        """Do the plant's work due at its current event; True at a control tick.

        The plant's work due at its current event, and the control tick if one is due
        there (before the plant advances); True at a control tick.
        """
        p = self.plant
        if p.event == self._done_event:  # a leg ended on this event: its work is done
            return self._done_control
        self._done_event = p.event
        t = p.sense()
        self._done_control = t is not None
        if t is None:
            return False
        frames = p.arrived()
        if len(frames):
            self.recorder.record_frames(frames)
            self.bank.update(frames)
        est = self.bank.estimate(t)
        self.estimate = est
        self.recorder.record_estimates(t, est)
        # Airborne (hovering or flying) with an estimate: one compiled call, into a buffer.
        airborne = self._airborne
        every = airborne_mask(p.navdata().mode, est.valid, HOVERING, FLYING, airborne)
        # The PD law is handed the reference plus its feedforward (testbed.trial.reference).
        reference, lead = self._ff.targets(self._ramp, t)
        if every:  # the usual tick: the estimates as they are
            cmd = self.controller.command(
                t, est.position_m, est.velocity_m_s, est.yaw_rad, est.yaw_rate_rad_s, lead
            )
        else:
            self.controller.reset(~airborne)
            pos = np.where(airborne[:, None], est.position_m, self.waypoints)
            vel = np.where(airborne[:, None], est.velocity_m_s, 0.0)
            yaw = np.where(airborne, est.yaw_rad, 0.0)
            rate = np.where(airborne, est.yaw_rate_rad_s, 0.0)
            cmd = self.controller.command(t, pos, vel, yaw, rate, lead)
            # Zero (the firmware's hover) for drones not flying or without an estimate yet.
            cmd[~airborne] = 0.0
        p.send_command(cmd)
        self.recorder.record_commands(t, self.names, cmd)
        # No copies: the state's and estimate's arrays are fresh each tick, and the
        # waypoints are replaced, never changed in place.
        truth = p.truth()
        self.log.t_s.append(t)
        self.log.true_m.append(self._no_truth if truth is None else truth.position_m)
        self.log.estimate_m.append(est.position_m)
        self.log.waypoint_m.append(reference)
        self.log.quaternion_xyzw.append(
            self._no_attitude if truth is None else truth.quaternion_xyzw
        )
        return True

    def _modes(self) -> NDArray[np.int8]:
        return self.plant.navdata().mode

    def run_for(self, seconds: float) -> None:
        """Run every loop for ``seconds`` of plant time, holding the waypoints."""
        end = self.plant.deadline_s(seconds)
        while self.plant.t_s < end:
            self._event()
            self.plant.advance()

    def reference(self, t_s: float) -> FloatArray:
        """(n, 3) m: where the controllers are asked to be at ``t_s`` (see :meth:`fly`)."""
        return self._ramp.position(t_s)

    # -- what the trial asks ---------------------------------------------------------------
    def settled(self) -> bool:
        """Every drone's estimate within the ``[trial]`` tolerances of its waypoint, at rest."""
        est = self.estimate
        # One compiled call (testbed.trial.kernels): the numpy form, two einsums and
        # reductions, cost several times the arithmetic at every control tick.
        return bool(
            all_settled(
                # Contiguous: one compiled specialisation, the one the warm-up loaded.
                np.ascontiguousarray(est.position_m),
                self.waypoints,
                np.ascontiguousarray(est.velocity_m_s),
                np.ascontiguousarray(est.valid),
                self._tol_p,
                self._tol_v,
            )
        )

    def fly(
        self,
        waypoints_m: FloatArray,
        timeout_s: float | None = None,
        start_m: FloatArray | None = None,
    ) -> Leg:
        """Fly every drone to ``waypoints_m`` (n, 3) until all are settled or the timeout passes.

        With ``start_m`` (n, 3) the controllers follow a reference that moves along the
        straight line from ``start_m`` with a trapezoidal speed profile within ``[trial]``
        ``reference_speed_*`` and ``reference_accel_*`` (all axes arriving together), with
        its velocity and acceleration fed forward (:mod:`testbed.trial.reference`), so that
        the drones fly the straight paths the move order was planned on, rather than a step
        response that cuts corners (vertical lags lateral) and overshoots long moves. The
        timeout (``step_timeout_s`` by default) counts from the reference's arrival.
        """
        p = self.plant
        goal = np.array(waypoints_m, dtype=float).reshape(self.n, 3)
        self.waypoints = goal
        p.show_targets(goal)
        timeout = self.s.trial.step_timeout_s if timeout_s is None else timeout_s
        t0 = p.t_s
        if start_m is None:
            self._ramp = LegReference.hold(goal)
        else:
            start = np.array(start_m, dtype=float).reshape(self.n, 3)
            self._ramp = LegReference.line(start, goal, t0, self._limits)
        timeout += self._ramp.duration_s
        end = p.deadline_s(timeout)
        ok = False
        while True:
            if self._event() and self.settled():
                ok = True
                break
            if p.t_s >= end:
                break
            p.advance()
        error = np.linalg.norm(p.positions_m() - self.waypoints, axis=1)
        self.leg_errors.append(error)
        return Leg(ok, p.t_s, p.t_s - t0, error)

    def takeoff(self) -> None:
        """Take off from the pads and hover at ``firmware.takeoff_altitude_m`` above them."""
        p = self.plant
        p.takeoff()
        self.recorder.record_request(p.t_s, self.names, "takeoff")
        end = p.deadline_s(TAKEOFF_TIMEOUT_S)
        while p.t_s < end:
            self._event()
            mode = self._modes()
            if ((mode == HOVERING) | (mode == FLYING)).all():
                self.mission = MissionSpan(p.t_s)
                return
            p.advance()
        modes = [Mode(int(m)).name for m in self._modes()]
        raise RuntimeError(f"take-off did not complete in {TAKEOFF_TIMEOUT_S} s (modes {modes})")

    def land(self, max_s: float | None = None, *, ignore_crashes: bool = False) -> bool:
        """Land every drone where it is; run until all are landed (or ``max_s``). True if landed."""
        p = self.plant
        p.land()
        self.recorder.record_request(p.t_s, self.names, "land")
        if self.mission.end_s == math.inf:
            self.mission = MissionSpan(self.mission.start_s, p.t_s)
        # The waypoint (for the logs) becomes the floor under each drone.
        self.waypoints = np.array(p.positions_m())
        self.waypoints[:, 2] = p.floor_z_m
        self._ramp = LegReference.hold(self.waypoints)
        if max_s is None:
            top = self.s.grid.nz * self.s.grid.level_height_m
            max_s = top / self.s.firmware.landing_speed_m_s + LANDING_MARGIN_S
        end = p.deadline_s(max_s)
        while p.t_s < end:
            self._event()
            mode = self._modes()
            if ((mode == LANDED) | (mode == EMERGENCY)).all():
                return True
            try:
                p.advance()
            except DroneCrashError:
                if not ignore_crashes:
                    raise
        return False

    # -- figures ---------------------------------------------------------------------------
    def tracking_rmse_m(self) -> float:
        """RMS over legs and drones of the distance to the waypoint at each leg's end (m).

        The true distance in simulation, the mocap's on a real lab.
        """
        if not self.leg_errors:
            return math.nan
        e = np.concatenate(self.leg_errors)
        return float(np.sqrt(np.mean(e**2)))

    def flight_figures(self) -> dict[str, float]:
        """The flight's figures over the mission.

        Tracking in flight and settled, max tilt, speed and climb over the mission
        (:func:`testbed.trial.figures.flight_figures`).
        """
        t, true, _, ref = self.log.arrays()
        tilts = self.log.tilts()
        # An interruption may fall between the appends of one tick: the ticks all lists hold.
        k = min(len(t), len(true), len(ref), len(tilts))
        t, true, ref, tilts = t[:k], true[:k], ref[:k], tilts[:k]
        return flight_figures(
            t, true, ref, self.mission, settled_rmse_m=self.tracking_rmse_m(), tilt=tilts
        )

    def estimate_rmse_m(self) -> float:
        """RMS of the filter estimate's position error against the truth at control ticks (m).

        NaN without ground truth.
        """
        return self.log.estimate_rmse_m()

    def mocap_counts(self) -> dict[str, int]:
        """Frames captured, delivered to the filters, lost, outside the volume, rejected by the gate."""
        c = self.plant.mocap_counts()
        est = self.bank.estimate(self.plant.t_s)
        return {
            "captured": c["captured"],
            "frames": int(est.frames.sum()),
            "lost": c["lost"],
            "occluded": c["occluded"],
            "rejected": int(est.rejected.sum()),
            "reinits": int(est.reinits.sum()),
        }

    def link_counts(self) -> dict[str, int]:
        """Command packets sent and lost on the link."""
        return self.plant.link_counts()
