"""Safety rules for drones flown through ROS (real ones, or a served lab): pure decisions.

A real AR.Drone has no simulated geofence and no emulator that stops it: the trial's
ROS plant (:mod:`testbed.ros.plant`) asks :class:`SafetyMonitor` at every control tick what
to do, and does it::

    mocap silent longer than trial.mocap_silence_s   -> that drone hovers (zero cmd_vel, the
                                                        firmware's hover) for
                                                        trial.silence_hover_s, then lands
    navdata battery below trial.battery_land_percent -> that drone lands
    a drone outside the capture volume (the geofence) -> that drone lands
    navdata still "landed" trial.takeoff_answer_s after a take-off request -> abort
    (each ends the trial: the trial lands every drone, the summary says which rule fired)

Times are seconds on the plant's clock; arrays have one row per drone in team order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from scenarios import Scenario
from testbed.drone import Mode

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_AIRBORNE = np.array([int(Mode.TAKING_OFF), int(Mode.HOVERING), int(Mode.FLYING)], np.int8)


@dataclass(frozen=True)
class SafetyRules:
    """The limits the monitor applies.

    Attributes:
        volume_min_m, volume_max_m: the capture volume's corners (3,), ENU m: the geofence.
        mocap_silence_s: an airborne drone without a mocap pose this long is blind, s.
        silence_hover_s: how long a blind drone hovers before it is landed, s.
        battery_land_percent: below this navdata battery charge a drone lands, percent.
        takeoff_answer_s: how long a drone may stay "landed" after a take-off request, s.
    """

    volume_min_m: FloatArray
    volume_max_m: FloatArray
    mocap_silence_s: float
    silence_hover_s: float
    battery_land_percent: float
    takeoff_answer_s: float

    @classmethod
    def from_scenario(cls, s: Scenario) -> SafetyRules:
        """The rules of the scenario's ``[world]`` capture volume and ``[trial]`` limits."""
        t = s.trial
        return cls(
            np.asarray(s.world.capture_volume.min_m, dtype=float),
            np.asarray(s.world.capture_volume.max_m, dtype=float),
            t.mocap_silence_s,
            t.silence_hover_s,
            t.battery_land_percent,
            t.takeoff_answer_s,
        )


@dataclass(frozen=True)
class Verdict:
    """What the plant does at this tick.

    Attributes:
        hold: (n,) drones to command zero (hover) instead of the controller's command.
        land: (n,) drones to send ``land`` now (each at most once).
        stop: why the trial must end (the first rule that fired), or None.
    """

    hold: BoolArray
    land: BoolArray
    stop: str | None


@dataclass
class SafetyMonitor:
    """Applies :class:`SafetyRules` to what the plant last heard (see the module doc)."""

    rules: SafetyRules
    names: tuple[str, ...]
    pose_topics: tuple[str, ...]
    silent_since: FloatArray = field(init=False)
    landing_sent: BoolArray = field(init=False)
    takeoff_at: FloatArray = field(init=False)
    events: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.names)
        self.silent_since = np.full(n, math.nan)
        self.landing_sent = np.zeros(n, dtype=bool)
        self.takeoff_at = np.full(n, math.nan)

    def takeoff_requested(self, t_s: float, mask: BoolArray) -> None:
        """A take-off was sent to the ``mask`` drones at ``t_s``."""
        self.takeoff_at[mask] = t_s

    def check(
        self,
        t_s: float,
        last_pose_s: FloatArray,
        position_m: FloatArray,
        mode: NDArray[np.int8],
        battery_percent: FloatArray,
    ) -> Verdict:
        """The safety verdict at ``t_s``.

        The verdict at ``t_s`` from each drone's last pose time (n,) (-inf when none),
        last mocap position (n, 3), navdata mode (n,) (:class:`Mode` values) and battery (n,)
        (NaN when unknown).
        """
        r = self.rules
        n = len(self.names)
        airborne = np.isin(mode, _AIRBORNE)
        land = np.zeros(n, dtype=bool)
        reasons: list[str] = []
        # Mocap silence: hover first (the firmware holds itself on its optical flow), then land.
        blind = airborne & (t_s - last_pose_s > r.mocap_silence_s)
        newly = blind & np.isnan(self.silent_since)
        self.silent_since[newly] = t_s
        hold = ~np.isnan(self.silent_since)
        due = hold & (t_s - self.silent_since >= r.silence_hover_s) & ~self.landing_sent
        for i in np.flatnonzero(due):
            land[i] = True
            reasons.append(
                f"{self.names[i]}: no mocap pose on {self.pose_topics[i]} for more than "
                f"{r.mocap_silence_s} s: hovered {r.silence_hover_s} s, then landed"
            )
        low = airborne & (battery_percent < r.battery_land_percent) & ~self.landing_sent
        for i in np.flatnonzero(low):
            land[i] = True
            reasons.append(
                f"{self.names[i]}: battery {battery_percent[i]:.0f} % below "
                f"{r.battery_land_percent} %: landed"
            )
        outside = (
            airborne
            & ((position_m < r.volume_min_m) | (position_m > r.volume_max_m)).any(axis=1)
            & ~self.landing_sent
        )
        for i in np.flatnonzero(outside):
            land[i] = True
            reasons.append(
                f"{self.names[i]}: at {np.round(position_m[i], 2).tolist()} m, outside the "
                f"capture volume {r.volume_min_m.tolist()} to {r.volume_max_m.tolist()} "
                "(geofence): landed"
            )
        waiting = ~np.isnan(self.takeoff_at)
        answered = waiting & (mode != int(Mode.LANDED))
        self.takeoff_at[answered] = math.nan
        unanswered = waiting & ~answered & (t_s - self.takeoff_at > r.takeoff_answer_s)
        for i in np.flatnonzero(unanswered):
            self.takeoff_at[i] = math.nan
            reasons.append(
                f"{self.names[i]}: did not answer take-off (navdata still landed "
                f"{r.takeoff_answer_s} s after the request): abort, landing every drone"
            )
        self.landing_sent |= land
        self.events.extend(f"t={t_s:.2f} s {m}" for m in reasons)
        return Verdict(hold, land, reasons[0] if reasons else None)
