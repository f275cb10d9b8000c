"""``testbed bench mocap``: cost of the mocap emulator and the Kalman filter bank per frame.

Measured side by side in one run on the same frames: the emulator (capture + collect), the
filterpy bank (one KalmanFilter per body, ``us_per_frame_filter``), the compiled bank
(``[filter] backend = "compiled"``, ``us_per_frame_filter_compiled``), their estimates at the
control rate, filterpy's bare predict + update (``us_per_call_filterpy_predict_update``: the
bank's bookkeeping is the rest), and :func:`mocap.filters.batch_step`, the same filter step
written out in numpy over all bodies at once (``us_per_frame_batch_step_numpy``: what
vectorising in numpy alone would give; no backend runs it).

The emulator at the trial's pattern (``ms_per_sim_s_emulator_<scenario>``): capture at the
mocap rate, collect at the control rate, on the physics clock (the scenario's rates), two
bodies, for ``lab_2drone`` and ``lab_2drone_faults``. Target: under
``EMULATOR_TARGET_MS_PER_SIM_S`` per simulated second. ``core_share_2_bodies_240hz`` is the
share of one core the emulator, the filterpy bank and the estimates take for 2 bodies
streamed at 240 Hz (target: under 5 %). Each figure is the best of several repetitions of
this process's CPU time, since the machine is shared; the wall-clock share is reported next
to it.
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
    quaternion_from_yaw,
    yaw_from_quaternion,
)
from mocap.filters import BodyFilter, Kinematics, NoiseModel, batch_step
from scenarios import Scenario, load_scenario, with_overrides

NAME = "mocap"
HELP = (
    "mocap emulator (also at the trial's pattern) and Kalman filter cost per frame per body; "
    "core share for 2 bodies at 240 Hz"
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
    # The physics clock only has to be a multiple of every rate (the stream is timed here,
    # not the physics): 1200 Hz takes the 240 Hz stream beside the lab's 200/100/50 Hz loops.
    s = with_overrides(base, {"physics.rate_hz": 1200, "mocap.rate_hz": RATE_HZ})
    if bodies == len(s.uavs):
        return s
    uavs = [{"name": f"uav{i}", "rank": i + 1} for i in range(bodies)]
    # No learner runs here; the baseline keeps the scenario's memory check small.
    return with_overrides(s, {"uavs": uavs, "learner.approx": "baseline"})


def _poses(bodies: int, ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capture times (ticks,), positions (ticks, n, 3) on circles, quaternions (ticks, n, 4)."""
    t = np.arange(ticks) / RATE_HZ
    phase = np.linspace(0, 2 * np.pi, bodies, endpoint=False)
    ang = t[:, None] + phase[None, :]
    pos = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), 1.0 + 0.0 * ang], axis=-1)
    quat = quaternion_from_yaw(ang.ravel()).reshape(ticks, bodies, 4)
    return t, pos, quat


def measure_trial_pattern(s: Scenario, seconds: float, repeats: int) -> tuple[float, float]:
    """The emulator's cost at the trial's pattern.

    Args:
        s: the scenario (physics, mocap and control rates; the mocap effects).
        seconds: simulated time per repetition, seconds.
        repeats: repetitions; the best is kept.

    Returns:
        (CPU milliseconds per simulated second, captures per simulated second: the capture
        ticks, each also paying its share of the collections). The true poses are circles
        inside the capture volume.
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

    def loop() -> int:
        emu = MocapEmulator.from_scenario(s)
        for tk, capture, collect, p, q in events:
            if capture:
                emu.capture(tk, p, q)
            if collect:
                emu.arrived(tk)
        return ticks

    loop()  # loads (or compiles) the kernels
    best = _best(loop, repeats, [])[0]
    return best / seconds * 1e3, float(s.mocap.rate_hz)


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

    # The bank of each backend named explicitly (the scenario's own may be either).
    filterpy = with_overrides(s, {"filter.backend": "filterpy"})

    def filterpy_bank() -> int:
        bank = FilterBank.from_scenario(filterpy)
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

    bank = FilterBank.from_scenario(filterpy)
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

    # The same filter step in numpy: every tick's frames as one batch step over the bodies.
    model = NoiseModel.from_sections(s.filter, s.mocap)
    kin = Kinematics(model.order, model.q)
    R = np.diag(model.r)
    yaw = yaw_from_quaternion(quat.reshape(-1, 4)).reshape(ticks, bodies, 1)
    z = np.concatenate([pos, yaw], axis=-1)

    def numpy_batch_steps() -> int:
        x = np.zeros((bodies, model.dim_x))
        x[:, :4] = z[0]
        P = np.broadcast_to(np.diag(model.p0), (bodies, model.dim_x, model.dim_x)).copy()
        dt = np.full(bodies, 1.0 / RATE_HZ)
        for k in range(1, ticks):
            x, P, _, _ = batch_step(kin, x, P, dt, z[k], R, model.gate_chi2)
        return (ticks - 1) * bodies

    t_np, n_np = _best(numpy_batch_steps, repeats, [])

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
        "us_per_frame_batch_step_numpy": t_np / n_np * us,
        "us_per_call_filterpy_predict_update": t_raw / n_raw * us,
        "core_share": per_s_emu + per_s_filt + per_s_est,
        "frames": float(frames),
    }


def run(args: argparse.Namespace) -> dict[str, float | int | bool]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    quick = bool(getattr(args, "quick", False))
    seconds = 1.0 if quick else 10.0
    repeats = 1 if quick else 3
    two = measure(2, seconds, repeats)
    eight = measure(8, seconds / 2, repeats)
    trial: dict[str, float | int | bool] = {}
    for name in TRIAL_SCENARIOS:
        cost, captures = measure_trial_pattern(load_scenario(name), 4 * seconds, repeats + 2)
        trial[f"ms_per_sim_s_emulator_{name}"] = cost
        trial[f"us_per_capture_emulator_{name}"] = cost * 1e3 / captures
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
        "us_per_frame_batch_step_numpy": two["us_per_frame_batch_step_numpy"],
        "us_per_call_filterpy_predict_update": two["us_per_call_filterpy_predict_update"],
        "us_per_frame_emulator_8_bodies": eight["us_per_frame_emulator"],
        "us_per_frame_filter_8_bodies": eight["us_per_frame_filter"],
        "us_per_frame_filter_compiled_8_bodies": eight["us_per_frame_filter_compiled"],
        "us_per_frame_batch_step_numpy_8_bodies": eight["us_per_frame_batch_step_numpy"],
        "frames_measured": int(two["frames"] + eight["frames"]),
    }
