"""Compiled (numba) fillers of the recorder's Odometry values, all bodies of a tick at once.

:func:`mocap.bags.messages.odometry_row` and :func:`mocap.bags.messages.estimate_row` are the one
definition of the mapping, in plain Python floats; these kernels do the same arithmetic in
the same order (no fast-math, so no reassociation or fused multiply-add), hence the same
doubles bit for bit (tested), for an (n, 85) array in one call of about a microsecond
instead of 3 to 12 us a body. The recorder then sends each row's bytes as they are
(``row.tobytes()`` is the 85 little-endian doubles of the wire format).

Only the recording process imports this module (numba is not needed to write a bag).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

ODOM_VALUES = 85  # mocap.bags.messages.ODOM_VALUES


@njit(cache=True)
def _odometry_row_into(
    out: FloatArray,
    px: float,
    py: float,
    pz: float,
    x: float,
    y: float,
    z: float,
    w: float,
    vx: float,
    vy: float,
    vz: float,
    wx: float,
    wy: float,
    wz: float,
) -> None:
    """``out`` (85,) = odometry_row((px, py, pz), (x, y, z, w), (vx, vy, vz), (wx, wy, wz))."""
    out[:] = 0.0
    out[0], out[1], out[2] = px, py, pz
    out[3], out[4], out[5], out[6] = x, y, z, w
    # v_body = R(q)^T v_world, term for term as odometry_row.
    out[43] = (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + z * w) * vy + 2 * (x * z - y * w) * vz
    out[44] = 2 * (x * y - z * w) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + x * w) * vz
    out[45] = 2 * (x * z + y * w) * vx + 2 * (y * z - x * w) * vy + (1 - 2 * (x * x + y * y)) * vz
    out[46], out[47], out[48] = wx, wy, wz


@njit(cache=True)
def odometry_values(
    position_m: FloatArray,
    quaternion_xyzw: FloatArray,
    velocity_world_m_s: FloatArray,
    body_rates_rad_s: FloatArray,
) -> FloatArray:
    """(n, 85) values of n true states.

    (n, 3) ENU positions, (n, 4) body-to-world quaternions, (n, 3) world velocities m/s, (n, 3)
    body rates rad/s; covariances zero.
    """
    n = position_m.shape[0]
    out = np.empty((n, ODOM_VALUES))
    for i in range(n):
        p, q = position_m[i], quaternion_xyzw[i]
        v, r = velocity_world_m_s[i], body_rates_rad_s[i]
        _odometry_row_into(
            out[i], p[0], p[1], p[2], q[0], q[1], q[2], q[3], v[0], v[1], v[2], r[0], r[1], r[2]
        )
    return out


@njit(cache=True)
def estimate_values(
    position_m: FloatArray,
    yaw_rad: FloatArray,
    velocity_world_m_s: FloatArray,
    yaw_rate_rad_s: FloatArray,
    covariance: FloatArray,
) -> FloatArray:
    """(n, 85) values of n filter estimates, as :func:`mocap.bags.messages.estimate_row`.

    (n, 3) ENU positions, (n,) yaw rad, (n, 3) world velocities m/s, (n,) yaw rates rad/s,
    (n, 8, 8) covariances over ``[x, y, z, yaw, vx, vy, vz, yaw_rate]``.
    """
    n = position_m.shape[0]
    out = np.empty((n, ODOM_VALUES))
    idx = (0, 1, 2, 5)  # Odometry's 6-vector slots of x, y, z, yaw (and vx, vy, vz, wz)
    ra = np.empty((4, 4))
    for k in range(n):
        yaw = yaw_rad[k]
        half = 0.5 * yaw
        p, v = position_m[k], velocity_world_m_s[k]
        row = out[k]
        _odometry_row_into(
            row, p[0], p[1], p[2], 0.0, 0.0, math.sin(half), math.cos(half),
            v[0], v[1], v[2], 0.0, 0.0, yaw_rate_rad_s[k],
        )  # fmt: skip
        cov = covariance[k]
        cy, sy = math.cos(yaw), math.sin(yaw)
        for i in range(4):  # position block [x, y, z, yaw], unrotated
            for j in range(4):
                row[7 + 6 * idx[i] + idx[j]] = cov[i, j]
        # Velocity block rotated to the body, M = (R C) R^T, R the rotation by -yaw on
        # (vx, vy): rows r0 = (cy, sy), r1 = (-sy, cy), as estimate_row writes it out.
        for j in range(4):
            ra[0, j] = cy * cov[4, 4 + j] + sy * cov[5, 4 + j]
            ra[1, j] = -sy * cov[4, 4 + j] + cy * cov[5, 4 + j]
            ra[2, j] = cov[6, 4 + j]
            ra[3, j] = cov[7, 4 + j]
        for i in range(4):
            base = 49 + 6 * idx[i]
            row[base + idx[0]] = ra[i, 0] * cy + ra[i, 1] * sy
            row[base + idx[1]] = ra[i, 0] * -sy + ra[i, 1] * cy
            row[base + idx[2]] = ra[i, 2]
            row[base + idx[3]] = ra[i, 3]
    return out
