"""``testbed bench mocap``: cost of the mocap emulator and the Kalman filter bank per frame.

Measured side by side in one run on the same frames: the emulator (capture + collect), the
filterpy bank (one KalmanFilter per body), its estimate at the control rate, and the numpy
batch step (:func:`mocap.filters.batch_step`, all bodies at once) as the vectorised reference
for filterpy's per-call overhead. ``core_share_2_bodies_240hz`` is the share of one core the
emulator, the filterpy bank and the estimates take for 2 bodies streamed at 240 Hz
(target: under 5 %, issue 4). Each figure is the best of several repetitions of this
process's CPU time, since the machine is shared; the wall-clock share is reported next to it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from mocap import FilterBank, FrameBatch, MocapEmulator, quaternion_from_yaw, yaw_from_quaternion
from mocap.filters import BodyFilter, Kinematics, NoiseModel, batch_step
from scenarios import Scenario, load_scenario, with_overrides

NAME = "mocap"
HELP = "mocap emulator and Kalman filter cost per frame per body; core share for 2 bodies at 240 Hz"

RATE_HZ = 240
TARGET_CORE_SHARE = 0.05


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

    t_emu, n_emu = _best(emulate, repeats, wall)
    frames = sum(len(b) for b in batches)

    def filterpy_bank() -> int:
        bank = FilterBank.from_scenario(s)
        for b in batches:
            bank.update(b)
        return frames

    t_filt, _ = _best(filterpy_bank, repeats, wall)

    bank = FilterBank.from_scenario(s)
    for b in batches:
        bank.update(b)
    control_ticks = times[:: RATE_HZ // s.controller.rate_hz]

    def estimates() -> int:
        for t in control_ticks:
            bank.estimate(float(t))
        return len(control_ticks)

    t_est, n_est = _best(estimates, repeats, wall)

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
        "us_per_estimate_all_bodies": t_est / n_est * us,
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
    return {
        "us_per_frame_emulator": two["us_per_frame_emulator"],
        "us_per_frame_filter": two["us_per_frame_filter"],
        "core_share_2_bodies_240hz": two["core_share"],
        "core_share_2_bodies_240hz_wall_clock": two["core_share_wall"],
        "core_share_target": TARGET_CORE_SHARE,
        "meets_target": bool(two["core_share"] < TARGET_CORE_SHARE),
        "us_per_estimate_2_bodies": two["us_per_estimate_all_bodies"],
        "us_per_frame_filter_numpy": two["us_per_frame_filter_numpy"],
        "us_per_call_filterpy_predict_update": two["us_per_call_filterpy_predict_update"],
        "core_share_2_bodies_240hz_numpy_filter": two["core_share_numpy_filter"],
        "us_per_frame_emulator_8_bodies": eight["us_per_frame_emulator"],
        "us_per_frame_filter_8_bodies": eight["us_per_frame_filter"],
        "us_per_frame_filter_numpy_8_bodies": eight["us_per_frame_filter_numpy"],
        "frames_measured": int(two["frames"] + eight["frames"]),
    }
