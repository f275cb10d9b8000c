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
    ]
)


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
def motor_forces(
    motor_n: FloatArray,
    drive_n: FloatArray,
    decay: float,
    mix: FloatArray,
    yaw_torque_n_m: FloatArray,
    rot: FloatArray,
    rows: FloatArray,
    linear_drag: FloatArray,
    quadratic_drag_kg_m: float,
    external_n: FloatArray,
    force_n: FloatArray,
    torque_n_m: FloatArray,
) -> None:  # pragma: no cover - compiled
    """One physics tick of the rotors and the airframe's loads, for every drone.

    Motor lag, exact zero-order hold: ``motor = decay * motor + drive`` (in place, (n, 4) N;
    ``drive`` = (1 - decay) * the firmware's motor command). Then the wrench
    ``mix @ motor`` (collective thrust, torque x, y, z in the body frame; ``mix`` (4, 4),
    :class:`testbed.drone.airframe.Airframe`), plus the firmware's direct yaw torque (n,).
    Outputs, world frame: ``force_n`` (n, 3) = thrust along body z + drag + ``external_n``;
    ``torque_n_m`` (n, 3) = R @ body torque. Drag (``Airframe.drag_force``): ``linear_drag``
    (3,) N s/m (negated, zero on z) times v, minus ``quadratic_drag_kg_m`` |v| v; v is the
    velocity in ``rows`` (n, 13), columns 7 to 9.
    """
    for i in range(motor_n.shape[0]):
        w0 = 0.0
        w1 = 0.0
        w2 = 0.0
        w3 = yaw_torque_n_m[i]
        for j in range(4):
            m = motor_n[i, j] * decay + drive_n[i, j]
            motor_n[i, j] = m
            w0 += mix[0, j] * m
            w1 += mix[1, j] * m
            w2 += mix[2, j] * m
            w3 += mix[3, j] * m
        vx = rows[i, 7]
        vy = rows[i, 8]
        vz = rows[i, 9]
        quad = quadratic_drag_kg_m * math.sqrt(vx * vx + vy * vy + vz * vz)
        for k in range(3):
            v = rows[i, 7 + k]
            force_n[i, k] = rot[i, k, 2] * w0 + v * (linear_drag[k] - quad) + external_n[i, k]
            torque_n_m[i, k] = rot[i, k, 0] * w1 + rot[i, k, 1] * w2 + rot[i, k, 2] * w3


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
    gains: NDArray[np.void],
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
        gains: (1,) structured array of dtype :data:`FIRMWARE_GAINS`, the constants
            (:meth:`FirmwareEmulator.kernel_gains`).
        alloc_lead: (4, 4) allocation times (1 + lead): (acc roll, acc pitch, thrust, -) to
            motor commands.
        motor_command_n: (n, 4) out: the thrust each motor is driven towards, N.
        yaw_torque_n_m: (n,) out: the yaw-rate loop's body torque, N m.

    The readable numpy form of these equations is ``inner_loops_reference`` in
    ``tests/testbed/test_drone_kernels.py``, which pins this kernel to it.
    """
    k = gains[0]
    ff_slope = k.ff_slope
    k_err = k.k_err
    k_ref = k.k_ref
    kd = k.kd
    g = k.gravity_m_s2
    mass = k.mass_kg
    lead = k.lead
    fmax = k.max_thrust_n
    yaw_max = k.yaw_torque_max_n_m
    izz = k.izz_kg_m2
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
def geometry_screen(
    rows: FloatArray,
    rot: FloatArray,
    volume_min_m: FloatArray,
    volume_max_m: FloatArray,
    geofence: bool,
    min_cos_tilt: float,
    min_separation_m: float,
    touch_distance_m: float,
) -> tuple[bool, bool]:  # pragma: no cover - compiled
    """The common case of the geometric safety checks, for every drone at once.

    Returns ``(clear, near)``: ``clear`` when every drone is inside the capture volume (if
    ``geofence``), tilted less than the limit (R[2, 2] >= ``min_cos_tilt``) and every pair is
    at least ``min_separation_m`` apart (NaN counts as not clear, so that
    :func:`testbed.drone.safety.check` words the reason); ``near`` when some pair is closer
    than ``touch_distance_m``, so that PyBullet's contact list is worth asking for.
    Positions are ``rows[:, 0:3]`` (n, 13), metres; rot (n, 3, 3).
    """
    n = rows.shape[0]
    clear = True
    near = False
    sep2 = min_separation_m * min_separation_m
    touch2 = touch_distance_m * touch_distance_m
    for i in range(n):
        if geofence:
            for k in range(3):
                p = rows[i, k]
                if not (p >= volume_min_m[k] and p <= volume_max_m[k]):
                    clear = False
        if not (rot[i, 2, 2] >= min_cos_tilt):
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
