"""``testbed bench mocap``: cost of the mocap emulator and the Kalman filter bank per frame.

Measured side by side in one run on the same frames: the emulator (capture + collect), the
filterpy bank (one KalmanFilter per body), the compiled bank (``[filter] backend =
"compiled"``, ``us_per_frame_filter_compiled``), their estimates at the control rate, and
the numpy batch step (:func:`mocap.filters.batch_step`, all bodies at once) as the vectorised
reference for filterpy's per-call overhead.

The emulator at the trial's pattern (``ms_per_sim_s_emulator_<scenario>``): capture at the
mocap rate (120 Hz), collect at the control rate (48 Hz), on the physics clock (240 Hz), two
bodies, for ``lab_2drone`` and ``lab_2drone_faults``, against ``..._reference``: the previous
per-tick numpy implementation (:class:`_ReferenceEmulator`, kept here only to be measured),
the two taking turns in the same run. Target (issue 7's budget): under
``EMULATOR_TARGET_MS_PER_SIM_S`` per simulated second. ``core_share_2_bodies_240hz`` is the share of one core the
emulator, the filterpy bank and the estimates take for 2 bodies streamed at 240 Hz
(target: under 5 %, issue 4). Each figure is the best of several repetitions of this
process's CPU time, since the machine is shared; the wall-clock share is reported next to it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from mocap import (
    FilterBank,
    FrameBatch,
    MocapEmulator,
    mocap_rng,
    quaternion_from_yaw,
    yaw_from_quaternion,
)
from mocap.filters import BodyFilter, Kinematics, NoiseModel, batch_step
from mocap.frames import NS_PER_S, quaternion_from_rotvec, quaternion_multiply
from scenarios import Scenario, load_scenario, with_overrides
from scenarios.sensing import Mocap
from scenarios.vehicle import Box

NAME = "mocap"
HELP = (
    "mocap emulator (also at the trial's pattern, against the per-tick reference) and Kalman "
    "filter cost per frame per body; core share for 2 bodies at 240 Hz"
)

RATE_HZ = 240
TARGET_CORE_SHARE = 0.05
TRIAL_SCENARIOS = ("lab_2drone", "lab_2drone_faults")
EMULATOR_TARGET_MS_PER_SIM_S = 2.0


def _best(fn: Callable[[], int], repeats: int, wall: list[float]) -> tuple[float, int]:
    """(best CPU time of this process in seconds, the count ``fn`` returns) over ``repeats``.

    CPU time rather than wall time: on a shared machine the wall clock also counts the time
    other processes hold the core. The best wall time is appended to ``wall``.
    """
    best = np.inf
    best_wall = np.inf
    count = 0
    for _ in range(repeats):
        w0 = time.perf_counter()
        t0 = time.process_time()
        count = fn()
        best = min(best, time.process_time() - t0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    wall.append(best_wall)
    return best, count


def _scenario(bodies: int) -> Scenario:
    base = load_scenario("lab_2drone")
    s = with_overrides(base, {"mocap.rate_hz": RATE_HZ})
    if bodies == len(s.uavs):
        return s
    uavs = [{"name": f"uav{i}", "rank": i + 1} for i in range(bodies)]
    return with_overrides(s, {"uavs": uavs})


def _poses(bodies: int, ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capture times (ticks,), positions (ticks, n, 3) on circles, quaternions (ticks, n, 4)."""
    t = np.arange(ticks) / RATE_HZ
    phase = np.linspace(0, 2 * np.pi, bodies, endpoint=False)
    ang = t[:, None] + phase[None, :]
    pos = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), 1.0 + 0.0 * ang], axis=-1)
    quat = quaternion_from_yaw(ang.ravel()).reshape(ticks, bodies, 4)
    return t, pos, quat


def measure_trial_pattern(s: Scenario, seconds: float, repeats: int) -> tuple[float, float, float]:
    """The emulator's cost at the trial's pattern, new and reference, taking turns.

    Returns (new, reference) in CPU milliseconds per simulated second (best of ``repeats``)
    and the captures per simulated second (the capture ticks; each also pays its share of
    the collections). The true poses are circles inside the capture volume.
    """
    physics = s.physics.rate_hz
    d_mocap, d_control = physics // s.mocap.rate_hz, physics // s.controller.rate_hz
    ticks = int(seconds * physics)
    n = len(s.uavs)
    t = np.arange(ticks) / physics
    ang = t[:, None] + np.linspace(0, 2 * np.pi, n, endpoint=False)[None, :]
    pos = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), 1.0 + 0.0 * ang], axis=-1)
    quat = quaternion_from_yaw(ang.ravel()).reshape(ticks, n, 4)
    # The loop's events in the trial's order on a tick: capture, then collect.
    events = [
        (float(t[k]), k % d_mocap == 0, k % d_control == 0, pos[k], quat[k])
        for k in range(ticks)
        if k % d_mocap == 0 or k % d_control == 0
    ]

    def loop(emu: MocapEmulator | _ReferenceEmulator) -> int:
        for tk, capture, collect, p, q in events:
            if capture:
                emu.capture(tk, p, q)
            if collect:
                emu.arrived(tk)
        return ticks

    def new() -> int:
        return loop(MocapEmulator.from_scenario(s))

    def reference() -> int:
        bodies = [u.name for u in s.uavs]
        return loop(_ReferenceEmulator(s.mocap, bodies, s.world.capture_volume, mocap_rng(s.seed)))

    new()  # loads (or compiles) the kernels
    best_new = best_ref = np.inf
    for _ in range(repeats):
        best_new = min(best_new, _best(new, 1, [])[0])
        best_ref = min(best_ref, _best(reference, 1, [])[0])
    return best_new / seconds * 1e3, best_ref / seconds * 1e3, float(s.mocap.rate_hz)


def measure(bodies: int, seconds: float, repeats: int) -> dict[str, float]:
    """The per-frame figures for ``bodies`` bodies over ``seconds`` of a 240 Hz stream."""
    s = _scenario(bodies)
    ticks = int(seconds * RATE_HZ)
    times, pos, quat = _poses(bodies, ticks)
    batches: list[FrameBatch] = []
    wall: list[float] = []

    def emulate() -> int:
        batches.clear()
        emu = MocapEmulator.from_scenario(s)
        for k in range(ticks):
            emu.capture(times[k], pos[k], quat[k])
            batches.append(emu.arrived(times[k]))
        return ticks * bodies

    emulate()  # loads (or compiles) the emulator's kernels: not part of the cost per frame
    t_emu, n_emu = _best(emulate, repeats, wall)
    frames = sum(len(b) for b in batches)

    def filterpy_bank() -> int:
        bank = FilterBank.from_scenario(s)
        for b in batches:
            bank.update(b)
        return frames

    t_filt, _ = _best(filterpy_bank, repeats, wall)

    compiled = with_overrides(s, {"filter.backend": "compiled"})

    def compiled_bank() -> int:
        bank = FilterBank.from_scenario(compiled)
        for b in batches:
            bank.update(b)
        return frames

    compiled_bank()  # loads (or compiles) the kernels: not part of the cost per frame
    t_comp, _ = _best(compiled_bank, repeats, [])

    bank = FilterBank.from_scenario(s)
    for b in batches:
        bank.update(b)
    control_ticks = times[:: RATE_HZ // s.controller.rate_hz]

    def estimates() -> int:
        for t in control_ticks:
            bank.estimate(float(t))
        return len(control_ticks)

    t_est, n_est = _best(estimates, repeats, wall)

    bank_c = FilterBank.from_scenario(compiled)
    for b in batches:
        bank_c.update(b)

    def estimates_compiled() -> int:
        for t in control_ticks:
            bank_c.estimate(float(t))
        return len(control_ticks)

    bank_c.estimate(0.0)  # loads (or compiles) the estimate kernel
    t_est_c, _ = _best(estimates_compiled, repeats, [])

    # The numpy reference: every tick's frames as one batch step over the bodies.
    model = NoiseModel.from_sections(s.filter, s.mocap)
    kin = Kinematics(model.order, model.q)
    R = np.diag(model.r)
    yaw = yaw_from_quaternion(quat.reshape(-1, 4)).reshape(ticks, bodies, 1)
    z = np.concatenate([pos, yaw], axis=-1)

    def numpy_bank() -> int:
        x = np.zeros((bodies, model.dim_x))
        x[:, :4] = z[0]
        P = np.broadcast_to(np.diag(model.p0), (bodies, model.dim_x, model.dim_x)).copy()
        dt = np.full(bodies, 1.0 / RATE_HZ)
        for k in range(1, ticks):
            x, P, _, _ = batch_step(kin, x, P, dt, z[k], R, model.gate_chi2)
        return (ticks - 1) * bodies

    t_np, n_np = _best(numpy_bank, repeats, wall)

    # filterpy's own predict + update, without the bank around it.
    one = BodyFilter(model, kin)
    one.initialise(0.0, z[0, 0])
    kf = one.kf
    F, Q = kin.matrices(1.0 / RATE_HZ)
    zc = z[-1, 0].reshape(4, 1)

    def raw_filterpy() -> int:
        for _ in range(ticks):
            kf.predict(F=F, Q=Q)
            kf.update(zc)
        return ticks

    t_raw, n_raw = _best(raw_filterpy, repeats, wall)

    us = 1e6
    per_s_emu = t_emu / ticks * RATE_HZ
    per_s_filt = t_filt / max(frames, 1) * (frames / ticks) * RATE_HZ
    per_s_est = t_est / n_est * s.controller.rate_hz
    wall_share = (
        wall[0] / ticks * RATE_HZ
        + wall[1] / ticks * RATE_HZ
        + wall[2] / n_est * s.controller.rate_hz
    )
    return {
        "core_share_wall": wall_share,
        "us_per_frame_emulator": t_emu / n_emu * us,
        "us_per_frame_filter": t_filt / max(frames, 1) * us,
        "us_per_frame_filter_compiled": t_comp / max(frames, 1) * us,
        "us_per_estimate_all_bodies": t_est / n_est * us,
        "us_per_estimate_all_bodies_compiled": t_est_c / n_est * us,
        "us_per_frame_filter_numpy": t_np / n_np * us,
        "us_per_call_filterpy_predict_update": t_raw / n_raw * us,
        "core_share": per_s_emu + per_s_filt + per_s_est,
        "core_share_numpy_filter": per_s_emu + t_np / n_np * bodies * RATE_HZ + per_s_est,
        "frames": float(frames),
    }


def run(args: argparse.Namespace) -> dict[str, float | int | bool]:
    quick = bool(getattr(args, "quick", False))
    seconds = 1.0 if quick else 10.0
    repeats = 1 if quick else 3
    two = measure(2, seconds, repeats)
    eight = measure(8, seconds / 2, repeats)
    trial: dict[str, float | int | bool] = {}
    for name in TRIAL_SCENARIOS:
        new, ref, captures = measure_trial_pattern(load_scenario(name), 4 * seconds, repeats + 2)
        trial[f"ms_per_sim_s_emulator_{name}"] = new
        trial[f"ms_per_sim_s_emulator_{name}_reference"] = ref
        trial[f"emulator_speedup_{name}"] = ref / new
        trial[f"us_per_capture_emulator_{name}"] = new * 1e3 / captures
    worst = max(float(trial[f"ms_per_sim_s_emulator_{n}"]) for n in TRIAL_SCENARIOS)
    trial["emulator_target_ms_per_sim_s"] = EMULATOR_TARGET_MS_PER_SIM_S
    trial["emulator_meets_target"] = bool(worst < EMULATOR_TARGET_MS_PER_SIM_S)
    return {
        **trial,
        "us_per_frame_emulator": two["us_per_frame_emulator"],
        "us_per_frame_filter": two["us_per_frame_filter"],
        "us_per_frame_filter_compiled": two["us_per_frame_filter_compiled"],
        "core_share_2_bodies_240hz": two["core_share"],
        "core_share_2_bodies_240hz_wall_clock": two["core_share_wall"],
        "core_share_target": TARGET_CORE_SHARE,
        "meets_target": bool(two["core_share"] < TARGET_CORE_SHARE),
        "us_per_estimate_2_bodies": two["us_per_estimate_all_bodies"],
        "us_per_estimate_2_bodies_compiled": two["us_per_estimate_all_bodies_compiled"],
        "us_per_frame_filter_numpy": two["us_per_frame_filter_numpy"],
        "us_per_call_filterpy_predict_update": two["us_per_call_filterpy_predict_update"],
        "core_share_2_bodies_240hz_numpy_filter": two["core_share_numpy_filter"],
        "us_per_frame_emulator_8_bodies": eight["us_per_frame_emulator"],
        "us_per_frame_filter_8_bodies": eight["us_per_frame_filter"],
        "us_per_frame_filter_compiled_8_bodies": eight["us_per_frame_filter_compiled"],
        "us_per_frame_filter_numpy_8_bodies": eight["us_per_frame_filter_numpy"],
        "frames_measured": int(two["frames"] + eight["frames"]),
    }


class _ReferenceEmulator:
    """The emulator before it was compiled (per-tick numpy), kept only as the benchmark's reference.

    Same effects and interface (:meth:`capture`, :meth:`arrived`) as
    :class:`mocap.MocapEmulator`, drawing its random numbers tick by tick; not used elsewhere.
    """

    def __init__(
        self, config: Mocap, bodies: list[str], capture_volume: Box, rng: np.random.Generator
    ) -> None:
        self.config = config
        self.bodies = tuple(bodies)
        self._lo = np.asarray(capture_volume.min_m, dtype=np.float64)
        self._hi = np.asarray(capture_volume.max_m, dtype=np.float64)
        self._rng = rng
        n = len(self.bodies)
        self._index = np.arange(n, dtype=np.int64)
        self._last_capture = -np.inf
        self._last_arrival = np.full(n, -np.inf)
        self._pending: list[FrameBatch] = []
        rate = config.occlusion_rate
        self._p_leave = 1.0 / config.burst_mean_frames
        self._p_enter = rate * self._p_leave / (1.0 - rate)
        self._any_loss = config.loss_rate > 0.0 or rate > 0.0
        self._any_outlier = config.outlier_prob > 0.0 or config.swap_prob > 0.0
        self._occluded = rng.random(n) < rate
        self._counts = {
            k: np.zeros(n, np.int64)
            for k in (
                *("captured", "delivered", "lost", "occluded"),
                *("outside_volume", "outliers", "swaps"),
            )
        }

    def capture(
        self, t_capture_s: float, positions_m: np.ndarray, quaternions_xyzw: np.ndarray
    ) -> FrameBatch:
        n = len(self.bodies)
        pos = np.asarray(positions_m, dtype=np.float64)
        quat = np.asarray(quaternions_xyzw, dtype=np.float64)
        if pos.shape != (n, 3) or quat.shape != (n, 4):
            raise ValueError(f"expected ({n}, 3) and ({n}, 4), got {pos.shape}, {quat.shape}")
        t = round(float(t_capture_s) * NS_PER_S) / NS_PER_S
        if t <= self._last_capture:
            raise ValueError(f"capture time {t} s does not follow {self._last_capture} s")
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
        normal = rng.standard_normal((n, 10))
        uniform = rng.random((n, 6))
        if self._any_outlier:
            pos, quat = self._outliers(pos, quat, normal[:, 6:9], uniform[:, 0:3])
        pos = pos + cfg.position_noise_m * normal[:, 0:3]
        if cfg.orientation_noise_rad > 0.0:
            dq = quaternion_from_rotvec(cfg.orientation_noise_rad * normal[:, 3:6])
            quat = quaternion_multiply(dq, quat)
            quat /= np.sqrt(np.add.reduce(quat * quat, axis=1))[:, None]
        counts = self._counts
        keep = np.logical_and.reduce((pos >= self._lo) & (pos <= self._hi), axis=1)
        if not np.logical_and.reduce(keep, axis=None):
            counts["outside_volume"] += ~keep
        if self._any_loss:
            if cfg.occlusion_rate > 0.0:
                u = uniform[:, 3]
                leave = self._occluded & (u < self._p_leave)
                enter = ~self._occluded & (u < self._p_enter)
                self._occluded = (self._occluded & ~leave) | enter
            lost = keep & ((uniform[:, 4] < cfg.loss_rate) | self._occluded)
            counts["occluded"] += keep & self._occluded
            counts["lost"] += lost
            keep = keep & ~lost
        counts["delivered"] += keep
        all_kept = bool(np.logical_and.reduce(keep, axis=None))
        if cfg.jitter_s > 0.0:
            delay = np.maximum(cfg.latency_s + cfg.jitter_s * normal[:, 9], 0.0)
            arrival = np.rint((t + delay) * NS_PER_S) / NS_PER_S
        else:
            arrival = np.full(n, round((t + cfg.latency_s) * NS_PER_S) / NS_PER_S)
        arrival = np.maximum(arrival, self._last_arrival)
        if all_kept and (n == 1 or np.logical_and.reduce(arrival[:-1] <= arrival[1:], axis=None)):
            self._last_arrival = arrival.copy()
            if cfg.orientation_noise_rad <= 0.0:
                quat = quat.copy()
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
        taken: list[FrameBatch] = []
        kept: list[FrameBatch] = []
        for batch in self._pending:
            arrival = batch.arrival_time_s
            if arrival[-1] <= t_now_s:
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
        return out.select(np.argsort(out.arrival_time_s, kind="stable"))

    def _outliers(
        self, pos: np.ndarray, quat: np.ndarray, normal3: np.ndarray, uniform3: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        n = len(self.bodies)
        swap = uniform3[:, 0] < cfg.swap_prob
        if swap.any():
            pos, quat = pos.copy(), quat.copy()
            if n > 1:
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
