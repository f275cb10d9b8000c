"""The frame and angle conventions every package shares, and their two small helpers.

Conventions (the same in scenarios, the learner's grid, the controllers, the mocap emulator
and filters, the simulated world and the ROS bags):

- World frame ENU: x east, y north, z up, metres (ROS REP 103).
- Body frame FLU: x forward, y left, z up.
- Yaw: rotation about +z, radians, counter-clockwise seen from above; wrapped into
  [-pi, pi) by :func:`wrap_angle`.
- Quaternions in ``(x, y, z, w)`` order, as ROS ``geometry_msgs/Quaternion``.

They live here because ``scenarios`` is the one package that ``controllers``, ``mocap`` and
``testbed`` may all import (the dependency rule), so each helper has one definition.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["quaternion_from_yaw", "wrap_angle"]


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Angles wrapped into [-pi, pi).

    Args:
        a: angles in radians, any shape (or a scalar).

    Returns:
        The angles shifted by whole turns into [-pi, pi), radians, same shape as ``a``
        (a 0-d array for a scalar).
    """
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def quaternion_from_yaw(yaw: FloatArray) -> FloatArray:
    """Unit quaternions of a level attitude (no roll, no pitch) with the given heading.

    Args:
        yaw: headings about +z in radians, shape (...,), usually (m,).

    Returns:
        Quaternions ``(x, y, z, w)``, shape (..., 4): ``(0, 0, sin(yaw/2), cos(yaw/2))``.
    """
    yaw = np.asarray(yaw, dtype=np.float64)
    out = np.zeros((*yaw.shape, 4))
    out[..., 2] = np.sin(0.5 * yaw)
    out[..., 3] = np.cos(0.5 * yaw)
    return out
