"""The compiled PD tick against the module doc's equations written out in numpy, tick by tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.runtime import PDGains, PositionController, wrap_angle


def _rot(v: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)


class NumpyPD:
    """The reference: controllers.runtime's equations (PD, derivative filter, integral with
    conditional integration and clamp), one numpy operation at a time."""

    def __init__(self, g: PDGains, n: int, dt: float) -> None:
        self.kp = np.tile([g.kp_xy, g.kp_xy, g.kp_z, g.kp_yaw], (n, 1))
        self.kd = np.tile([g.kd_xy, g.kd_xy, g.kd_z, g.kd_yaw], (n, 1))
        self.ki = np.tile([g.ki_xy, g.ki_xy, g.ki_z, 0.0], (n, 1))
        self.limit = np.where(self.ki > 0, g.integral_limit / np.maximum(self.ki, 1e-300), 0.0)
        self.a = math.exp(-dt / g.filter_tau_s) if g.filter_tau_s > 0 else 0.0
        self.rate_f: np.ndarray | None = None
        self.integral = np.zeros((n, 4))
        self.dt = dt
        self.anti_windup = g.anti_windup

    def command(self, pos, vel, yaw, rate, wp, ref):  # type: ignore[no-untyped-def]
        r = np.column_stack([vel, rate])
        self.rate_f = r if self.rate_f is None else self.a * self.rate_f + (1 - self.a) * r
        err = np.column_stack([wp - pos, wrap_angle(ref - yaw)])
        world = self.kp * err - self.kd * self.rate_f + self.ki * self.integral
        c, s = np.cos(yaw), np.sin(yaw)
        u = world.copy()
        u[:, :2] = _rot(world[:, :2], c, s)
        clipped = np.clip(u, -1.0, 1.0)
        if not self.anti_windup:
            self.integral += err * self.dt
        else:
            eb = err.copy()
            eb[:, :2] = _rot(err[:, :2], c, s)
            push = (u != clipped) & (np.sign(eb) == np.sign(u))
            lateral = push[:, 0] | push[:, 1]
            push[:, 0] = push[:, 1] = lateral
            self.integral = np.clip(
                self.integral + np.where(push, 0.0, err * self.dt), -self.limit, self.limit
            )
        return clipped[:, [1, 0, 2, 3]]


@pytest.mark.parametrize("anti_windup", [True, False])
def test_compiled_tick_equals_the_numpy_equations(anti_windup: bool) -> None:
    g = PDGains(0.9, 0.6, 1.1, 0.5, 1.5, 0.2, ki_xy=0.4, ki_z=0.3, filter_tau_s=0.05,
                integral_limit=0.25, anti_windup=anti_windup)  # fmt: skip
    n, rate_hz = 3, 48.0
    pd = PositionController(g, n, rate_hz)
    ref = NumpyPD(g, n, 1.0 / rate_hz)
    rng = np.random.default_rng(11)
    wp = rng.uniform(-3, 3, size=(n, 3))  # far: commands saturate, the guards act
    saturated = 0
    for k in range(200):
        pos = rng.normal(size=(n, 3))
        vel = rng.normal(size=(n, 3))
        yaw = rng.uniform(-4, 4, size=n)
        rate = rng.normal(size=n)
        yref = rng.uniform(-4, 4, size=n)
        got = pd.command(k / rate_hz, pos, vel, yaw, rate, wp, yref)
        want = ref.command(pos, vel, yaw, rate, wp, yref)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(pd.integral, ref.integral, rtol=1e-12, atol=1e-12)
        saturated += int((np.abs(got) == 1.0).any())
    assert saturated > 20
