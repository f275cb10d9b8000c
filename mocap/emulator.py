"""The emulated motion-capture stream: true poses in, late, noisy, sometimes missing frames out.

The caller (the trial) feeds the true poses of all bodies at each capture tick; the emulator
returns the frames that will arrive (with their arrival times) and keeps them queued until
:meth:`MocapEmulator.arrived` collects those that have arrived by a given time. It knows
nothing of PyBullet. Numbers: ``shared/reference/ardrone2-and-lab.md`` (defaults in
:class:`scenarios.sensing.Mocap`).

Effects, in the order a real system produces them, each off when its setting is zero:
marker swap (the body reports another body's pose, or with one body a pose turned half way
about +z, as a symmetric marker set mis-fitted), jump outlier (the position off by
``outlier_jump_m`` in a random direction), noise (per-axis position, small rotation in
world axes), capture volume (a pose outside is not reported, as cortex_ros_bridge does),
random loss and occlusion bursts (two-state model), latency plus jitter (delay
``max(0, latency_s + jitter_s * N(0, 1))``, arrival order kept per body, as a stream over one
connection does). Capture and arrival times are whole nanoseconds.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocap.frames import (
    NS_PER_S,
    FloatArray,
    FrameBatch,
    IntArray,
    quantize_time,
    quaternion_from_rotvec,
    quaternion_multiply,
)
from scenarios import Scenario
from scenarios.sensing import Mocap
from scenarios.vehicle import Box

log = logging.getLogger(__name__)

# Tags the mocap stream in the scenario seed's SeedSequence ("mocap" in ASCII), so that
# it is independent of the other streams derived from the same seed.
MOCAP_STREAM = 0x6D6F636170
_add_reduce = np.add.reduce
_and_reduce = np.logical_and.reduce


def mocap_rng(seed: int, stream: int = 0) -> np.random.Generator:
    """The emulator's generator for a scenario seed (``stream`` tells several apart)."""
    return np.random.default_rng(np.random.SeedSequence([seed, MOCAP_STREAM, stream]))


@dataclass(frozen=True)
class EmulatorCounts:
    """What happened to the captured poses so far, per body (arrays (n,), int64).

    ``delivered`` = ``captured - outside_volume - lost``; a frame can be an outlier or a swap
    and still be lost. ``lost`` counts random loss and occlusion together; ``occluded`` the
    occlusion part alone.
    """

    bodies: tuple[str, ...]
    captured: IntArray
    delivered: IntArray
    lost: IntArray
    occluded: IntArray
    outside_volume: IntArray
    outliers: IntArray
    swaps: IntArray


class MocapEmulator:
    """One stream per rigid body at ``config.rate_hz``, all effects from the ``[mocap]`` section.

    Args:
        config: the scenario's ``[mocap]`` section.
        bodies: body names, in the order of the pose arrays given to :meth:`capture`.
        capture_volume: the box (ENU, metres) outside which poses are not reported.
        rng: the emulator's own generator (see :func:`mocap_rng`).
    """

    def __init__(
        self,
        config: Mocap,
        bodies: Sequence[str],
        capture_volume: Box,
        rng: np.random.Generator,
    ) -> None:
        if not bodies:
            raise ValueError("expected at least one body")
        if len(set(bodies)) != len(bodies):
            raise ValueError(f"duplicate body names in {list(bodies)}")
        self.config = config
        self.bodies: tuple[str, ...] = tuple(bodies)
        self._lo = np.asarray(capture_volume.min_m, dtype=np.float64)
        self._hi = np.asarray(capture_volume.max_m, dtype=np.float64)
        self._rng = rng
        n = len(self.bodies)
        self._index = np.arange(n, dtype=np.int64)
        self._last_capture = -np.inf
        self._last_arrival = np.full(n, -np.inf)
        self._pending: list[FrameBatch] = []
        # Gilbert occlusion model: leave a burst with r = 1 / L, enter with p = rate r / (1 - rate).
        rate = config.occlusion_rate
        self._p_leave = 1.0 / config.burst_mean_frames
        self._p_enter = rate * self._p_leave / (1.0 - rate)
        self._any_loss = config.loss_rate > 0.0 or rate > 0.0
        self._any_outlier = config.outlier_prob > 0.0 or config.swap_prob > 0.0
        # Start in the stationary distribution, so the long-run rate holds from the first frame.
        self._occluded = rng.random(n) < rate
        self._counts = {
            k: np.zeros(n, np.int64)
            for k in (
                "captured",
                "delivered",
                "lost",
                "occluded",
                "outside_volume",
                "outliers",
                "swaps",
            )
        }

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, rng: np.random.Generator | None = None
    ) -> MocapEmulator:
        """The emulator for a scenario: its UAVs as bodies, its capture volume, its seed."""
        return cls(
            scenario.mocap,
            [u.name for u in scenario.uavs],
            scenario.world.capture_volume,
            mocap_rng(scenario.seed) if rng is None else rng,
        )

    @property
    def rate_hz(self) -> int:
        return self.config.rate_hz

    @property
    def period_s(self) -> float:
        return 1.0 / self.config.rate_hz

    def capture_times(self, duration_s: float, start_s: float = 0.0) -> FloatArray:
        """Capture ticks ``start + k / rate_hz`` in ``[start, start + duration)``, whole ns, seconds."""
        k = np.arange(int(np.ceil(duration_s * self.config.rate_hz - 1e-9)))
        return quantize_time(start_s + k / self.config.rate_hz)

    def counts(self) -> EmulatorCounts:
        """The counters so far (copies)."""
        return EmulatorCounts(self.bodies, **{k: v.copy() for k, v in self._counts.items()})

    @property
    def pending(self) -> int:
        """Frames captured but not yet collected by :meth:`arrived`."""
        return sum(len(b) for b in self._pending)

    def capture(
        self, t_capture_s: float, positions_m: FloatArray, quaternions_xyzw: FloatArray
    ) -> FrameBatch:
        """Capture the true poses of all bodies at one tick; return the frames that will arrive.

        Args:
            t_capture_s: the capture time, seconds (snapped to whole ns; must increase).
            positions_m: (n, 3) true ENU positions, metres, in the order of ``bodies``.
            quaternions_xyzw: (n, 4) true unit quaternions ``(x, y, z, w)``, body to world.

        Returns:
            The frames of this tick that are not lost (0 to n), sorted by arrival time; they
            are also queued for :meth:`arrived`.
        """
        n = len(self.bodies)
        pos = np.asarray(positions_m, dtype=np.float64)
        quat = np.asarray(quaternions_xyzw, dtype=np.float64)
        if pos.shape != (n, 3) or quat.shape != (n, 4):
            raise ValueError(
                f"expected positions ({n}, 3) and quaternions ({n}, 4) for bodies "
                f"{self.bodies}, got {pos.shape} and {quat.shape}"
            )
        t = round(float(t_capture_s) * NS_PER_S) / NS_PER_S  # whole ns, as quantize_time
        if t <= self._last_capture:
            raise ValueError(
                f"capture time {t} s does not follow the previous one {self._last_capture} s"
            )
        self._last_capture = t
        self._counts["captured"] += 1
        cfg = self.config
        if not cfg.enabled:
            batch = FrameBatch(
                self.bodies,
                self._index.copy(),
                np.full(n, t),
                np.full(n, t),
                pos.copy(),
                quat.copy(),
            )
            self._counts["delivered"] += 1
            self._pending.append(batch)
            return batch
        rng = self._rng
        # A fixed number of draws per tick, whatever is switched on: the stream of one
        # effect does not shift when another effect is changed.
        normal = rng.standard_normal((n, 10))
        uniform = rng.random((n, 6))
        if self._any_outlier:
            pos, quat = self._outliers(pos, quat, normal[:, 6:9], uniform[:, 0:3])
        pos = pos + cfg.position_noise_m * normal[:, 0:3]
        if cfg.orientation_noise_rad > 0.0:
            dq = quaternion_from_rotvec(cfg.orientation_noise_rad * normal[:, 3:6])
            quat = quaternion_multiply(dq, quat)
            quat /= np.sqrt(_add_reduce(quat * quat, axis=1))[:, None]
        # Only the effects that are on cost array operations: this runs at every mocap tick.
        # ufunc reductions directly (np.sum, ndarray.all wrap them in Python).
        counts = self._counts
        keep = _and_reduce((pos >= self._lo) & (pos <= self._hi), axis=1)
        if not _and_reduce(keep, axis=None):
            counts["outside_volume"] += ~keep
        if self._any_loss:
            self._step_occlusion(uniform[:, 3])
            lost = keep & ((uniform[:, 4] < cfg.loss_rate) | self._occluded)
            counts["occluded"] += keep & self._occluded
            counts["lost"] += lost
            keep = keep & ~lost
        counts["delivered"] += keep
        all_kept = bool(_and_reduce(keep, axis=None))
        if cfg.jitter_s > 0.0:
            delay = np.maximum(cfg.latency_s + cfg.jitter_s * normal[:, 9], 0.0)
            arrival = np.rint((t + delay) * NS_PER_S) / NS_PER_S
        else:
            arrival = np.full(n, round((t + cfg.latency_s) * NS_PER_S) / NS_PER_S)
        arrival = np.maximum(arrival, self._last_arrival)
        if all_kept and (n == 1 or _and_reduce(arrival[:-1] <= arrival[1:], axis=None)):
            # The usual tick: every frame kept and already in arrival order, so the batch is
            # the arrays themselves (fresh this tick), not fancy-indexed copies of them.
            self._last_arrival = arrival.copy()
            if cfg.orientation_noise_rad <= 0.0:
                quat = quat.copy()  # otherwise still the caller's (or the swap's) array
            batch = FrameBatch(self.bodies, self._index.copy(), np.full(n, t), arrival, pos, quat)
            self._pending.append(batch)
            return batch
        self._last_arrival = np.where(keep, arrival, self._last_arrival)
        idx = keep.nonzero()[0]
        if idx.shape[0] > 1:
            idx = idx[np.argsort(arrival[idx], kind="stable")]
        batch = FrameBatch(
            self.bodies,
            self._index[idx],
            np.full(idx.shape[0], t),
            arrival[idx],
            pos[idx],
            quat[idx],
        )
        if len(batch):
            self._pending.append(batch)
        return batch

    def arrived(self, t_now_s: float) -> FrameBatch:
        """Collect (and remove from the queue) the frames that arrived by ``t_now_s``, by arrival time."""
        taken: list[FrameBatch] = []
        kept: list[FrameBatch] = []
        for batch in self._pending:
            arrival = batch.arrival_time_s
            if arrival[-1] <= t_now_s:  # batches are sorted by arrival: all of it is due
                taken.append(batch)
            elif arrival[0] > t_now_s:
                kept.append(batch)
            else:
                due = arrival <= t_now_s
                taken.append(batch.select(due))
                kept.append(batch.select(~due))
        self._pending = kept
        if not taken:
            return FrameBatch.empty(self.bodies)
        if len(taken) == 1:
            return taken[0]
        out = FrameBatch.concatenate(self.bodies, taken)
        order = np.argsort(out.arrival_time_s, kind="stable")
        return out.select(order)

    def _outliers(
        self, pos: FloatArray, quat: FloatArray, normal3: FloatArray, uniform3: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Marker swaps, then jumps, applied to the true poses of some bodies."""
        cfg = self.config
        n = len(self.bodies)
        swap = uniform3[:, 0] < cfg.swap_prob
        if swap.any():
            pos, quat = pos.copy(), quat.copy()
            if n > 1:
                # Another body, uniformly among the n - 1 others.
                other = (self._index + 1 + (uniform3[:, 1] * (n - 1)).astype(np.int64)) % n
                pos[swap] = pos[other[swap]]
                quat[swap] = quat[other[swap]]
            else:
                half_turn = np.array([0.0, 0.0, 1.0, 0.0])
                quat[swap] = quaternion_multiply(half_turn[None, :], quat[swap])
            self._counts["swaps"] += swap
        jump = uniform3[:, 2] < cfg.outlier_prob
        if jump.any():
            direction = normal3 / np.maximum(np.linalg.norm(normal3, axis=1, keepdims=True), 1e-12)
            pos = pos + np.where(jump[:, None], cfg.outlier_jump_m * direction, 0.0)
            self._counts["outliers"] += jump
        return pos, quat

    def _step_occlusion(self, u: FloatArray) -> None:
        """One tick of the two-state occlusion model, per body."""
        if self.config.occlusion_rate <= 0.0:
            return
        leave = self._occluded & (u < self._p_leave)
        enter = ~self._occluded & (u < self._p_enter)
        self._occluded = (self._occluded & ~leave) | enter
