"""The shared conventions: one wrap_angle and one quaternion_from_yaw, used by every package."""

from __future__ import annotations

import numpy as np

import controllers.runtime
import mocap
import mocap.filters
import mocap.frames
import testbed.drone.world
from mocap.frames import yaw_from_quaternion
from scenarios.conventions import quaternion_from_yaw, wrap_angle


def test_wrap_angle_lands_in_half_open_interval_and_keeps_the_angle() -> None:
    a = np.array([-3 * np.pi, -np.pi, -0.5, 0.0, np.pi - 1e-9, np.pi, 7.0, 40.0])
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert w[1] == -np.pi and w[5] == -np.pi  # pi itself maps to -pi
    assert float(wrap_angle(0.25)) == 0.25


def test_quaternion_from_yaw_is_level_unit_and_round_trips() -> None:
    yaw = np.linspace(-np.pi + 1e-6, np.pi - 1e-6, 17)
    q = quaternion_from_yaw(yaw)
    assert q.shape == (17, 4)
    np.testing.assert_array_equal(q[:, :2], 0.0)  # no roll, no pitch
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(yaw_from_quaternion(q), yaw, atol=1e-12)
    assert quaternion_from_yaw(np.zeros((2, 3))).shape == (2, 3, 4)


def test_every_package_uses_the_one_definition() -> None:
    assert controllers.runtime.wrap_angle is wrap_angle
    assert mocap.frames.wrap_angle is wrap_angle
    assert mocap.filters.wrap_angle is wrap_angle
    assert mocap.quaternion_from_yaw is quaternion_from_yaw
    assert testbed.drone.world.quaternion_from_yaw is quaternion_from_yaw
