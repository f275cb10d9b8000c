"""Kalman filters that turn mocap frames into state estimates: one filterpy filter per body.

``[filter] backend`` picks who does the arithmetic, with the same results and API: filterpy's
``KalmanFilter`` per body (``"filterpy"``, the reference), or numba kernels over all bodies
at once (``"compiled"``, :mod:`mocap.filter_kernel`, equal to filterpy's within 1e-9).

State per body, ENU world frame, yaw about +z: ``[x, y, z, yaw, vx, vy, vz, yaw_rate]`` for
the constant-velocity model (``cv``), followed by ``[ax, ay, az, yaw_acc]`` for the
constant-acceleration model (``ca``). Measured: position and yaw (from the frame's
quaternion); the yaw innovation is wrapped to [-pi, pi) so that a heading crossing +-pi is
not a 2 pi jump.

Each frame is applied at its capture time (irregular intervals are fine: the transition and
the process noise are those of a continuous white-noise model over the actual interval), and
:meth:`FilterBank.estimate` predicts to the current time without changing the filter: the
latency of the stream is compensated. A frame whose squared Mahalanobis distance (NIS)
exceeds ``gate_chi2`` is rejected and counted. A body re-initialises on the next frame after
``reinit_after_s`` without an accepted frame (rates zero, initial covariance), and re-acquires
after :data:`REINIT_AFTER_REJECTIONS` rejections in a row (the filter locked onto a wrong
pose, the body really jumped, or it out-manoeuvred the model): position and yaw from the
frame, rates kept from the prediction with a widened covariance.

filterpy 2.0.0 pitfalls (its ``common/kinematic.py`` and ``kalman/kalman_filter.py``):
``kinematic_kf`` builds a wrong H, so H is built here by hand; a 1-D ``z`` broadcasts
silently in ``update``, so ``z`` is always passed as a (4, 1) column.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from math import factorial, pi

import numpy as np
from filterpy.kalman import KalmanFilter

from mocap.frames import FloatArray, Frame, FrameBatch, IntArray, yaw_from_quaternion
from scenarios import Scenario
from scenarios.conventions import wrap_angle
from scenarios.sensing import Filter, Mocap

log = logging.getLogger(__name__)

AXES = 4  # x, y, z, yaw
DIM_Z = 4
# The estimate's covariance always covers [x, y, z, yaw, vx, vy, vz, yaw_rate].
DIM_OUT = 8
# A measurement noise of zero (an ideal emulator) would make S singular at start-up.
MIN_POSITION_STD_M = 1e-5
MIN_YAW_STD_RAD = 1e-5
REINIT_AFTER_REJECTIONS = 5
TWO_PI = 2.0 * pi


@dataclass(frozen=True)
class NoiseModel:
    """The numbers one filter runs with (resolved from ``[filter]`` and ``[mocap]``).

    Attributes:
        order: 2 for constant velocity, 3 for constant acceleration (derivatives kept).
        q: (4,) spectral densities of the white noise on the highest derivative, per axis
            x, y, z, yaw (m^2/s^3 and rad^2/s^3 for cv; m^2/s^5 and rad^2/s^5 for ca):
            ``std**2 / rate_hz`` of the ``[filter]`` process stds.
        r: (4,) measurement variances x, y, z (m^2), yaw (rad^2).
        p0: (4 * order,) initial state variances.
        gate_chi2: NIS threshold (4 degrees of freedom).
        reinit_after_s: a gap without accepted frames longer than this re-initialises.
        rate_hz: the stream's nominal rate, to count lost frames from gaps.
        backend: "filterpy" (filterpy's KalmanFilter methods) or "compiled" (numba kernels
            over all bodies, :mod:`mocap.filter_kernel`); see ``[filter] backend``.
    """

    order: int
    q: FloatArray
    r: FloatArray
    p0: FloatArray
    gate_chi2: float
    reinit_after_s: float
    rate_hz: float
    backend: str = "filterpy"

    @property
    def dim_x(self) -> int:
        """The state dimension: 4 axes times the model's order."""
        return AXES * self.order

    @staticmethod
    def from_sections(filt: Filter, mocap: Mocap) -> NoiseModel:
        """Resolve the filter's noise; unset measurement noise takes the emulator's."""
        order = 2 if filt.model == "cv" else 3
        if order == 2:
            std = [filt.process_accel_std_m_s2] * 3 + [filt.process_yaw_accel_std_rad_s2]
        else:
            std = [filt.process_jerk_std_m_s3] * 3 + [filt.process_yaw_jerk_std_rad_s3]
        # A white derivative of this std held over one nominal frame interval, as a
        # spectral density: consistent over irregular intervals (see scenarios.sensing.Filter).
        q = [sd**2 / mocap.rate_hz for sd in std]
        sp = filt.measurement_position_std_m
        sy = filt.measurement_yaw_std_rad
        sp = max(mocap.position_noise_m if sp is None else sp, MIN_POSITION_STD_M)
        sy = max(mocap.orientation_noise_rad if sy is None else sy, MIN_YAW_STD_RAD)
        r = [sp**2] * 3 + [sy**2]
        p0 = list(r)
        p0 += [filt.initial_velocity_std_m_s**2] * 3 + [filt.initial_yaw_rate_std_rad_s**2]
        if order == 3:
            p0 += [filt.initial_accel_std_m_s2**2] * 3 + [filt.initial_yaw_rate_std_rad_s**2]
        return NoiseModel(
            order,
            np.array(q),
            np.array(r),
            np.array(p0),
            filt.gate_chi2,
            filt.reinit_after_s,
            float(mocap.rate_hz),
            filt.backend,
        )


class Kinematics:
    """Transition F(dt) and process noise Q(dt) of the n-th order kinematic model, per axis.

    ``F(dt) = sum_k dt^k F_k`` and ``Q(dt) = sum_k dt^k Q_k`` with constant matrices built once:
    cheaper than building them per frame, and vectorised over a batch of intervals.
    """

    def __init__(self, order: int, q: FloatArray) -> None:
        m = order
        self.order = m
        self._cache: dict[int, tuple[FloatArray, FloatArray]] = {}
        self.identity = np.eye(AXES * m)
        eye = np.eye(AXES)
        # F_1d(dt)[i, j] = dt^(j-i) / (j-i)!  for j >= i.
        self._f_terms = np.zeros((m, AXES * m, AXES * m))
        for i in range(m):
            for j in range(i, m):
                block = np.zeros((m, m))
                block[i, j] = 1.0 / factorial(j - i)
                self._f_terms[j - i] += np.kron(block, eye)
        # Continuous white noise on derivative m-1, spectral density q: the (i, j) entry is
        # q dt^(2m-1-i-j) / ((m-1-i)! (m-1-j)! (2m-1-i-j)).
        self._q_terms = np.zeros((2 * m, AXES * m, AXES * m))
        qd = np.diag(q)
        for i in range(m):
            for j in range(m):
                p = 2 * m - 1 - i - j
                block = np.zeros((m, m))
                block[i, j] = 1.0 / (factorial(m - 1 - i) * factorial(m - 1 - j) * p)
                self._q_terms[p] += np.kron(block, qd)

    def matrices(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """(F(dt), Q(dt)), cached: frame intervals are whole ns and mostly repeat."""
        key = round(dt * 1e9)
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) >= 256:
                self._cache.clear()
            hit = (self.transition(dt), self.process_noise(dt))
            hit[0].setflags(write=False)
            hit[1].setflags(write=False)
            self._cache[key] = hit
        return hit

    def transition(self, dt: float) -> FloatArray:
        """(d, d) state transition over ``dt`` seconds."""
        out = self._f_terms[0].copy()
        for k in range(1, self.order):
            out += dt**k * self._f_terms[k]
        return out

    def process_noise(self, dt: float) -> FloatArray:
        """(d, d) process noise over ``dt`` seconds."""
        out = np.zeros_like(self._q_terms[0])
        for k in range(1, 2 * self.order):
            out += dt**k * self._q_terms[k]
        return out

    def transition_batch(self, dt: FloatArray) -> FloatArray:
        """(n,) intervals to (n, d, d) transitions."""
        powers = np.asarray(dt)[:, None] ** np.arange(self.order)[None, :]
        return np.tensordot(powers, self._f_terms, axes=1)

    def process_noise_batch(self, dt: FloatArray) -> FloatArray:
        """(n,) intervals to (n, d, d) process noise."""
        powers = np.asarray(dt)[:, None] ** np.arange(2 * self.order)[None, :]
        powers[:, 0] = 0.0
        return np.tensordot(powers, self._q_terms, axes=1)


def _wrap(a: float) -> float:
    """One angle to [-pi, pi) in plain floats (numpy's per-call cost matters per frame)."""
    return (a + pi) % TWO_PI - pi


def measurement_matrix(order: int) -> FloatArray:
    """H (4, 4 * order): picks x, y, z, yaw. Built by hand (filterpy's kinematic_kf is wrong)."""
    H = np.zeros((DIM_Z, AXES * order))
    H[:, :AXES] = np.eye(AXES)
    return H


def batch_step(
    kin: Kinematics,
    x: FloatArray,
    P: FloatArray,
    dt: FloatArray,
    z: FloatArray,
    R: FloatArray,
    gate_chi2: float,
) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray]:
    """One predict + gated update for n filters at once, in numpy (the vectorised reference path).

    The same arithmetic as :class:`BodyFilter` with filterpy (Joseph-form update), written
    out independently of filterpy: the tests pin the filterpy bank to it, and ``testbed bench
    mocap`` times it (``us_per_frame_batch_step_numpy``).

    Args:
        kin: the model's kinematics.
        x: (n, d) states.
        P: (n, d, d) covariances.
        dt: (n,) intervals, seconds.
        z: (n, 4) measurements (x, y, z, yaw).
        R: (4, 4) measurement covariance.
        gate_chi2: NIS threshold.

    Returns:
        (x, P, nis, accepted): the posterior (the prior where the gate rejected), (n,) NIS,
        (n,) bool accepted.
    """
    # matmul rather than einsum: einsum's per-call set-up dominates at these sizes.
    F = kin.transition_batch(dt)
    x = (F @ x[:, :, None])[:, :, 0]
    P = F @ P @ F.transpose(0, 2, 1) + kin.process_noise_batch(dt)
    y = z - x[:, :DIM_Z]
    y[:, 3] = wrap_angle(y[:, 3])
    SI = np.linalg.inv(P[:, :DIM_Z, :DIM_Z] + R)
    SIy = (SI @ y[:, :, None])[:, :, 0]
    nis = np.sum(y * SIy, axis=1)
    K = P[:, :, :DIM_Z] @ SI
    IKH = np.broadcast_to(kin.identity, P.shape).copy()
    IKH[:, :, :DIM_Z] -= K
    x_post = x + (P[:, :, :DIM_Z] @ SIy[:, :, None])[:, :, 0]
    x_post[:, 3] = wrap_angle(x_post[:, 3])
    P_post = IKH @ P @ IKH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
    ok = nis <= gate_chi2
    return (
        np.where(ok[:, None], x_post, x),
        np.where(ok[:, None, None], P_post, P),
        nis,
        ok,
    )


@dataclass(frozen=True)
class Estimate:
    """The bank's estimates at one time, arrays over the n bodies (vectorised for controllers).

    Attributes:
        bodies: body names, the order of every array.
        t_s: the time the estimate is predicted to, seconds.
        valid: (n,) whether the body has had an accepted frame (else NaN state, inf age).
        position_m: (n, 3) ENU position, metres.
        velocity_m_s: (n, 3) ENU velocity, m/s.
        yaw_rad: (n,) yaw about +z in [-pi, pi), radians.
        yaw_rate_rad_s: (n,) yaw rate, rad/s.
        covariance: (n, 8, 8) covariance of ``[x, y, z, yaw, vx, vy, vz, yaw_rate]``.
        age_s: (n,) time since the capture of the last accepted frame, seconds.
        frames: (n,) frames received (accepted, rejected and stale).
        lost: (n,) frames missing from the stream, counted from gaps in capture times at
            the stream's nominal rate (a gap still open is counted when it closes; see ``age_s``).
        rejected: (n,) frames rejected by the Mahalanobis gate.
        stale: (n,) frames older than the filter's state (out of order), ignored.
        reinits: (n,) (re-)initialisations, the first one included.
    """

    bodies: tuple[str, ...]
    t_s: float
    valid: np.ndarray
    position_m: FloatArray
    velocity_m_s: FloatArray
    yaw_rad: FloatArray
    yaw_rate_rad_s: FloatArray
    covariance: FloatArray
    age_s: FloatArray
    frames: IntArray
    lost: IntArray
    rejected: IntArray
    stale: IntArray
    reinits: IntArray


@dataclass(frozen=True)
class Innovation:
    """One processed frame, for consistency checks: NIS, accepted or not."""

    body_index: int
    capture_time_s: float
    nis: float
    accepted: bool


class BodyFilter:
    """One body's filterpy KalmanFilter, its clock and its counters."""

    def __init__(self, model: NoiseModel, kin: Kinematics) -> None:
        self.model = model
        self.kin = kin
        self.kf = KalmanFilter(dim_x=model.dim_x, dim_z=DIM_Z)
        self.kf.H = measurement_matrix(model.order)
        self.kf.R = np.diag(model.r)
        self.initialised = False
        self.t_state = -np.inf
        self.t_accepted = -np.inf
        self.t_seen = -np.inf
        self.rejected_in_row = 0
        self.frames = self.lost = self.rejected = self.stale = self.reinits = 0

    def initialise(self, t: float, z: FloatArray) -> None:
        """Start the filter at time ``t`` on measurement ``z`` (4,); rates zero."""
        x = np.zeros((self.model.dim_x, 1))
        x[:DIM_Z, 0] = z
        self.kf.x = x
        self.kf.P = np.diag(self.model.p0)
        self.t_state = self.t_accepted = t
        self.initialised = True
        self.rejected_in_row = 0
        self.reinits += 1

    def reacquire(self, t: float, z: FloatArray) -> None:
        """Re-initialise on ``z`` after a run of rejections, keeping the predicted rates.

        The frames disagreed with the filter, not necessarily with the motion: after a real
        jump the rates are what they were, after a manoeuvre the prediction is closer than
        zero. The rates keep their predicted covariance widened by the initial one.
        """
        kf = self.kf
        x = kf.x.copy()
        x[:DIM_Z, 0] = z
        x[3, 0] = _wrap(float(z[3]))
        P = kf.P.copy()
        P[:DIM_Z, :] = 0.0
        P[:, :DIM_Z] = 0.0
        P[:DIM_Z, :DIM_Z] = kf.R
        P[DIM_Z:, DIM_Z:] += np.diag(self.model.p0[DIM_Z:])
        kf.x, kf.P = x, P
        self.t_accepted = t
        self.rejected_in_row = 0
        self.reinits += 1

    def process(self, t: float, z: FloatArray) -> tuple[float, bool]:
        """Apply one measurement ``z`` = (x, y, z, yaw) captured at ``t``.

        Returns its NIS (nan when the frame initialised the filter or was stale) and
        whether it was accepted.
        """
        self.frames += 1
        if self.t_seen > -np.inf:
            gap = round((t - self.t_seen) * self.model.rate_hz) - 1
            self.lost += max(gap, 0)
        if t <= self.t_state:
            self.stale += 1
            return float("nan"), False
        self.t_seen = t
        if not self.initialised or t - self.t_accepted > self.model.reinit_after_s:
            if self.initialised:
                log.debug(
                    "re-initialised at %.3f s after %.3f s without a frame", t, t - self.t_accepted
                )
            self.initialise(t, z)
            return float("nan"), True
        kf = self.kf
        F, Q = self.kin.matrices(t - self.t_state)
        kf.predict(F=F, Q=Q)
        self.t_state = t
        if self.rejected_in_row >= REINIT_AFTER_REJECTIONS:
            log.debug("re-acquired at %.3f s after %d rejections", t, self.rejected_in_row)
            self.reacquire(t, z)
            return float("nan"), True
        x_prior, P_prior = kf.x, kf.P
        # The yaw measurement unwrapped next to the state's, so the innovation is wrapped.
        yaw = float(kf.x[3, 0])
        z[3] = yaw + _wrap(float(z[3]) - yaw)
        kf.update(z.reshape(DIM_Z, 1))
        # Gate on filterpy's own innovation and S^-1 (no second inversion); a rejected frame
        # is undone, which is cheaper than gating first since rejections are rare.
        y = kf.y[:, 0]
        nis = float(y @ kf.SI @ y)
        if nis > self.model.gate_chi2:
            kf.x, kf.P = x_prior, P_prior
            self.rejected += 1
            self.rejected_in_row += 1
            return nis, False
        kf.x[3, 0] = _wrap(float(kf.x[3, 0]))
        self.t_accepted = t
        self.rejected_in_row = 0
        return nis, True


class _CompiledState:
    """The bank's state as arrays for the numba kernels of :mod:`mocap.filter_kernel`.

    One kernel call per :meth:`FilterBank.update` (all frames of the batch, all bodies) and
    one per :meth:`FilterBank.estimate`; numba is imported only when this backend is used.
    """

    def __init__(self, n: int, model: NoiseModel) -> None:
        # Imported here: numba (and the kernels' cache) only when this backend is used.
        from mocap import filter_kernel

        # The kernels (numba dispatchers pickle by reference; a module would not pickle).
        self._update_batch = filter_kernel.update_batch
        self._estimate_all = filter_kernel.estimate_all
        self._initialised_row = filter_kernel.INITIALISED
        self._t_state_row = filter_kernel.T_STATE
        self.n = n
        self.d = model.dim_x
        self.x, self.P, self.clock, self.count = filter_kernel.new_state(n, self.d)
        self.params = filter_kernel.pack_params(
            model.rate_hz,
            model.reinit_after_s,
            model.gate_chi2,
            REINIT_AFTER_REJECTIONS,
            model.q,
            np.diag(model.r),
            model.p0,
        )
        self._nis = np.empty(64)
        self._ok = np.empty(64, dtype=np.bool_)

    def update(
        self, index: IntArray, batch: FrameBatch, innovations: list[Innovation] | None
    ) -> int:
        """Apply the batch's frames (bodies as ``index`` (m,)); returns how many were accepted."""
        m = len(batch)
        if m > self._nis.shape[0]:
            self._nis = np.empty(2 * m)
            self._ok = np.empty(2 * m, dtype=np.bool_)
        # Scratch the kernel writes per frame, kept between calls (read only when recording).
        nis, ok = self._nis, self._ok
        # Contiguous arrays (a no-op for the emulator's batches): a strided view, say columns
        # of a replayed bag's rows, would otherwise cost a second compilation of the kernel.
        c = np.ascontiguousarray
        accepted = self._update_batch(
            self.x,
            self.P,
            self.clock,
            self.count,
            self.params,
            c(index, dtype=np.int64),
            c(batch.capture_time_s, dtype=np.float64),
            c(batch.position_m, dtype=np.float64),
            c(batch.quaternion_xyzw, dtype=np.float64),
            nis,
            ok,
        )
        if accepted < 0:
            k = -1 - accepted
            raise ValueError(
                f"frame {k} of the batch: body index {int(index[k])} is out of range for "
                f"{self.n} bodies"
            )
        if innovations is not None:
            times = batch.capture_time_s.tolist()
            innovations.extend(
                Innovation(i, t, v, a)
                for i, t, v, a in zip(
                    index.tolist(), times, nis[:m].tolist(), ok[:m].tolist(), strict=True
                )
            )
        return int(accepted)

    def state(self, i: int) -> tuple[float, FloatArray, FloatArray]:
        """(state time, x (d,), P (d, d)) of body ``i``, copies (nan if not initialised)."""
        if not self.count[self._initialised_row, i]:
            d = self.d
            return float("nan"), np.full(d, np.nan), np.full((d, d), np.nan)
        return float(self.clock[self._t_state_row, i]), self.x[i].copy(), self.P[i].copy()

    def estimate(self, bodies: tuple[str, ...], t_now_s: float) -> Estimate:
        """Every body predicted to ``t_now_s`` in one kernel call (see FilterBank.estimate)."""
        n = self.n
        x = np.empty((n, self.d))
        P = np.empty((n, DIM_OUT, DIM_OUT))
        age = np.empty(n)
        valid = np.empty(n, dtype=np.bool_)
        counters = np.empty((5, n), dtype=np.int64)
        t = float(t_now_s)
        self._estimate_all(
            t, self.x, self.P, self.clock, self.count, self.params, x, P, age, valid, counters
        )
        return Estimate(
            bodies=bodies,
            t_s=t,
            valid=valid,
            position_m=x[:, 0:3],
            velocity_m_s=x[:, AXES : AXES + 3],
            yaw_rad=x[:, 3],
            yaw_rate_rad_s=x[:, AXES + 3],
            covariance=P,
            age_s=age,
            frames=counters[0],
            lost=counters[1],
            rejected=counters[2],
            stale=counters[3],
            reinits=counters[4],
        )


class FilterBank:
    """One Kalman filter per body (filterpy, or the compiled kernels), fed frames, asked for estimates.

    Args:
        bodies: body names (the order of every output array).
        model: the resolved noise (see :meth:`NoiseModel.from_sections`).
    """

    def __init__(self, bodies: Sequence[str], model: NoiseModel) -> None:
        if not bodies:
            raise ValueError("expected at least one body")
        self.bodies: tuple[str, ...] = tuple(bodies)
        self.model = model
        self.kin = Kinematics(model.order, model.q)
        self._lookup = {b: i for i, b in enumerate(self.bodies)}
        self.innovations: list[Innovation] | None = None
        self._compiled = model.backend == "compiled"
        if self._compiled:
            self._filters: list[BodyFilter] = []
            self._kernel = _CompiledState(len(self.bodies), model)
        else:
            self._filters = [BodyFilter(model, self.kin) for _ in self.bodies]

    @classmethod
    def from_scenario(cls, scenario: Scenario, bodies: Sequence[str] | None = None) -> FilterBank:
        """The bank for a scenario's UAVs (or the given bodies), ``[filter]`` and ``[mocap]``."""
        names = [u.name for u in scenario.uavs] if bodies is None else list(bodies)
        return cls(names, NoiseModel.from_sections(scenario.filter, scenario.mocap))

    def record_innovations(self) -> None:
        """Keep an :class:`Innovation` per processed frame in ``self.innovations`` (for tests)."""
        self.innovations = []

    def update(self, frames: FrameBatch | Iterable[Frame]) -> int:
        """Apply frames in the order given (arrival order); returns how many were accepted.

        A frame of a body the bank does not know is a ValueError.
        """
        batch = (
            frames
            if isinstance(frames, FrameBatch)
            else FrameBatch.from_frames(self.bodies, frames)
        )
        if not len(batch):
            return 0
        if batch.bodies == self.bodies:
            index = batch.body_index
        else:
            try:
                remap = np.array([self._lookup[b] for b in batch.bodies], dtype=np.int64)
            except KeyError as exc:
                raise ValueError(
                    f"frames of unknown body {exc.args[0]!r}; expected one of {self.bodies}"
                ) from None
            index = remap[batch.body_index]
        if self._compiled:
            return self._kernel.update(index, batch, self.innovations)
        yaw = yaw_from_quaternion(batch.quaternion_xyzw)
        z_all = np.concatenate([batch.position_m, yaw[:, None]], axis=1)
        accepted = 0
        for k in range(len(batch)):
            f = self._filters[int(index[k])]
            t = float(batch.capture_time_s[k])
            nis, ok = f.process(t, z_all[k].copy())
            accepted += ok
            if self.innovations is not None:
                self.innovations.append(Innovation(int(index[k]), t, nis, ok))
        return accepted

    def state(self, body: str) -> tuple[float, FloatArray, FloatArray]:
        """(state time, x (d,), P (d, d)) of one body's filter, copies (nan if not initialised)."""
        if self._compiled:
            return self._kernel.state(self._lookup[body])
        f = self._filters[self._lookup[body]]
        if not f.initialised:
            d = self.model.dim_x
            return float("nan"), np.full(d, np.nan), np.full((d, d), np.nan)
        return f.t_state, f.kf.x[:, 0].copy(), f.kf.P.copy()

    def estimate(self, t_now_s: float) -> Estimate:
        """Every body's state predicted to ``t_now_s`` (latency compensation); the filters are unchanged.

        A body whose state is later than ``t_now_s`` is reported at its state time.
        """
        if self._compiled:
            return self._kernel.estimate(self.bodies, t_now_s)
        n = len(self.bodies)
        d = self.model.dim_x
        x = np.empty((n, d))
        P = np.empty((n, d, d))
        valid = np.zeros(n, dtype=bool)
        age = np.full(n, np.inf)
        matrices = self.kin.matrices
        # One body at a time with the cached (F, Q) of its interval: the intervals repeat
        # (capture grid, fixed latency), and two 8 x 8 products per body cost less than
        # building the (n, d, d) batch of transitions and process noises every call.
        for i, f in enumerate(self._filters):
            if f.initialised:
                valid[i] = True
                F, Q = matrices(max(t_now_s - f.t_state, 0.0))
                kf = f.kf
                np.matmul(F, kf.x[:, 0], out=x[i])
                np.matmul(F @ kf.P, F.T, out=P[i])
                P[i] += Q
                age[i] = t_now_s - f.t_accepted
            else:
                x[i] = np.nan
                P[i] = np.nan
        x[:, 3] = wrap_angle(x[:, 3])
        fs = self._filters
        return Estimate(
            bodies=self.bodies,
            t_s=float(t_now_s),
            valid=valid,
            position_m=x[:, 0:3],
            velocity_m_s=x[:, AXES : AXES + 3],
            yaw_rad=x[:, 3],
            yaw_rate_rad_s=x[:, AXES + 3],
            covariance=P[:, :DIM_OUT, :DIM_OUT],
            age_s=age,
            frames=np.array([f.frames for f in fs], dtype=np.int64),
            lost=np.array([f.lost for f in fs], dtype=np.int64),
            rejected=np.array([f.rejected for f in fs], dtype=np.int64),
            stale=np.array([f.stale for f in fs], dtype=np.int64),
            reinits=np.array([f.reinits for f in fs], dtype=np.int64),
        )
