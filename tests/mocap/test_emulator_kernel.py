"""The compiled emulator against the effects written out per tick in numpy, from the same draws.

The reference below is the specification of :mod:`mocap.emulator` (the module docstring) in
plain numpy, one tick at a time, reading the same random numbers (same generator, same
block layout); the compiled kernel, the frame store and the collection queue must give the
same frames, in the same order, with the same counters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mocap import FrameBatch, MocapEmulator, mocap_rng
from mocap.emulator import BLOCK_TICKS, NORMALS_PER_TICK, UNIFORMS_PER_TICK
from mocap.frames import NS_PER_S, quaternion_from_rotvec, quaternion_multiply
from scenarios.sensing import Mocap
from scenarios.vehicle import Box

VOLUME = Box(min_m=(-2.0, -1.5, 0.0), max_m=(2.0, 1.5, 2.0))


@dataclass
class RefFrame:
    body: int
    capture_time_s: float
    arrival_time_s: float
    position_m: np.ndarray
    quaternion_xyzw: np.ndarray


class Reference:
    """The emulator's effects per tick in numpy (the module docstring's order)."""

    def __init__(self, cfg: Mocap, n: int, volume: Box, seed: int) -> None:
        self.cfg, self.n = cfg, n
        self.lo, self.hi = np.array(volume.min_m), np.array(volume.max_m)
        self.rng = mocap_rng(seed)
        self.occluded = self.rng.random(n) < cfg.occlusion_rate
        self.k = BLOCK_TICKS
        self.last = np.full(n, -np.inf)
        self.pending: list[RefFrame] = []
        self.counts = {
            k: np.zeros(n, np.int64)
            for k in (
                *("captured", "delivered", "lost", "occluded"),
                *("outside_volume", "outliers", "swaps"),
            )
        }

    def _draws(self) -> tuple[np.ndarray, np.ndarray]:
        if self.k == BLOCK_TICKS:
            shape = (BLOCK_TICKS, self.n)
            self.normal = self.rng.standard_normal((*shape, NORMALS_PER_TICK))
            self.uniform = self.rng.random((*shape, UNIFORMS_PER_TICK))
            self.k = 0
        self.k += 1
        return self.normal[self.k - 1], self.uniform[self.k - 1]

    def capture(self, t: float, pos: np.ndarray, quat: np.ndarray) -> list[RefFrame]:
        cfg, n, c = self.cfg, self.n, self.counts
        c["captured"] += 1
        if not cfg.enabled:
            out = [RefFrame(i, t, t, pos[i].copy(), quat[i].copy()) for i in range(n)]
            c["delivered"] += 1
            self.pending += out
            return out
        normal, uniform = self._draws()
        p, q = pos.copy(), quat.copy()
        swap = uniform[:, 0] < cfg.swap_prob
        c["swaps"] += swap
        for i in np.flatnonzero(swap):
            if n > 1:
                other = (i + 1 + int(uniform[i, 1] * (n - 1))) % n
                p[i], q[i] = pos[other], quat[other]
            else:
                q[i] = quaternion_multiply(np.array([[0.0, 0.0, 1.0, 0.0]]), quat[i : i + 1])[0]
        jump = uniform[:, 2] < cfg.outlier_prob
        c["outliers"] += jump
        d = normal[:, 6:9]
        p += np.where(jump[:, None], cfg.outlier_jump_m * d / np.linalg.norm(d, axis=1)[:, None], 0)
        p += cfg.position_noise_m * normal[:, 0:3]
        if cfg.orientation_noise_rad > 0:
            q = quaternion_multiply(
                quaternion_from_rotvec(cfg.orientation_noise_rad * normal[:, 3:6]), q
            )
            q /= np.linalg.norm(q, axis=1)[:, None]
        inside = np.all((p >= self.lo) & (p <= self.hi), axis=1)
        c["outside_volume"] += ~inside
        if cfg.occlusion_rate > 0:
            p_leave = 1 / cfg.burst_mean_frames
            p_enter = cfg.occlusion_rate * p_leave / (1 - cfg.occlusion_rate)
            u = uniform[:, 3]
            self.occluded = np.where(self.occluded, u >= p_leave, u < p_enter)
        lost = inside & ((uniform[:, 4] < cfg.loss_rate) | self.occluded)
        c["lost"] += lost
        c["occluded"] += inside & self.occluded
        keep = inside & ~lost
        c["delivered"] += keep
        delay = np.maximum(cfg.latency_s + cfg.jitter_s * normal[:, 9], 0.0)
        arrival = np.maximum(np.rint((t + delay) * NS_PER_S) / NS_PER_S, self.last)
        self.last = np.where(keep, arrival, self.last)
        idx = np.flatnonzero(keep)
        idx = idx[np.argsort(arrival[idx], kind="stable")]
        out = [RefFrame(int(i), t, float(arrival[i]), p[i], q[i]) for i in idx]
        self.pending += out
        return out

    def arrived(self, t_now: float) -> list[RefFrame]:
        due = sorted(
            (f for f in self.pending if f.arrival_time_s <= t_now), key=lambda f: f.arrival_time_s
        )
        self.pending = [f for f in self.pending if f.arrival_time_s > t_now]
        return due


def assert_same(batch: FrameBatch, ref: list[RefFrame]) -> None:
    assert batch.body_index.tolist() == [f.body for f in ref]
    assert batch.capture_time_s.tolist() == [f.capture_time_s for f in ref]
    assert batch.arrival_time_s.tolist() == [f.arrival_time_s for f in ref]
    if ref:
        # The same formulas; sqrt, sin and cos may differ in the last bit between numpy and
        # the compiled code, and the jump is scaled in another order.
        np.testing.assert_allclose(
            batch.position_m, [f.position_m for f in ref], rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(
            batch.quaternion_xyzw, [f.quaternion_xyzw for f in ref], rtol=0, atol=1e-12
        )


def moving_poses(n: int, ticks: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, n, 3) positions wandering in and out of VOLUME, (ticks, n, 4) unit quaternions."""
    g = np.random.default_rng(seed)
    pos = np.cumsum(g.normal(0.0, 0.05, (ticks, n, 3)), axis=0) + np.array([0.0, 0.0, 1.0])
    quat = g.normal(size=(ticks, n, 4))
    return pos, quat / np.linalg.norm(quat, axis=-1, keepdims=True)


ALL_ON = {
    "rate_hz": 120,
    "position_noise_m": 0.01,
    "orientation_noise_rad": 0.2,  # large: the rotation vector takes the sine branch too
    "latency_s": 0.02,
    "jitter_s": 0.01,  # larger than the tick: frames overtake other bodies' earlier frames
    "loss_rate": 0.1,
    "occlusion_rate": 0.1,
    "burst_mean_frames": 4.0,
    "outlier_prob": 0.05,
    "outlier_jump_m": 0.3,
    "swap_prob": 0.05,
}


@pytest.mark.parametrize(
    ("n", "settings"),
    [
        (3, ALL_ON),
        (1, ALL_ON),
        (2, {"orientation_noise_rad": 0.002, "jitter_s": 0.0}),
        (2, {"enabled": False, "loss_rate": 0.5}),
    ],
    ids=["three-bodies-all-effects", "one-body-all-effects", "defaults-no-jitter", "disabled"],
)
def test_kernel_matches_the_per_tick_numpy_reference(n: int, settings: dict[str, object]) -> None:
    cfg = Mocap(**settings)
    emu = MocapEmulator(cfg, [f"b{i}" for i in range(n)], VOLUME, mocap_rng(11))
    ref = Reference(cfg, n, VOLUME, 11)
    ticks = 3 * BLOCK_TICKS + 17  # over several blocks of draws and stores
    pos, quat = moving_poses(n, ticks, 3)
    collect_every = np.random.default_rng(5).integers(1, 6, ticks)
    times = emu.capture_times(ticks / cfg.rate_hz)
    for k, t in enumerate(times):
        assert_same(emu.capture(t, pos[k], quat[k]), ref.capture(t, pos[k], quat[k]))
        if k % collect_every[k] == 0:
            t_now = t + 0.004  # between ticks, as a control loop at another rate collects
            assert_same(emu.arrived(t_now), ref.arrived(t_now))
        assert emu.pending == len(ref.pending)
    assert_same(emu.arrived(np.inf), ref.arrived(np.inf))
    assert emu.pending == 0
    got = emu.counts()
    for key, value in ref.counts.items():
        np.testing.assert_array_equal(getattr(got, key), value, err_msg=key)
    if cfg.enabled and n == 3:  # the case exercised the effects it is meant to
        assert got.lost.sum() and got.occluded.sum() and got.outside_volume.sum()
        assert got.outliers.sum() and got.swaps.sum()


def test_batches_handed_out_stay_as_they_were() -> None:
    """Frames are views of a store whose rows are never written again, even as it grows."""
    emu = MocapEmulator(Mocap(**ALL_ON), ["a", "b"], VOLUME, mocap_rng(2))
    ticks = 6 * BLOCK_TICKS
    pos, quat = moving_poses(2, ticks, 4)
    kept: list[tuple[FrameBatch, FrameBatch]] = []
    for k, t in enumerate(emu.capture_times(ticks / 120)):
        batch = emu.capture(t, pos[k], quat[k])
        if k < 2 * BLOCK_TICKS and k % 50 == 0:  # rarely collected: the queue grows for a while
            kept.append(
                (
                    batch,
                    FrameBatch.concatenate(batch.bodies, [batch, FrameBatch.empty(batch.bodies)]),
                )
            )
            arrived = emu.arrived(t)
            kept.append((arrived, arrived.select(np.arange(len(arrived)))))
        elif k >= 2 * BLOCK_TICKS:
            emu.arrived(t)
    for view, copy in kept:
        for field in (
            "body_index",
            "capture_time_s",
            "arrival_time_s",
            "position_m",
            "quaternion_xyzw",
        ):
            np.testing.assert_array_equal(getattr(view, field), getattr(copy, field))


def test_a_queue_never_collected_keeps_every_frame_in_arrival_order() -> None:
    emu = MocapEmulator(Mocap(**ALL_ON), ["a", "b"], VOLUME, mocap_rng(8))
    ticks = 5 * BLOCK_TICKS
    pos, quat = moving_poses(2, ticks, 6)
    captured = FrameBatch.concatenate(
        emu.bodies,
        [emu.capture(t, pos[k], quat[k]) for k, t in enumerate(emu.capture_times(ticks / 120))],
    )
    assert emu.pending == len(captured) == emu.counts().delivered.sum()
    every = emu.arrived(np.inf)
    assert emu.pending == 0 and len(emu.arrived(np.inf)) == 0
    order = np.argsort(captured.arrival_time_s, kind="stable")
    np.testing.assert_array_equal(every.arrival_time_s, captured.arrival_time_s[order])
    np.testing.assert_array_equal(every.body_index, captured.body_index[order])
    np.testing.assert_array_equal(every.position_m, captured.position_m[order])
