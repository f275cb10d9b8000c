"""The emulated motion-capture stream: true poses in, late, noisy, sometimes missing frames out.

The caller (the trial) feeds the true poses of all bodies at each capture tick; the emulator
returns the frames that will arrive (with their arrival times) and keeps them queued until
:meth:`MocapEmulator.arrived` collects those that have arrived by a given time. It knows
nothing of PyBullet. Numbers: :class:`scenarios.sensing.Mocap`'s defaults, each with its
source (Vicon's error from Merriaux et al., Sensors 17(7):1591, 2017; Qualisys's latency test;
vrpn_client_ros's rate).

Effects, in the order a real system produces them, each off when its setting is zero:
marker swap (the body reports another body's pose, or with one body a pose turned half way
about +z, as a symmetric marker set mis-fitted), jump outlier (the position off by
``outlier_jump_m`` in a random direction), noise (per-axis position, small rotation in
world axes), capture volume (a pose outside is not reported, as cortex_ros_bridge does),
random loss and occlusion bursts (two-state model), latency plus jitter (delay
``max(0, latency_s + jitter_s * N(0, 1))``, arrival order kept per body, as a stream over one
connection does). Capture and arrival times are whole nanoseconds.

Cost: this runs at every mocap tick of a trial, so the per-tick arithmetic is one compiled
(numba) kernel over the bodies, the random numbers are drawn for :data:`BLOCK_TICKS` ticks at
once (a fixed number per body and tick, see :data:`NORMALS_PER_TICK`), and the frames are
written into a store that batches are views of: a tick's batch and, in the usual case, the
batch :meth:`MocapEmulator.arrived` returns are slices of it, not copies.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mocap.frames import NS_PER_S, FloatArray, FrameBatch, IntArray, quantize_time
from scenarios import Scenario, streams
from scenarios.sensing import Mocap
from scenarios.streams import Stream
from scenarios.vehicle import Box

log = logging.getLogger(__name__)


# Random numbers are drawn for this many ticks at once: one generator call per block
# instead of two per tick (each call costs about a microsecond of Python).
BLOCK_TICKS = 256
# Per body and tick, whatever is switched on, so that one effect's stream does not shift
# when another is changed: normals 0-2 position noise, 3-5 rotation noise (rotation vector),
# 6-8 jump direction, 9 jitter; uniforms 0 swap, 1 swap partner, 2 jump, 3 occlusion state
# step, 4 random loss.
NORMALS_PER_TICK = 10
UNIFORMS_PER_TICK = 5
_U = NORMALS_PER_TICK  # first uniform column of a draw row

# The emulator's settings and state in one float64 array, one argument of the kernel:
# settings at these indices, then the last arrival time per body (n), then the occlusion
# state per body (n, 0.0 or 1.0).
_ENABLED, _POS_NOISE, _ORI_NOISE, _LATENCY, _JITTER = 0, 1, 2, 3, 4
_LOSS, _OCCLUSION, _P_LEAVE, _P_ENTER = 5, 6, 7, 8
_OUTLIER, _JUMP, _SWAP, _LO, _HI = 9, 10, 11, 12, 15
_N_SETTINGS = 18

# Rows of the counter array (7, n), int64.
COUNTERS = ("captured", "delivered", "lost", "occluded", "outside_volume", "outliers", "swaps")
_CAPTURED, _DELIVERED, _LOST, _OCCLUDED, _OUTSIDE, _OUTLIERS, _SWAPS = range(7)

# The frame store of ``cap`` rows is two flat arrays, so that the kernels take two arguments
# and each field is a contiguous view: int64 ``[body index | taken flag | scratch order]``
# (3 cap) and float64 ``[position (cap, 3) | quaternion (cap, 4) | capture | arrival]`` (9 cap).


def mocap_rng(seed: int, stream: int = 0) -> np.random.Generator:
    """The emulator's generator for a run's seed.

    Args:
        seed: the run's seed.
        stream: the mocap sub-stream telling several emulators apart (0, or
            ``Stream.TUNE_MOCAP`` / ``Stream.TRIAL_MOCAP``).

    Returns:
        The generator of :attr:`scenarios.streams.Stream.MOCAP`, sub-stream ``stream``.
    """
    return streams.rng(seed, Stream.MOCAP, stream)


def _capture_kernel(
    t: float,
    k: int,
    pos: FloatArray,
    quat: FloatArray,
    draws: FloatArray,
    state: FloatArray,
    counts: IntArray,
    store_i: IntArray,
    store_f: FloatArray,
    cap: int,
    tail: int,
) -> int:
    """One capture tick of all bodies: the kept frames, by arrival, into store rows from ``tail``.

    ``pos`` (n, 3) and ``quat`` (n, 4) are the true poses, ``draws[k]`` (n, 15) the tick's
    random numbers; ``state`` and ``counts`` are updated in place. Returns the number of
    frames written (0 to n).
    """
    n = pos.shape[0]
    n_set = _N_SETTINGS
    p = np.empty((n, 3))
    q = np.empty((n, 4))
    arrival = np.empty(n)
    kept = np.empty(n, np.int64)
    m = 0
    if state[_ENABLED] == 0.0:
        for i in range(n):
            p[i] = pos[i]
            q[i] = quat[i]
            arrival[i] = t
            kept[i] = i
            counts[_CAPTURED, i] += 1
            counts[_DELIVERED, i] += 1
        m = n
    else:
        pos_noise = state[_POS_NOISE]
        ori_noise = state[_ORI_NOISE]
        for i in range(n):
            counts[_CAPTURED, i] += 1
            r = draws[k, i]
            # Marker swap: another body's true pose (uniformly among the n - 1 others), or
            # with one body its own turned half way about +z.
            src = i
            swap = r[_U] < state[_SWAP]
            if swap:
                counts[_SWAPS, i] += 1
                if n > 1:
                    src = (i + 1 + int(r[_U + 1] * (n - 1))) % n
            px, py, pz = pos[src, 0], pos[src, 1], pos[src, 2]
            qx, qy, qz, qw = quat[src, 0], quat[src, 1], quat[src, 2], quat[src, 3]
            if swap and n == 1:
                qx, qy, qz, qw = -qy, qx, qw, -qz  # (0, 0, 1, 0) * q
            if r[_U + 2] < state[_OUTLIER]:
                counts[_OUTLIERS, i] += 1
                norm = max(np.sqrt(r[6] * r[6] + r[7] * r[7] + r[8] * r[8]), 1e-12)
                jump = state[_JUMP] / norm
                px += jump * r[6]
                py += jump * r[7]
                pz += jump * r[8]
            px += pos_noise * r[0]
            py += pos_noise * r[1]
            pz += pos_noise * r[2]
            if ori_noise > 0.0:
                # dq from the rotation vector, then dq * q (a rotation in world axes).
                vx, vy, vz = ori_noise * r[3], ori_noise * r[4], ori_noise * r[5]
                a2 = vx * vx + vy * vy + vz * vz
                angle = np.sqrt(a2)
                if a2 < 1e-4:
                    # sin(a/2)/a by its series: exact to 1e-18 below 0.01 rad (mocap noise).
                    scale = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
                else:
                    scale = np.sin(0.5 * angle) / angle
                dx, dy, dz, dw = vx * scale, vy * scale, vz * scale, np.cos(0.5 * angle)
                qx, qy, qz, qw = (
                    dw * qx + dx * qw + dy * qz - dz * qy,
                    dw * qy - dx * qz + dy * qw + dz * qx,
                    dw * qz + dx * qy - dy * qx + dz * qw,
                    dw * qw - dx * qx - dy * qy - dz * qz,
                )
                norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
                qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
            inside = (
                state[_LO] <= px <= state[_HI]
                and state[_LO + 1] <= py <= state[_HI + 1]
                and state[_LO + 2] <= pz <= state[_HI + 2]
            )
            if not inside:
                counts[_OUTSIDE, i] += 1
            # Two-state occlusion model, stepped for every body whether seen or not.
            occluded = state[n_set + n + i] != 0.0
            if state[_OCCLUSION] > 0.0:
                u = r[_U + 3]
                occluded = u >= state[_P_LEAVE] if occluded else u < state[_P_ENTER]
                state[n_set + n + i] = 1.0 if occluded else 0.0
            keep = inside
            if inside and (occluded or r[_U + 4] < state[_LOSS]):
                counts[_LOST, i] += 1
                if occluded:
                    counts[_OCCLUDED, i] += 1
                keep = False
            if state[_JITTER] > 0.0:
                delay = max(state[_LATENCY] + state[_JITTER] * r[9], 0.0)
            else:
                delay = state[_LATENCY]
            a = np.rint((t + delay) * NS_PER_S) / NS_PER_S
            # One stream per body over one connection: a frame never overtakes the previous.
            a = max(a, state[n_set + i])
            if not keep:
                continue
            counts[_DELIVERED, i] += 1
            state[n_set + i] = a
            p[i, 0], p[i, 1], p[i, 2] = px, py, pz
            q[i, 0], q[i, 1], q[i, 2], q[i, 3] = qx, qy, qz, qw
            arrival[i] = a
            # Insertion by arrival time, after equal ones (a stable sort of a few bodies).
            j = m
            while j > 0 and arrival[kept[j - 1]] > a:
                kept[j] = kept[j - 1]
                j -= 1
            kept[j] = i
            m += 1
    for j in range(m):
        i = kept[j]
        row = tail + j
        store_i[row] = i
        store_i[cap + row] = 0
        store_f[3 * row] = p[i, 0]
        store_f[3 * row + 1] = p[i, 1]
        store_f[3 * row + 2] = p[i, 2]
        base = 3 * cap + 4 * row
        store_f[base] = q[i, 0]
        store_f[base + 1] = q[i, 1]
        store_f[base + 2] = q[i, 2]
        store_f[base + 3] = q[i, 3]
        store_f[7 * cap + row] = t
        store_f[8 * cap + row] = arrival[i]
    return m


def _collect_kernel(
    t_now: float, store_i: IntArray, store_f: FloatArray, cap: int, head: int, tail: int
) -> tuple[int, int, int, bool]:
    """Take the pending rows ``[head, tail)`` that have arrived by ``t_now``.

    Returns ``(new head, first row, count, in place)``: with ``in place`` the frames are the
    rows ``[first, first + count)`` as they are (the usual case); otherwise their rows, in
    arrival order (stable: capture order, then the tick's order), are in the scratch region
    ``store_i[2 cap : 2 cap + count]``.
    """
    while head < tail and store_i[cap + head] != 0:
        head += 1
    first = head
    m = 0
    in_place = True
    previous = -np.inf
    for row in range(head, tail):
        if store_i[cap + row] != 0:
            continue  # taken earlier, out of capture order
        a = store_f[8 * cap + row]
        if a <= t_now:
            if row != first + m or a < previous:
                in_place = False
            previous = max(previous, a)
            store_i[2 * cap + m] = row
            m += 1
    if not in_place:
        rows = store_i[2 * cap : 2 * cap + m].copy()
        order = np.argsort(store_f[8 * cap + rows], kind="mergesort")
        for j in range(m):
            store_i[2 * cap + j] = rows[order[j]]
    for j in range(m):
        store_i[cap + store_i[2 * cap + j]] = 1
    while head < tail and store_i[cap + head] != 0:
        head += 1
    return head, first, m, in_place


def _carry_kernel(
    old_i: IntArray,
    old_f: FloatArray,
    old_cap: int,
    head: int,
    tail: int,
    new_i: IntArray,
    new_f: FloatArray,
    new_cap: int,
) -> int:
    """Copy the rows of ``[head, tail)`` not yet taken to the start of a new store; their count."""
    m = 0
    for row in range(head, tail):
        if old_i[old_cap + row] != 0:
            continue
        new_i[m] = old_i[row]
        new_i[new_cap + m] = 0
        for c in range(3):
            new_f[3 * m + c] = old_f[3 * row + c]
        for c in range(4):
            new_f[3 * new_cap + 4 * m + c] = old_f[3 * old_cap + 4 * row + c]
        new_f[7 * new_cap + m] = old_f[7 * old_cap + row]
        new_f[8 * new_cap + m] = old_f[8 * old_cap + row]
        m += 1
    return m


@functools.cache
def _kernels() -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]:
    """The capture, collect and carry kernels, compiled (or loaded from numba's cache).

    On first use rather than at import: ``import mocap`` (say, to read a lab bag) does not
    pull in numba.
    """
    from numba import njit

    return (
        njit(cache=True)(_capture_kernel),
        njit(cache=True)(_collect_kernel),
        njit(cache=True)(_carry_kernel),
    )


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
        self._rng = rng
        n = len(self.bodies)
        state = np.zeros(_N_SETTINGS + 2 * n)
        # Gilbert occlusion model: leave a burst with r = 1 / L, enter with p = rate r / (1 - rate).
        rate = config.occlusion_rate
        p_leave = 1.0 / config.burst_mean_frames
        state[:_LO] = (
            float(config.enabled),
            config.position_noise_m,
            config.orientation_noise_rad,
            config.latency_s,
            config.jitter_s,
            config.loss_rate,
            rate,
            p_leave,
            rate * p_leave / (1.0 - rate),
            config.outlier_prob,
            config.outlier_jump_m,
            config.swap_prob,
        )
        state[_LO:_HI] = capture_volume.min_m
        state[_HI:_N_SETTINGS] = capture_volume.max_m
        state[_N_SETTINGS : _N_SETTINGS + n] = -np.inf  # last arrival per body
        # Start in the stationary distribution, so the long-run rate holds from the first frame.
        state[_N_SETTINGS + n :] = rng.random(n) < rate
        self._state = state
        self._counts = np.zeros((len(COUNTERS), n), np.int64)
        self._last_capture = -np.inf
        self._draws = np.zeros((BLOCK_TICKS, n, NORMALS_PER_TICK + UNIFORMS_PER_TICK))
        self._tick = BLOCK_TICKS  # ticks of the block used: the first capture draws one
        self._head = 0  # pending frames are the untaken rows of [head, tail) of the store
        self._tail = 0
        self._pending = 0
        self._empty = FrameBatch.empty(self.bodies)
        self._capture_k, self._collect_k, self._carry_k = _kernels()
        self._new_store(0)  # the first capture makes the first store, with its block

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
        """Capture rate, Hz."""
        return self.config.rate_hz

    @property
    def period_s(self) -> float:
        """Capture period, s."""
        return 1.0 / self.config.rate_hz

    def capture_times(self, duration_s: float, start_s: float = 0.0) -> FloatArray:
        """Capture ticks ``start + k / rate_hz`` in ``[start, start + duration)``, whole ns, seconds."""
        k = np.arange(int(np.ceil(duration_s * self.config.rate_hz - 1e-9)))
        return quantize_time(start_s + k / self.config.rate_hz)

    def counts(self) -> EmulatorCounts:
        """The counters so far (copies)."""
        return EmulatorCounts(
            self.bodies, **{k: self._counts[i].copy() for i, k in enumerate(COUNTERS)}
        )

    @property
    def pending(self) -> int:
        """Frames captured but not yet collected by :meth:`arrived`."""
        return self._pending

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
            are also queued for :meth:`arrived`. Their arrays are views of the emulator's
            store, written once and never again.
        """
        n = len(self.bodies)
        # C order whatever the caller passes: one compiled variant of the kernel, not one per layout.
        pos = np.ascontiguousarray(positions_m, dtype=np.float64)
        quat = np.ascontiguousarray(quaternions_xyzw, dtype=np.float64)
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
        k = self._tick
        if k == BLOCK_TICKS:
            self._next_block()
            k = 0
        self._tick = k + 1
        if self._tail + n > self._cap:
            self._next_store()
        tail = self._tail
        m = self._capture_k(
            t, k, pos, quat, self._draws, self._state, self._counts, self._si, self._sf,
            self._cap, tail,
        )  # fmt: skip
        if m == 0:
            return self._empty
        self._tail = tail + m
        self._pending += m
        return self._view(tail, tail + m)

    def arrived(self, t_now_s: float) -> FrameBatch:
        """Collect (and remove from the queue) the frames that arrived by ``t_now_s``, by arrival time.

        Ties in arrival time keep capture order, then the order of ``bodies``.
        """
        if self._pending == 0:
            return self._empty
        head, first, m, in_place = self._collect_k(
            float(t_now_s), self._si, self._sf, self._cap, self._head, self._tail
        )
        self._head = head
        if m == 0:
            return self._empty
        self._pending -= m
        if in_place:
            return self._view(first, first + m)
        rows = self._si[2 * self._cap : 2 * self._cap + m].copy()
        return FrameBatch.of_arrays(
            self.bodies,
            self._body_index[rows],
            self._capture[rows],
            self._arrival[rows],
            self._position[rows],
            self._quaternion[rows],
        )

    def _view(self, start: int, stop: int) -> FrameBatch:
        """The store's rows ``[start, stop)`` as a batch (views, no copy)."""
        return FrameBatch.of_arrays(
            self.bodies,
            self._body_index[start:stop],
            self._capture[start:stop],
            self._arrival[start:stop],
            self._position[start:stop],
            self._quaternion[start:stop],
        )

    def _new_store(self, cap: int) -> None:
        """A fresh store of ``cap`` rows; the old one stays alive as long as batches view it."""
        si = np.empty(3 * cap, np.int64)
        sf = np.empty(9 * cap)
        self._si, self._sf, self._cap = si, sf, cap
        self._body_index = si[:cap]
        self._position = sf[: 3 * cap].reshape(cap, 3)
        self._quaternion = sf[3 * cap : 7 * cap].reshape(cap, 4)
        self._capture = sf[7 * cap : 8 * cap]
        self._arrival = sf[8 * cap :]

    def _next_block(self) -> None:
        """Draw the random numbers of the next :data:`BLOCK_TICKS` ticks."""
        if not self.config.enabled:
            return  # an ideal stream draws nothing
        n = len(self.bodies)
        normal = self._rng.standard_normal((BLOCK_TICKS, n, NORMALS_PER_TICK))
        uniform = self._rng.random((BLOCK_TICKS, n, UNIFORMS_PER_TICK))
        self._draws = np.concatenate([normal, uniform], axis=2)

    def _next_store(self) -> None:
        """Move the pending frames to the start of a fresh, larger store.

        A fresh store rather than a reused ring: batches handed out stay views of rows that
        are never written again. Room for a block of ticks, and at least as many rows again
        as are pending, so that a caller who rarely collects costs amortised O(1) per frame.
        """
        n = len(self.bodies)
        old_i, old_f, old_cap = self._si, self._sf, self._cap
        self._new_store(self._pending + max(BLOCK_TICKS * n, self._pending))
        self._tail = self._carry_k(
            old_i, old_f, old_cap, self._head, self._tail, self._si, self._sf, self._cap
        )
        self._head = 0
