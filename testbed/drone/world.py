"""The lab world: AR.Drone 2.0s with emulated firmware over the field, in one PyBullet client.

API (all arrays have one row per drone, in the order of ``world.names``)::

    with LabWorld.create(scenario, 2, gui=False, initial_positions=None, airborne=False) as w:
        w.takeoff()                          # mask=None: every drone; or a (n,) bool mask
        while w.t_s < 5.0:
            if w.is_tick("control"):         # "physics", "firmware", "command", "control",
                s = w.state()                #  "mocap", "ground_truth" (scenario rates)
                w.send_command(cmd)          # (n, 4) in [-1, 1], see below
            events = w.step()                # one physics tick; new CrashEvents, if any
        w.land()

    LabWorld.create(scenario, drones=None | int | Sequence[str], *, gui=False,
                    initial_positions=None | (n, 3) | (n, 2), airborne=False,
                    start=None | Sequence[DroneStart], geofence=True, seed=None) -> LabWorld
    # start: one DroneStart per drone (position, yaw, velocity, airborne or landed),
    # instead of initial_positions/airborne (the same for every drone)
    w.step(ticks: int = 1) -> tuple[CrashEvent, ...]
    w.run_for(seconds: float) -> tuple[CrashEvent, ...]     # step until t_s advanced by seconds
    w.send_command(command: (n, 4) array, mask: (n,) bool | None = None) -> None
    w.takeoff(mask=None), w.land(mask=None), w.emergency(mask=None), w.reset(mask=None)
    w.state() -> WorldState                  # frozen, read-only arrays (testbed.drone.state)
    w.poses() -> (position_m (n, 3), quaternion_xyzw (n, 4))   # read-only, cheaper than state()
    w.set_external_force(force_n: (n, 3) | (3,)) -> None   # world frame, held until changed
    w.reset_pose(position_m: (n, 3), yaw_rad=None | (n,), velocity_m_s=None | (n, 3)) -> None
    w.show_targets(points_m: (k, 3)) -> None                # GUI only (no-op headless)
    w.is_tick(loop: str) -> bool             # is the current tick a tick of that loop
    w.clock: MultiRateClock, w.tick: int, w.t_s: float, w.n: int, w.names: tuple[str, ...]
    w.client_id: int (own PyBullet client), w.body_ids: tuple[int, ...]
    w.modes() -> tuple[Mode, ...]; w.crashed (n,) bool; w.link.sent, w.link.lost (packets)
    w.airframe: Airframe (mass, hull_half_height_m = the body's z when landed, ...)
    w.close()

Command columns (ardrone_autonomy ``cmd_vel``; ENU world, FLU body):
    0 roll     = linear.y:  +1 tilts to fly left (body +y); roll angle -euler_angle_max
    1 pitch    = linear.x:  +1 tilts to fly forward (body +x); pitch angle +euler_angle_max
    2 vz       = linear.z:  +1 climbs at control_vz_max
    3 yaw rate = angular.z: +1 turns counter-clockwise seen from above at control_yaw
All zero = hover. A command reaches the firmware at the next command tick plus
``link.latency_s``, unless lost (``link.loss_prob``). No fresh command for
``firmware.watchdog_s`` while airborne lands the drone.

Order inside one tick: link (send, deliver), firmware (at its rate), motor lag, forces
(thrust, drag, external) applied, PyBullet step, state read, safety checks.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from scenarios import InputError, Scenario, streams
from scenarios.conventions import quaternion_from_yaw
from scenarios.streams import Stream
from testbed.drone import scene
from testbed.drone.airframe import Airframe
from testbed.drone.clock import MultiRateClock
from testbed.drone.firmware import FirmwareEmulator
from testbed.drone.kernels import (
    A_DECAY,
    A_LINEAR_DRAG,
    A_MIX,
    A_QUADRATIC_DRAG,
    A_SHARE,
    AIRFRAME_CONSTANTS,
    L_GEOFENCE,
    L_MIN_COS_TILT,
    L_MIN_SEPARATION,
    L_TOUCH_DISTANCE,
    L_VOLUME_MAX,
    L_VOLUME_MIN,
    SAFETY_CONSTANTS,
    clip_unit,
    derive_state,
    geometry_screen,
    motor_step,
    rotations_from_rows,
)
from testbed.drone.link import (
    REQUEST_EMERGENCY,
    REQUEST_LAND,
    REQUEST_RESET,
    REQUEST_TAKEOFF,
    CommandLink,
)
from testbed.drone.safety import SafetyLimits, check
from testbed.drone.state import CrashEvent, DroneStart, Mode, WorldState

log = logging.getLogger(__name__)

pb = scene.pb
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Geofence, tilt and separation are checked every this many physics ticks (60 Hz at 240 Hz:
# a drone at 2 m/s moves 3 cm in between); contacts (floor impact, touching drones) every tick.
SAFETY_GEOMETRY_TICKS = 4
GUI_DRAW_HZ = 30


def _drone_names(s: Scenario, drones: int | Sequence[str] | None) -> tuple[str, ...]:
    scenario_names = tuple(u.name for u in s.uavs_by_rank())
    if drones is None:
        return scenario_names
    if isinstance(drones, int):
        if drones < 1:
            raise InputError(f"drones: {drones}; expected at least one drone")
        extra = tuple(f"drone{i + 1}" for i in range(len(scenario_names), drones))
        return (scenario_names + extra)[:drones]
    names = tuple(drones)
    if not names or len(set(names)) != len(names):
        raise InputError(f"drones: {list(names)}; expected distinct names, at least one")
    return names


def _default_positions(s: Scenario, names: tuple[str, ...], z: float) -> FloatArray:
    pads = {u.name: u.pad_m for u in s.uavs}
    lo = np.asarray(s.world.capture_volume.min_m)
    hi = np.asarray(s.world.capture_volume.max_m)
    n = len(names)
    # Drones without a pad stand in a row across the volume, 0.6 m from its south edge.
    row_x = np.linspace(lo[0], hi[0], n + 2)[1:-1]
    out = np.empty((n, 3))
    for i, name in enumerate(names):
        pad = pads.get(name)
        out[i, :2] = pad if pad is not None else (row_x[i], min(lo[1] + 0.6, 0.5 * (lo[1] + hi[1])))
        out[i, 2] = z
    return out


def _uniform_start(
    s: Scenario,
    names: tuple[str, ...],
    initial_positions: ArrayLike | None,
    airborne: bool,
    landed_z: float,
) -> list[DroneStart]:
    """Every drone level, at rest, all hovering or all landed, at the given or default places.

    Args:
        s: the scenario (pads, capture volume, take-off altitude).
        names: the drones, (n,).
        initial_positions: (n, 3) body positions in metres, (n, 2) floor positions, or None
            (the UAVs' pads, others in a row).
        airborne: all hovering at ``firmware.takeoff_altitude_m`` (when z is not given).
        landed_z: the body's z standing on the floor, metres.

    Returns:
        One :class:`DroneStart` per drone.

    Raises:
        InputError: ``initial_positions`` is not (n, 3) or (n, 2).
    """
    n = len(names)
    z0 = s.firmware.takeoff_altitude_m if airborne else landed_z
    if initial_positions is None:
        pos = _default_positions(s, names, z0)
    else:
        given = np.asarray(initial_positions, dtype=float)
        if given.ndim != 2 or given.shape[0] != n or given.shape[1] not in (2, 3):
            raise InputError(
                f"initial_positions: shape {given.shape}; expected ({n}, 3) or ({n}, 2)"
            )
        pos = np.empty((n, 3))
        pos[:, : given.shape[1]] = given
        if given.shape[1] == 2:
            pos[:, 2] = z0
    return [DroneStart((p[0], p[1], p[2]), airborne=airborne) for p in pos]


class LabWorld:
    """``n`` emulated AR.Drone 2.0s in their own PyBullet client. Build with :meth:`create`."""

    def __init__(
        self,
        scenario: Scenario,
        names: tuple[str, ...],
        client_id: int,
        body_ids: tuple[int, ...],
        airframe: Airframe,
        clock: MultiRateClock,
        firmware: FirmwareEmulator,
        link: CommandLink,
        limits: SafetyLimits,
        overlay: scene.GuiOverlay | None,
    ) -> None:
        self.scenario = scenario
        self.names = names
        self.n = len(names)
        self.client_id = client_id
        self.body_ids = body_ids
        self.airframe = airframe
        self.clock = clock
        self.firmware = firmware
        self.link = link
        self.limits = limits
        self.tick = 0
        self.motor_thrust_n = np.zeros((self.n, 4))
        self.external_force_n = np.zeros((self.n, 3))
        self.crashed = np.zeros(self.n, dtype=bool)
        self.crash_reason = [""] * self.n
        self._overlay = overlay
        self._gui_drawn_tick = -(10**9)
        self._gui_wall0 = time.perf_counter()
        self._closed = False
        self._dt = clock.dt_s()
        self._decay = airframe.motor_decay(self._dt)
        self._fw_div = clock.divisor("firmware")
        self._cmd_div = clock.divisor("command")
        self._index = {b: i for i, b in enumerate(body_ids)}
        # PyBullet's contact list is only asked for when a contact is possible: a drone near
        # the floor (its hull's half diagonal tilted up to 90 deg, plus a margin) or two drones
        # within two hull diagonals (plus what 4 ticks at 5 m/s cover).
        half_diag = float(
            np.hypot(airframe.hull_half_size_m * np.sqrt(2.0), airframe.hull_half_height_m)
        )
        self._floor_clear_m = half_diag + 0.1
        self._touch_dist_m = 2.0 * half_diag + 5.0 * SAFETY_GEOMETRY_TICKS * clock.dt_s()
        self._contact_possible = True
        self._everyone = np.ones(self.n, dtype=bool)
        self._everyone.setflags(write=False)
        self._clipped = np.zeros((self.n, 4))  # send_command's clipped commands
        self._wrench = np.zeros((self.n, 6))  # world-frame force, torque of the tick (kernel)
        self._wrench_pairs = self._wrench.reshape(self.n, 2, 3)
        # Body-to-world rotations of the last state read, written by the kernels that use
        # them (firmware, motors, state()), not by the read itself.
        self._rot = np.empty((self.n, 3, 3))
        self._derived = np.empty((self.n, 6))  # Euler angles, body rates (when fresh)
        consts = np.zeros(AIRFRAME_CONSTANTS)
        consts[A_DECAY] = self._decay
        consts[A_SHARE] = 1.0 - self._decay
        consts[A_MIX : A_MIX + 16] = airframe.mix.reshape(16)
        consts[A_LINEAR_DRAG : A_LINEAR_DRAG + 3] = airframe.linear_drag_vector
        consts[A_QUADRATIC_DRAG] = airframe.quadratic_drag_kg_m
        self._airframe_consts = consts
        lim = np.zeros(SAFETY_CONSTANTS)
        lim[L_VOLUME_MIN : L_VOLUME_MIN + 3] = limits.volume_min_m
        lim[L_VOLUME_MAX : L_VOLUME_MAX + 3] = limits.volume_max_m
        lim[L_MIN_COS_TILT] = limits.min_cos_tilt
        lim[L_MIN_SEPARATION] = limits.min_separation_m
        lim[L_TOUCH_DISTANCE] = self._touch_dist_m
        lim[L_GEOFENCE] = 1.0 if limits.geofence else 0.0
        self._limits_flat = lim
        self._flat: list[float] = []  # the last state read as PyBullet's floats, 13 a drone
        self._rows: FloatArray = np.zeros((self.n, 13))  # the same, (n, 13)
        self._read_state()

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        scenario: Scenario,
        drones: int | Sequence[str] | None = None,
        *,
        gui: bool = False,
        initial_positions: ArrayLike | None = None,
        airborne: bool = False,
        start: Sequence[DroneStart] | None = None,
        geofence: bool = True,
        seed: int | None = None,
    ) -> LabWorld:
        """Build the world: floor, field markers, one body per drone, firmware and link.

        Args:
            scenario: the scenario (world, drone, firmware, link and physics sections).
            drones: None (the scenario's UAVs, by rank), a count, or names.
            gui: open PyBullet's GUI instead of a headless (DIRECT) client.
            initial_positions: (n, 3) body positions in metres, or (n, 2) floor positions;
                default the UAVs' ``pad_m`` (others in a row). z defaults to standing on the
                floor, or ``firmware.takeoff_altitude_m`` when ``airborne``.
            airborne: start hovering (motors at hover thrust) instead of landed.
            start: one initial state per drone (replaces ``initial_positions`` and
                ``airborne``, which give every drone the same mode, level, at rest).
            geofence: False disables the capture-volume check (identification flights).
            seed: overrides ``scenario.seed`` for the link's packet loss.

        Raises:
            InputError: ``initial_positions`` or ``start`` does not have one row per drone.
            ValueError: ``start`` given together with ``initial_positions`` or ``airborne``.
        """
        names = _drone_names(scenario, drones)
        n = len(names)
        clock = MultiRateClock.from_scenario(scenario)
        airframe = Airframe.from_section(scenario.drone)
        landed_z = airframe.hull_half_height_m
        if start is None:
            start = _uniform_start(scenario, names, initial_positions, airborne, landed_z)
        elif initial_positions is not None or airborne:
            raise ValueError("LabWorld.create: give start, or initial_positions/airborne, not both")
        if len(start) != n:
            raise InputError(f"start: {len(start)} drone states; expected {n}, one per drone")
        pos = np.array([d.position_m for d in start]).reshape(n, 3)
        pos[:, 2] = np.maximum(pos[:, 2], landed_z)
        vel = np.array([d.velocity_m_s for d in start]).reshape(n, 3)
        up = np.array([d.airborne for d in start], dtype=bool)
        client = scene.connect(gui)
        try:
            scene.configure(client, scenario.physics.rate_hz, scenario.physics.gravity_m_s2)
            scene.add_floor(client)
            scene.add_field_markers(client, scenario)
            quat = quaternion_from_yaw(np.array([d.yaw_rad for d in start]))
            bodies = tuple(scene.add_drone(client, airframe, pos[i], quat[i], i) for i in range(n))
            for i in np.flatnonzero(vel.any(axis=1)):
                pb.resetBaseVelocity(
                    bodies[i], vel[i].tolist(), [0.0, 0.0, 0.0], physicsClientId=client
                )
            firmware = FirmwareEmulator(
                n,
                scenario.drone,
                scenario.firmware,
                airframe,
                clock.dt_s("firmware"),
                scenario.physics.gravity_m_s2,
                landed_z,
            )
            rng = streams.rng(scenario.seed if seed is None else seed, Stream.LINK)
            link = CommandLink(n, scenario.link, scenario.physics.rate_hz, rng)
            limits = SafetyLimits.from_section(scenario.world, geofence)
            overlay = scene.GuiOverlay(client, scenario, n) if gui else None
        except BaseException:
            pb.disconnect(physicsClientId=client)
            raise
        world = cls(
            scenario, names, client, bodies, airframe, clock, firmware, link, limits, overlay
        )
        if up.any():
            firmware.start_airborne(up, pos[:, 2], 0.0)
            world.motor_thrust_n[up] = airframe.hover_thrust_n(scenario.physics.gravity_m_s2)
        log.info("lab world: %d drones %s, client %d", n, list(names), client)
        return world

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> LabWorld:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if not self._closed:
            self._closed = True
            pb.disconnect(physicsClientId=self.client_id)

    # -- time ------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulation time, seconds."""
        return self.tick * self._dt

    def is_tick(self, loop: str) -> bool:
        """Whether the current tick (before :meth:`step`) is a tick of ``loop``."""
        return self.tick % self.clock.divisor(loop) == 0

    # -- ground station --------------------------------------------------------------------
    def _mask(self, mask: ArrayLike | None) -> BoolArray:
        if mask is None:
            return self._everyone
        m = np.asarray(mask, dtype=bool)
        if m.shape != (self.n,):
            raise ValueError(f"mask: shape {m.shape}; expected ({self.n},) booleans")
        return m

    def send_command(self, command: ArrayLike, mask: ArrayLike | None = None) -> None:
        """Hand the link (n, 4) normalised commands (see the module doc); clipped to [-1, 1]."""
        cmd = np.asarray(command, dtype=float)
        if cmd.shape != (self.n, 4):
            raise ValueError(f"command: shape {cmd.shape}; expected ({self.n}, 4)")
        # Checked and clipped in one compiled call into a buffer the link copies from.
        if not clip_unit(cmd, self._clipped):
            raise ValueError("command: expected finite numbers, got NaN or inf")
        self.link.offer_command(self._clipped, None if mask is None else self._mask(mask))

    def takeoff(self, mask: ArrayLike | None = None) -> None:
        """ardrone_autonomy ``takeoff``: landed drones climb to ``firmware.takeoff_altitude_m``."""
        self.link.offer_request(REQUEST_TAKEOFF, self._mask(mask))

    def land(self, mask: ArrayLike | None = None) -> None:
        """ardrone_autonomy ``land``: descend at ``firmware.landing_speed_m_s`` and stop motors."""
        self.link.offer_request(REQUEST_LAND, self._mask(mask))

    def emergency(self, mask: ArrayLike | None = None) -> None:
        """ardrone_autonomy ``reset`` while flying: motors off at once."""
        self.link.offer_request(REQUEST_EMERGENCY, self._mask(mask))

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Leave emergency (not for crashed drones): back to landed."""
        self.link.offer_request(REQUEST_RESET, self._mask(mask))

    def set_external_force(self, force_n: ArrayLike) -> None:
        """World-frame force on every drone's centre of mass (a gust), (n, 3) or (3,); held."""
        f = np.broadcast_to(np.asarray(force_n, dtype=float), (self.n, 3))
        self.external_force_n = np.array(f)

    def reset_pose(
        self,
        position_m: ArrayLike,
        yaw_rad: ArrayLike | None = None,
        velocity_m_s: ArrayLike | None = None,
    ) -> None:
        """Place every drone at a pose and velocity.

        Place every drone: positions (n, 3), level with heading ``yaw_rad`` (n,), moving at
        ``velocity_m_s`` (n, 3) world frame, not rotating; hovering drones hold the new altitude.
        """
        pos = np.asarray(position_m, dtype=float).reshape(self.n, 3)
        yaw = np.zeros(self.n) if yaw_rad is None else np.asarray(yaw_rad, dtype=float)
        vel = np.zeros((self.n, 3)) if velocity_m_s is None else np.asarray(velocity_m_s, float)
        quat = quaternion_from_yaw(yaw.reshape(self.n))
        for i, body in enumerate(self.body_ids):
            pb.resetBasePositionAndOrientation(
                body, pos[i].tolist(), quat[i].tolist(), physicsClientId=self.client_id
            )
            pb.resetBaseVelocity(
                body,
                vel.reshape(self.n, 3)[i].tolist(),
                [0.0, 0.0, 0.0],
                physicsClientId=self.client_id,
            )
        self._read_state()
        self.firmware.hold_z[:] = self._pos[:, 2]

    def show_targets(self, points_m: ArrayLike) -> None:
        """Draw target points (k, 3) in the GUI; nothing headless."""
        if self._overlay is not None:
            self._overlay.draw_targets(np.asarray(points_m, dtype=float))

    # -- simulation ------------------------------------------------------------------------
    def step(self, ticks: int = 1) -> tuple[CrashEvent, ...]:
        """Advance ``ticks`` physics ticks; returns the drones newly marked crashed."""
        events: list[CrashEvent] = []
        client = self.client_id
        # Bound once: attribute look-ups cost as much as the arithmetic at this rate.
        apply_force = pb.applyExternalForce
        apply_torque = pb.applyExternalTorque
        step_simulation = pb.stepSimulation
        world_frame = pb.WORLD_FRAME
        fw = self.firmware
        link = self.link
        bodies = tuple(enumerate(self.body_ids))
        rot, wrench = self._rot, self._wrench
        # The same memory as (n, 2, 3): its tolist() gives each body's [force, torque] lists.
        pairs = self._wrench_pairs
        motor_command, yaw_torque = fw.motor_command, fw.yaw_torque_n_m  # written in place
        motor, ext, consts = self.motor_thrust_n, self.external_force_n, self._airframe_consts
        lim = self._limits_flat
        fw_div, cmd_div, dt = self._fw_div, self._cmd_div, self._dt
        floor_clear = self._floor_clear_m
        tick = self.tick
        for _ in range(ticks):
            # The link only on ticks with something to send or to deliver.
            if link.has_request or (link.has_command and tick % cmd_div == 0):
                link.transmit(tick, tick % cmd_div == 0)
            if link.next_due <= tick:
                delivery = link.receive(tick)
                if delivery is not None:
                    fw.receive(delivery, tick * dt)
            if tick % fw_div == 0:
                # Rotations, Euler angles and body rates of the rows: written by the firmware.
                fw.update(tick * dt, self._rows, rot, self._derived, motor)
                self._derived_fresh = True
            # Rotations (again on a firmware tick: cheaper than a second call), motor lag and
            # the loads (the motor commands hold until the next firmware tick).
            motor_step(self._rows, rot, motor, motor_command, yaw_torque, ext, consts, wrench)
            loads, flat = pairs.tolist(), self._flat
            for i, body in bodies:
                # Positional client ids: PyBullet's keyword parsing costs ~0.7 us a call.
                # The position is the state read's own floats (row i starts at 13 i).
                k = 13 * i
                force, torque = loads[i]
                apply_force(body, -1, force, flat[k : k + 3], world_frame, client)
                apply_torque(body, -1, torque, world_frame, client)
            step_simulation(client)
            tick += 1
            self.tick = tick
            before, before_flat = self._rows, self._flat
            self._read_state()
            flat = self._flat
            clear = True
            if tick % SAFETY_GEOMETRY_TICKS == 0:
                clear, self._contact_possible = geometry_screen(self._rows, lim)
            contacts = (
                pb.getContactPoints(physicsClientId=client)
                if self._contact_possible or min(flat[2::13]) < floor_clear
                else ()
            )
            # The reasons, worded, only when something is up: a geometric check failed, two
            # drones touch, or one touched the floor too fast (a landed drone touches it at
            # every tick, which is no reason to word anything).
            if not clear or (contacts and self._contact_alarm(contacts, before_flat)):
                events.extend(self._check_safety(before[:, 7:10], contacts))
        if self._overlay is not None:
            self._gui_frame()
        return tuple(events)

    def _gui_frame(self) -> None:
        """In the GUI: redraw the FOV footprints at about 30 Hz and pace to real time."""
        if self.tick - self._gui_drawn_tick >= self.clock.physics_hz // GUI_DRAW_HZ:
            self._gui_drawn_tick = self.tick
            assert self._overlay is not None
            self._overlay.draw_fov(self._pos)
        ahead = self.t_s - (time.perf_counter() - self._gui_wall0)
        if ahead > 0:
            time.sleep(ahead)

    def run_for(self, seconds: float) -> tuple[CrashEvent, ...]:
        """Step for ``seconds`` of simulation time (rounded to ticks)."""
        return self.step(max(0, round(seconds / self._dt)))

    def _read_state(self) -> None:
        client = self.client_id
        get_pose = pb.getBasePositionAndOrientation
        get_vel = pb.getBaseVelocity
        flat: list[float] = []
        for b in self.body_ids:
            (p, q) = get_pose(b, client)
            (v, w) = get_vel(b, client)
            flat += p
            flat += q
            flat += v
            flat += w
        self._flat = flat
        self._rows = np.array(flat).reshape(self.n, 13)
        # Rotations, Euler angles and body rates only on the ticks that use them (firmware
        # ticks, forces, state()), computed there from the rows.
        self._derived_fresh = False

    @property
    def _pos(self) -> FloatArray:
        """(n, 3) positions of the last state read (a view of its rows)."""
        return self._rows[:, 0:3]

    def _derive(self) -> None:
        """Rotations, Euler angles and body rates of the current tick (``_rot``, ``_derived``)."""
        derive_state(self._rows, self._rot, self._derived)
        self._derived_fresh = True

    def _contacts(self, contacts: tuple[Any, ...]) -> tuple[BoolArray, BoolArray]:
        """Drones touching the floor (n,) and each other (n, n) from PyBullet's contact list."""
        floor = np.zeros(self.n, dtype=bool)
        pair = np.zeros((self.n, self.n), dtype=bool)
        index = self._index
        for c in contacts:
            a, b = index.get(c[1]), index.get(c[2])
            if a is not None and b is not None:
                pair[a, b] = pair[b, a] = True
            elif a is not None:
                floor[a] = True
            elif b is not None:
                floor[b] = True
        return floor, pair

    def _contact_alarm(self, contacts: tuple[Any, ...], before_flat: list[float]) -> bool:
        """Whether PyBullet's contacts may crash a drone: drones touching, or a hard landing.

        The same tests as :func:`testbed.drone.safety.check`'s contact part (the speed is
        the velocity before the tick, from ``before_flat``, the previous state read's
        floats), on the contact tuples themselves: no arrays for the usual landed drone.
        """
        index = self._index
        limit = self.limits.max_landing_speed_m_s
        for c in contacts:
            a, b = index.get(c[1]), index.get(c[2])
            if a is not None and b is not None:
                return True
            i = a if a is not None else b
            if i is not None:
                k = 13 * i + 7
                vx, vy, vz = before_flat[k], before_flat[k + 1], before_flat[k + 2]
                if not (math.sqrt(vx * vx + vy * vy + vz * vz) <= limit):
                    return True
        return False

    def _check_safety(
        self, impact_velocity: FloatArray, contacts: tuple[Any, ...]
    ) -> list[CrashEvent]:
        floor, pair = self._contacts(contacts)
        rotations_from_rows(self._rows, self._rot)  # the read does not compute them
        reasons = check(
            self.limits,
            self.names,
            self._pos,
            self._rot,
            impact_velocity,
            floor,
            pair,
            geometry=self.tick % SAFETY_GEOMETRY_TICKS == 0,
        )
        new = [i for i, r in enumerate(reasons) if r and not self.crashed[i]]
        events = []
        for i in new:
            self.crashed[i] = True
            self.crash_reason[i] = reasons[i]
            events.append(CrashEvent(self.t_s, i, self.names[i], reasons[i]))
            log.warning("t=%.2f s: %s crashed: %s", self.t_s, self.names[i], reasons[i])
        if new:
            mask = np.zeros(self.n, dtype=bool)
            mask[new] = True
            self.firmware.lock_emergency(mask)
        return events

    # -- state -----------------------------------------------------------------------------
    def state(self) -> WorldState:
        """The true state after the last tick (frozen, read-only copies)."""
        if not self._derived_fresh:
            self._derive()
        # Two copies hold the per-tick arrays; the state's fields are read-only views of them.
        rows = self._rows.copy()
        rows.setflags(write=False)
        derived = self._derived.copy()
        derived.setflags(write=False)

        def ro(a: NDArray[Any]) -> NDArray[Any]:
            a = np.array(a)
            a.setflags(write=False)
            return a

        return WorldState(
            t_s=self.t_s,
            tick=self.tick,
            names=self.names,
            position_m=rows[:, 0:3],
            quaternion_xyzw=rows[:, 3:7],
            velocity_m_s=rows[:, 7:10],
            angular_velocity_rad_s=rows[:, 10:13],
            body_rates_rad_s=derived[:, 3:6],
            euler_rad=derived[:, 0:3],
            yaw_rad=derived[:, 2],
            mode=ro(self.firmware.mode),
            command=ro(self.firmware.command),
            crashed=ro(self.crashed),
            crash_reason=tuple(self.crash_reason),
            external_force_n=ro(self.external_force_n),
        )

    def poses(self) -> tuple[FloatArray, FloatArray]:
        """(positions (n, 3) m, quaternions (n, 4) xyzw) after the last tick.

        Read-only copies, the part of :meth:`state` a mocap tick needs, without the rest.
        """
        rows = self._rows.copy()
        rows.setflags(write=False)
        return rows[:, 0:3], rows[:, 3:7]

    def modes(self) -> tuple[Mode, ...]:
        """The firmware state of each drone."""
        return tuple(Mode(int(m)) for m in self.firmware.mode)
