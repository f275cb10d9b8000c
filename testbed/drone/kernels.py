"""Compiled (numba) per-tick arithmetic of the lab world and the firmware.

At 240 Hz with two drones the world's work per tick is a few dozen multiplications spread
over tiny arrays; done as numpy calls, each costing about a microsecond whatever its size,
it took about 70 us a tick, several times PyBullet's own step. These kernels do the same
arithmetic in one compiled call each (the world's rate went from about 60 to 125 times real
time: ``testbed bench physics``, ``rtf_world_only`` of ``testbed bench trial``). The readable
numpy formulas are the reference: :mod:`testbed.drone.airframe` (``euler_zyx``,
``body_wrench``, ``drag_force``) and :func:`mocap.bags.messages.rotation_matrices`;
``tests/testbed/test_drone_kernels.py`` checks the kernels against them on random states.

Every kernel writes into arrays the caller owns (no allocation per tick). Shapes use ``n``
drones; units SI; world frame ENU, body frame FLU; quaternions ``(x, y, z, w)``.
``cache=True``: the machine code is kept next to this file and reused by later processes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# The firmware's constant gains, one record of named fields (a (1,) structured array: numba
# reads its fields by name, at the cost of a flat float array). Built by
# :meth:`testbed.drone.firmware.FirmwareEmulator.kernel_gains`; channels in the command's
# order (roll, pitch, vz, yaw rate).
FIRMWARE_GAINS = np.dtype(
    [
        ("ff_slope", np.float64, (4,)),  # reference-slope feed-forward per channel
        ("k_err", np.float64, (4,)),  # inner-loop gain on (reference - measurement)
        ("k_ref", np.float64, (4,)),  # reference models' step: ref += k_ref (target - ref)
        ("kd", np.float64),  # tilt rate damping on the body rates p, q, 1/s
        ("gravity_m_s2", np.float64),
        ("mass_kg", np.float64),
        ("lead", np.float64),  # motor-lag inversion: command = (1 + lead) u - lead thrust
        ("max_thrust_n", np.float64),  # per motor
        ("yaw_torque_max_n_m", np.float64),
        ("izz_kg_m2", np.float64),
        # Hover (an all-zero command), take-off and landing targets (firmware_targets):
        ("hover_map", np.float64, (3, 4)),  # (v_body_x, v_body_y, altitude error) -> targets
        ("hover_limit", np.float64, (4,)),  # |target| bound per channel in hover
        ("takeoff_altitude_m", np.float64),
        ("takeoff_k_per_s", np.float64),  # climb speed per metre below the take-off altitude
        ("takeoff_min_speed_m_s", np.float64),
        ("takeoff_max_speed_m_s", np.float64),
        ("altitude_max_m", np.float64),  # no climbing at or above, no descent at or below
        ("altitude_min_m", np.float64),
    ]
)
# The kernels take the record as its flat float64 view (``gains.view(np.float64)``): numba
# types a structured argument on its slow path, about 7 us a call against 0.1 us for a float
# array. These are the fields' offsets in that view (compile-time constants in the kernels).
_FIELDS = FIRMWARE_GAINS.fields
assert _FIELDS is not None
_OFF = {name: int(field[1]) // 8 for name, field in _FIELDS.items()}
G_FF_SLOPE = _OFF["ff_slope"]
G_K_ERR = _OFF["k_err"]
G_K_REF = _OFF["k_ref"]
G_KD = _OFF["kd"]
G_GRAVITY = _OFF["gravity_m_s2"]
G_MASS = _OFF["mass_kg"]
G_LEAD = _OFF["lead"]
G_MAX_THRUST = _OFF["max_thrust_n"]
G_YAW_MAX = _OFF["yaw_torque_max_n_m"]
G_IZZ = _OFF["izz_kg_m2"]
G_HOVER_MAP = _OFF["hover_map"]
G_HOVER_LIMIT = _OFF["hover_limit"]
G_TAKEOFF_ALT = _OFF["takeoff_altitude_m"]
G_TAKEOFF_K = _OFF["takeoff_k_per_s"]
G_TAKEOFF_MIN = _OFF["takeoff_min_speed_m_s"]
G_TAKEOFF_MAX = _OFF["takeoff_max_speed_m_s"]
G_ALT_MAX = _OFF["altitude_max_m"]
G_ALT_MIN = _OFF["altitude_min_m"]

# Columns of the firmware's per-drone mode table (n, MODE_COLUMNS), 1.0 or 0.0 except
# M_VZ_CONST; rebuilt by the firmware only when a mode changes.
M_FLYING = 0  # flying a command (the others follow the hover, take-off or landing targets)
M_HOVERING = 1  # hovering: holds its altitude
M_VZ_CONST = 2  # vertical speed target added in hover (-landing speed while landing), m/s
M_TAKING_OFF = 3
M_MANEUVER = 4  # taking off or landing: the vz reference is the target itself
M_ACTIVE = 5  # motors running (not landed, not in emergency)
MODE_COLUMNS = 6

# The world's airframe constants, one flat float64 array (motor_step): offsets.
A_DECAY = 0  # motor lag's per-tick decay exp(-dt / tau)
A_SHARE = 1  # its complement 1 - decay: the command's share of one tick's step
A_MIX = 2  # (4, 4) mixer, row-major: [collective, torque x, y, z] = mix @ rotor thrusts
A_LINEAR_DRAG = 18  # (3,) N s/m, negated, zero on z
A_QUADRATIC_DRAG = 21  # kg/m
AIRFRAME_CONSTANTS = 22

# Safety limits of the geometry screen, one flat float64 array: offsets.
L_VOLUME_MIN = 0  # (3,) capture volume, m
L_VOLUME_MAX = 3  # (3,)
L_MIN_COS_TILT = 6
L_MIN_SEPARATION = 7  # m
L_TOUCH_DISTANCE = 8  # m: closer pairs make the contact list worth asking for
L_GEOFENCE = 9  # 1.0 checks the capture volume, 0.0 does not
SAFETY_CONSTANTS = 10


@njit(cache=True)
def rotations_from_rows(rows: FloatArray, rot: FloatArray) -> None:  # pragma: no cover - compiled
    """Body-to-world rotation matrices into ``rot`` (n, 3, 3) from state rows (n, 13).

    A row is ``[position (3), quaternion xyzw (4), velocity (3), angular velocity (3)]``,
    PyBullet's base state; the quaternion is unit (PyBullet normalises it).
    """
    for i in range(rows.shape[0]):
        x = rows[i, 3]
        y = rows[i, 4]
        z = rows[i, 5]
        w = rows[i, 6]
        rot[i, 0, 0] = w * w + x * x - y * y - z * z
        rot[i, 0, 1] = 2.0 * (x * y - w * z)
        rot[i, 0, 2] = 2.0 * (x * z + w * y)
        rot[i, 1, 0] = 2.0 * (x * y + w * z)
        rot[i, 1, 1] = w * w - x * x + y * y - z * z
        rot[i, 1, 2] = 2.0 * (y * z - w * x)
        rot[i, 2, 0] = 2.0 * (x * z - w * y)
        rot[i, 2, 1] = 2.0 * (y * z + w * x)
        rot[i, 2, 2] = w * w - x * x - y * y + z * z


@njit(cache=True)
def motor_step(
    rows: FloatArray,
    rot: FloatArray,
    motor_n: FloatArray,
    motor_command_n: FloatArray,
    yaw_torque_n_m: FloatArray,
    external_n: FloatArray,
    airframe: FloatArray,
    wrench: FloatArray,
) -> None:  # pragma: no cover - compiled
    """One physics tick of the rotors and the airframe's loads, for every drone.

    First the body-to-world rotations of ``rows`` (n, 13) into ``rot`` (n, 3, 3)
    (:func:`rotations_from_rows`). Motor lag, exact zero-order hold:
    ``motor = decay * motor + (1 - decay) * motor_command`` (in place, (n, 4) N). Then the
    wrench ``mix @ motor`` (collective thrust, torque x, y, z in the body frame,
    :class:`testbed.drone.airframe.Airframe`), plus the firmware's direct yaw torque (n,).
    Out, world frame, ``wrench`` (n, 6): force (N) = thrust along body z + drag +
    ``external_n`` (n, 3), then torque (N m) = R @ body torque. Drag
    (``Airframe.drag_force``): the linear drag vector (N s/m, negated, zero on z) times v,
    minus the quadratic drag (kg/m) times |v| v; v is ``rows[:, 7:10]``. ``airframe`` is the
    flat array of the ``A_*`` offsets (decay, 1 - decay, mix, drag).
    """
    rotations_from_rows(rows, rot)
    decay = airframe[A_DECAY]
    share = airframe[A_SHARE]
    quadratic = airframe[A_QUADRATIC_DRAG]
    for i in range(motor_n.shape[0]):
        w0 = 0.0
        w1 = 0.0
        w2 = 0.0
        w3 = yaw_torque_n_m[i]
        for j in range(4):
            m = motor_n[i, j] * decay + motor_command_n[i, j] * share
            motor_n[i, j] = m
            w0 += airframe[A_MIX + j] * m
            w1 += airframe[A_MIX + 4 + j] * m
            w2 += airframe[A_MIX + 8 + j] * m
            w3 += airframe[A_MIX + 12 + j] * m
        vx = rows[i, 7]
        vy = rows[i, 8]
        vz = rows[i, 9]
        quad = quadratic * math.sqrt(vx * vx + vy * vy + vz * vz)
        for k in range(3):
            v = rows[i, 7 + k]
            wrench[i, k] = (
                rot[i, k, 2] * w0 + v * (airframe[A_LINEAR_DRAG + k] - quad) + external_n[i, k]
            )
            wrench[i, 3 + k] = rot[i, k, 0] * w1 + rot[i, k, 1] * w2 + rot[i, k, 2] * w3


@njit(cache=True)
def euler_and_body_rates(
    rows: FloatArray, rot: FloatArray, out: FloatArray
) -> None:  # pragma: no cover
    """ZYX Euler angles and body rates from rotation matrices and angular velocities.

    ZYX Euler angles (roll, pitch, yaw) and body rates (p, q, r) into ``out`` (n, 6), rad
    and rad/s, from rotation matrices (n, 3, 3) and the world angular velocity in ``rows``
    (n, 13), columns 10 to 12 (body rates = R^T omega).
    """
    for i in range(rows.shape[0]):
        out[i, 0] = math.atan2(rot[i, 2, 1], rot[i, 2, 2])
        s = -rot[i, 2, 0]
        out[i, 1] = math.asin(min(max(s, -1.0), 1.0))
        out[i, 2] = math.atan2(rot[i, 1, 0], rot[i, 0, 0])
        wx = rows[i, 10]
        wy = rows[i, 11]
        wz = rows[i, 12]
        for k in range(3):
            out[i, 3 + k] = rot[i, 0, k] * wx + rot[i, 1, k] * wy + rot[i, 2, k] * wz


@njit(cache=True)
def firmware_inner_loops(
    target: FloatArray,
    ref: FloatArray,
    rows: FloatArray,
    rot: FloatArray,
    derived: FloatArray,
    motor_n: FloatArray,
    active: FloatArray,
    gains: FloatArray,
    alloc_lead: FloatArray,
    motor_command_n: FloatArray,
    yaw_torque_n_m: FloatArray,
) -> None:  # pragma: no cover - compiled
    """One firmware tick after the targets are known.

    Reference models, inner loops, lag inversion and thrust limits
    (:meth:`testbed.drone.firmware.FirmwareEmulator.update`).

    Args:
        target: (n, 4) reference targets (roll, pitch rad; vz m/s; yaw rate rad/s).
        ref: (n, 4) the reference models' states, advanced in place by one exact first-order
            step: ``ref += k_ref * (target - ref)``.
        rows: (n, 13) state rows (velocity in columns 7 to 9).
        rot: (n, 3, 3) body-to-world rotation matrices.
        derived: (n, 6) Euler angles and body rates (:func:`euler_and_body_rates`).
        motor_n: (n, 4) current rotor thrusts, N.
        active: (n,) 1.0 where the motors run (not landed, not in emergency), else 0.0.
        gains: the constants, the flat float64 view of a :data:`FIRMWARE_GAINS` record
            (:meth:`FirmwareEmulator.kernel_gains` ``.view(np.float64)``).
        alloc_lead: (4, 4) allocation times (1 + lead): (acc roll, acc pitch, thrust, -) to
            motor commands.
        motor_command_n: (n, 4) out: the thrust each motor is driven towards, N.
        yaw_torque_n_m: (n,) out: the yaw-rate loop's body torque, N m.

    The readable numpy form of these equations is ``inner_loops_reference`` in
    ``tests/testbed/test_drone_kernels.py``, which pins this kernel to it.
    """
    ff_slope = gains[G_FF_SLOPE : G_FF_SLOPE + 4]
    k_err = gains[G_K_ERR : G_K_ERR + 4]
    k_ref = gains[G_K_REF : G_K_REF + 4]
    kd = gains[G_KD]
    g = gains[G_GRAVITY]
    mass = gains[G_MASS]
    lead = gains[G_LEAD]
    fmax = gains[G_MAX_THRUST]
    yaw_max = gains[G_YAW_MAX]
    izz = gains[G_IZZ]
    acc = np.empty(4)
    cmd = np.empty(4)
    for i in range(target.shape[0]):
        meas0 = derived[i, 0]
        meas1 = derived[i, 1]
        meas2 = rows[i, 9]
        meas3 = derived[i, 5]
        for c in range(4):
            diff = target[i, c] - ref[i, c]
            meas = meas0 if c == 0 else meas1 if c == 1 else meas2 if c == 2 else meas3
            acc[c] = diff * ff_slope[c] + k_err[c] * (ref[i, c] - meas)
            ref[i, c] += k_ref[c] * diff
        acc[0] -= kd * derived[i, 3]
        acc[1] -= kd * derived[i, 4]
        acc[2] = (acc[2] + g) * (mass / max(rot[i, 2, 2], 0.5))
        low = math.inf
        high = -math.inf
        for j in range(4):
            v = -lead * motor_n[i, j]
            for c in range(4):
                v += acc[c] * alloc_lead[c, j]
            cmd[j] = v
            low = min(low, v)
            high = max(high, v)
        if high > fmax or low < 0.0:
            # Collective first: shrink the differential thrust until every motor is within
            # [0, max thrust], so attitude transients do not cost altitude.
            collective = min(max(0.25 * (cmd[0] + cmd[1] + cmd[2] + cmd[3]), 0.0), fmax)
            up = high - collective
            down = collective - low
            shrink = min(
                1.0, min((fmax - collective) / max(up, 1e-9), collective / max(down, 1e-9))
            )
            for j in range(4):
                cmd[j] = (cmd[j] - collective) * shrink + collective
        yaw = min(max(acc[3] * izz, -yaw_max), yaw_max)
        a = active[i]
        for j in range(4):
            motor_command_n[i, j] = cmd[j] * a
        yaw_torque_n_m[i] = yaw * a


@njit(cache=True)
def firmware_targets(
    rows: FloatArray,
    rot: FloatArray,
    hold_z: FloatArray,
    cmd_target: FloatArray,
    modes: FloatArray,
    ref: FloatArray,
    gains: FloatArray,
    target: FloatArray,
) -> None:  # pragma: no cover - compiled
    """The firmware's reference targets of one tick, for every drone.

    A drone flying a command (``modes[i, M_FLYING]``) takes ``cmd_target`` (n, 4). The
    others: the hover brake (tilt against the body-frame horizontal velocity) and altitude
    hold, ``hover_map @ (v_body_x, v_body_y, hold_z - z)``, the vz part only while hovering
    plus ``modes[:, M_VZ_CONST]`` (the landing descent), bounded by ``hover_limit``; while
    taking off the climb ``min(max(k (takeoff altitude - z), min speed), max speed)``; while
    taking off or landing the vz reference ``ref[:, 2]`` is set to the target (the
    firmware's own manoeuvre, not the command's response). When a drone flies, every
    drone's vz target is kept from climbing at or above ``altitude_max_m`` and from
    descending at or below ``altitude_min_m``, and the flying drones' ``hold_z`` (n,)
    becomes their altitude (hover holds where the last command left them).

    Args:
        rows: (n, 13) state rows (position 0:3, velocity 7:10, world frame).
        rot: (n, 3, 3) body-to-world rotations.
        hold_z: (n,) hover altitudes, m (updated in place for flying drones).
        cmd_target: (n, 4) the commands' targets (command times the reference scale).
        modes: (n, MODE_COLUMNS) the per-drone mode table (``M_*`` columns).
        ref: (n, 4) reference model states (column 2 set while manoeuvring).
        gains: flat view of a :data:`FIRMWARE_GAINS` record.
        target: (n, 4) out: roll, pitch (rad), vz (m/s), yaw rate (rad/s) targets.

    The readable numpy form is ``targets_reference`` in ``tests/testbed/test_drone_kernels.py``.
    """
    n = rows.shape[0]
    any_flying = False
    for i in range(n):
        if modes[i, M_FLYING] != 0.0:
            any_flying = True
            for c in range(4):
                target[i, c] = cmd_target[i, c]
            continue
        vx = rows[i, 7]
        vy = rows[i, 8]
        vz = rows[i, 9]
        x0 = vx * rot[i, 0, 0] + vy * rot[i, 1, 0] + vz * rot[i, 2, 0]
        x1 = vx * rot[i, 0, 1] + vy * rot[i, 1, 1] + vz * rot[i, 2, 1]
        x2 = hold_z[i] - rows[i, 2]
        for c in range(4):
            t = (
                x0 * gains[G_HOVER_MAP + c]
                + x1 * gains[G_HOVER_MAP + 4 + c]
                + x2 * gains[G_HOVER_MAP + 8 + c]
            )
            if c == 2:
                t = t * modes[i, M_HOVERING] + modes[i, M_VZ_CONST]
            limit = gains[G_HOVER_LIMIT + c]
            target[i, c] = max(min(t, limit), -limit)
        if modes[i, M_TAKING_OFF] != 0.0:
            climb = gains[G_TAKEOFF_K] * (gains[G_TAKEOFF_ALT] - rows[i, 2])
            target[i, 2] = min(max(climb, gains[G_TAKEOFF_MIN]), gains[G_TAKEOFF_MAX])
        if modes[i, M_MANEUVER] != 0.0:
            ref[i, 2] = target[i, 2]
    if any_flying:
        for i in range(n):
            z = rows[i, 2]
            if z >= gains[G_ALT_MAX]:
                target[i, 2] = min(target[i, 2], 0.0)
            if z <= gains[G_ALT_MIN]:
                target[i, 2] = max(target[i, 2], 0.0)
            if modes[i, M_FLYING] != 0.0:
                hold_z[i] = z


@njit(cache=True)
def firmware_step(
    rows: FloatArray,
    rot: FloatArray,
    derived: FloatArray,
    motor_n: FloatArray,
    hold_z: FloatArray,
    cmd_target: FloatArray,
    modes: FloatArray,
    ref: FloatArray,
    gains: FloatArray,
    alloc_lead: FloatArray,
    target: FloatArray,
    motor_command_n: FloatArray,
    yaw_torque_n_m: FloatArray,
) -> None:  # pragma: no cover - compiled
    """One firmware tick in one call: what the state says, the targets, the inner loops.

    :func:`rotations_from_rows` (into ``rot``), :func:`euler_and_body_rates` (into
    ``derived`` (n, 6)), :func:`firmware_targets` (into ``target``), then
    :func:`firmware_inner_loops` (``motor_command_n``, ``yaw_torque_n_m``); the arguments
    are theirs, the motors' ``active`` flags the mode table's ``M_ACTIVE`` column.
    """
    rotations_from_rows(rows, rot)
    euler_and_body_rates(rows, rot, derived)
    firmware_targets(rows, rot, hold_z, cmd_target, modes, ref, gains, target)
    firmware_inner_loops(
        target,
        ref,
        rows,
        rot,
        derived,
        motor_n,
        modes[:, M_ACTIVE],
        gains,
        alloc_lead,
        motor_command_n,
        yaw_torque_n_m,
    )


@njit(cache=True)
def derive_state(
    rows: FloatArray, rot: FloatArray, derived: FloatArray
) -> None:  # pragma: no cover
    """:func:`rotations_from_rows` then :func:`euler_and_body_rates`, in one call."""
    rotations_from_rows(rows, rot)
    euler_and_body_rates(rows, rot, derived)


@njit(cache=True)
def accept_commands(
    command: FloatArray,
    scale: FloatArray,
    out_command: FloatArray,
    out_target: FloatArray,
    flying: NDArray[np.bool_],
) -> bool:  # pragma: no cover - compiled
    """Fresh commands for every drone: clip, scale, and which drones fly.

    ``out_command`` (n, 4) = ``command`` clipped to [-1, 1]; ``out_target`` = that times
    ``scale`` (4,); ``flying`` (n,) is updated to "some channel non-zero" (an all-zero
    command is hover). Returns whether ``flying`` changed.
    """
    changed = False
    for i in range(command.shape[0]):
        nonzero = False
        for c in range(4):
            v = min(max(command[i, c], -1.0), 1.0)
            out_command[i, c] = v
            out_target[i, c] = v * scale[c]
            if v != 0.0:
                nonzero = True
        if nonzero != flying[i]:
            flying[i] = nonzero
            changed = True
    return changed


@njit(cache=True)
def clip_unit(values: FloatArray, out: FloatArray) -> bool:  # pragma: no cover - compiled
    """``out`` = ``values`` clipped to [-1, 1] (same shape, 2-D); False if any is NaN or inf.

    On False ``out`` is partly written and not to be used.
    """
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            if not math.isfinite(v):
                return False
            out[i, j] = min(max(v, -1.0), 1.0)
    return True


@njit(cache=True)
def geometry_screen(
    rows: FloatArray, limits: FloatArray
) -> tuple[bool, bool]:  # pragma: no cover - compiled
    """The common case of the geometric safety checks, for every drone at once.

    Returns ``(clear, near)``: ``clear`` when every drone is inside the capture volume (if
    the geofence is on), tilted less than the limit (R[2, 2] >= min cos tilt, from the
    quaternion ``rows[:, 3:7]``) and every pair is at least the minimum separation apart
    (NaN counts as not clear, so that :func:`testbed.drone.safety.check` words the reason);
    ``near`` when some pair is closer than the touch distance, so that PyBullet's contact
    list is worth asking for.
    Positions are ``rows[:, 0:3]`` (n, 13), metres; ``limits`` the flat ``L_*`` array.
    """
    n = rows.shape[0]
    clear = True
    near = False
    geofence = limits[L_GEOFENCE] != 0.0
    sep = limits[L_MIN_SEPARATION]
    touch = limits[L_TOUCH_DISTANCE]
    sep2 = sep * sep
    touch2 = touch * touch
    for i in range(n):
        if geofence:
            for k in range(3):
                p = rows[i, k]
                if not (p >= limits[L_VOLUME_MIN + k] and p <= limits[L_VOLUME_MAX + k]):
                    clear = False
        x = rows[i, 3]
        y = rows[i, 4]
        z = rows[i, 5]
        w = rows[i, 6]
        if not (w * w - x * x - y * y + z * z >= limits[L_MIN_COS_TILT]):
            clear = False
        for j in range(i + 1, n):
            d2 = 0.0
            for k in range(3):
                d = rows[i, k] - rows[j, k]
                d2 += d * d
            if not (d2 >= sep2):
                clear = False
            if d2 < touch2:
                near = True
    return clear, near


@njit(cache=True)
def min_pair_distance(position_m: FloatArray) -> float:  # pragma: no cover - compiled
    """The smallest distance between two of the (n, 3) positions, metres (inf for n < 2)."""
    best = math.inf
    n = position_m.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            d2 = 0.0
            for k in range(3):
                d = position_m[i, k] - position_m[j, k]
                d2 += d * d
            best = min(best, d2)
    return math.sqrt(best)
