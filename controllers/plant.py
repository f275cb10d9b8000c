"""Per-axis plant models of the AR.Drone 2.0 with its firmware, as python-control systems.

The ground station does not fly motors: it sends a normalised command ``u`` in [-1, 1] per
axis and the firmware closes the attitude, vertical-speed and yaw-rate loops. What the
position controller sees per axis is therefore (reference: tum_ardrone's identified model,
``src/stateestimation/DroneKalmanFilter.cpp`` with ``cfg/StateestimationParams.cfg``; limits
from ARDroneLib's ``config_keys.h``):

* lateral (x and y alike, body frame): tilt' = (euler_max u - tilt) / tilt_tau,
  v' = g tilt - linear_drag v, x' = v (tilt small, so g tan(tilt) ~ g tilt);
* vertical: vz' = (vz_max u - vz) / vz_tau, z' = vz;
* yaw: r' = (yaw_rate_max u - r) / yaw_rate_tau, psi' = r.

Each plant has one input (the command fraction) and two outputs: the position (m or rad)
and its rate (m/s or rad/s), the rate because the runtime PD takes its derivative from the
measured velocity. The loop latency (mocap plus command link) is a pure input delay; the
discrete model realises it exactly under a zero-order hold (integer samples as a shift
register, the fraction of a sample by splitting the hold interval).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import control
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from scenarios import Scenario
from scenarios.vehicle import Drone

Axis = Literal["xy", "z", "yaw"]
AXES: tuple[Axis, ...] = ("xy", "z", "yaw")
Array = NDArray[np.float64]


@dataclass(frozen=True)
class AxisPlant:
    """A continuous plant ``x' = A x + B u``, outputs ``C x`` = (position, rate).

    Shapes: ``A`` (n, n), ``B`` (n,), ``C`` (2, n). ``gain`` is the command-to-rate scale in
    the integrator chain (rad/s^2 of tilt-driven acceleration per unit command for xy,
    m/s per unit for z, rad/s per unit for yaw); ``unit`` names the position unit.
    """

    axis: Axis
    A: Array
    B: Array
    C: Array
    unit: str

    def ss(self) -> control.StateSpace:
        """The plant as a python-control system, inputs u, outputs (position, rate)."""
        return control.ss(self.A, self.B[:, None], self.C, np.zeros((2, 1)))

    def tf(self) -> control.TransferFunction:
        """Command to position as a transfer function."""
        return control.ss2tf(self.ss()[0, 0])


def lateral_plant(drone: Drone, gravity_m_s2: float) -> AxisPlant:
    """Command fraction to body-frame position (m); states (tilt rad, v m/s, x m)."""
    tilt_max = math.radians(drone.euler_angle_max_deg)
    tau = drone.tilt_tau_s
    A = np.array(
        [
            [-1.0 / tau, 0.0, 0.0],
            [gravity_m_s2, -drone.linear_drag_per_s, 0.0],
            [0.0, 1.0, 0.0],
        ]
    )
    B = np.array([tilt_max / tau, 0.0, 0.0])
    C = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    return AxisPlant("xy", A, B, C, "m")


def vertical_plant(drone: Drone) -> AxisPlant:
    """Command fraction to altitude (m); states (vz m/s, z m)."""
    tau = drone.vz_tau_s
    A = np.array([[-1.0 / tau, 0.0], [1.0, 0.0]])
    B = np.array([drone.control_vz_max_m_s / tau, 0.0])
    C = np.array([[0.0, 1.0], [1.0, 0.0]])
    return AxisPlant("z", A, B, C, "m")


def yaw_plant(drone: Drone) -> AxisPlant:
    """Command fraction to yaw (rad about +z); states (yaw rate rad/s, yaw rad)."""
    tau = drone.yaw_rate_tau_s
    A = np.array([[-1.0 / tau, 0.0], [1.0, 0.0]])
    B = np.array([math.radians(drone.control_yaw_deg_s) / tau, 0.0])
    C = np.array([[0.0, 1.0], [1.0, 0.0]])
    return AxisPlant("yaw", A, B, C, "rad")


def axis_plants(s: Scenario) -> dict[Axis, AxisPlant]:
    """The three continuous plants from the scenario's ``[drone]`` and ``[physics]`` sections."""
    return {
        "xy": lateral_plant(s.drone, s.physics.gravity_m_s2),
        "z": vertical_plant(s.drone),
        "yaw": yaw_plant(s.drone),
    }


def loop_latency_s(s: Scenario) -> float:
    """The loop's pure delay (s): mocap latency (when the mocap is on) plus command link latency."""
    mocap = s.mocap.latency_s if s.mocap.enabled else 0.0
    return float(mocap + s.link.latency_s)


@dataclass(frozen=True)
class DiscretePlant:
    """A plant sampled at ``dt`` under a zero-order hold with an input delay of ``latency_s``.

    ``x[k+1] = A x[k] + B u[k]``, outputs ``C x[k]`` = (position, rate); the state holds the
    continuous plant's states first, then the delayed commands. Shapes: ``A`` (n, n), ``B``
    (n,), ``C`` (2, n).
    """

    axis: Axis
    A: Array
    B: Array
    C: Array
    dt: float
    latency_s: float
    unit: str

    def ss(self) -> control.StateSpace:
        """The sampled plant as a discrete python-control system (timebase ``dt``)."""
        return control.ss(self.A, self.B[:, None], self.C, np.zeros((2, 1)), self.dt)

    def frequency_response(
        self, omega: Array
    ) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
        """Position and rate responses at ``omega`` (rad/s, shape (w,)), each complex (w,)."""
        z = np.exp(1j * omega * self.dt)
        n = self.A.shape[0]
        eye = np.eye(n)
        # (zI - A)^-1 B for every frequency at once.
        rhs = np.broadcast_to(self.B[:, None], (z.size, n, 1))
        sol = np.linalg.solve(z[:, None, None] * eye - self.A, rhs)[:, :, 0]
        resp: NDArray[np.complex128] = (sol @ self.C.T).astype(np.complex128)
        return resp[:, 0], resp[:, 1]


def _hold_integrals(A: Array, B: Array, span: float) -> tuple[Array, Array]:
    """``e^(A span)`` and ``int_0^span e^(A s) ds B`` via one augmented matrix exponential."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = B
    E = expm(M * span)
    return E[:n, :n], E[:n, n]


def discretise(plant: AxisPlant, rate_hz: float, latency_s: float = 0.0) -> DiscretePlant:
    """Sample ``plant`` at ``rate_hz`` (ZOH) with the input delayed by ``latency_s`` (exact).

    A delay of ``m T + d`` (``0 <= d < T``) makes the plant see ``u[k-m-1]`` for the first ``d``
    of each hold interval and ``u[k-m]`` for the rest; the commands ``u[k-1] ... u[k-m-1]`` are
    extra states.
    """
    if rate_hz <= 0 or latency_s < 0:
        raise ValueError(f"expected rate_hz > 0 and latency_s >= 0, got {rate_hz}, {latency_s}")
    T = 1.0 / rate_hz
    m = math.floor(latency_s / T + 1e-9)
    d = latency_s - m * T
    if d < 1e-12:
        d = 0.0
    Phi, Gam_full = _hold_integrals(plant.A, plant.B, T)
    n = plant.A.shape[0]
    if d == 0.0:
        gam_now, gam_prev = Gam_full, np.zeros(n)
        taps = m  # u[k-m] drives the plant; store u[k-1..k-m]
    else:
        Phi_late, gam_now = _hold_integrals(plant.A, plant.B, T - d)
        _, gam_early = _hold_integrals(plant.A, plant.B, d)
        gam_prev = Phi_late @ gam_early
        taps = m + 1
    size = n + taps
    A = np.zeros((size, size))
    B = np.zeros(size)
    A[:n, :n] = Phi
    if taps == 0:
        B[:n] = gam_now
    else:
        # Shift register: state n + i holds u[k-1-i].
        B[n] = 1.0
        for i in range(1, taps):
            A[n + i, n + i - 1] = 1.0
        # The plant is driven by u[k-m] (gam_now) and u[k-m-1] (gam_prev).
        if m == 0:
            B[:n] = gam_now
        else:
            A[:n, n + m - 1] += gam_now
        if d > 0.0:
            A[:n, n + m] += gam_prev
    C = np.zeros((2, size))
    C[:, :n] = plant.C
    return DiscretePlant(plant.axis, A, B, C, T, float(latency_s), plant.unit)
