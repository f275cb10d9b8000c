"""When the ROS plant's control tick runs against a served lab's mocap stream: as soon as the
frames it needs arrived, locked to their phase, at the controller's rate on average (the
decision functions of :meth:`testbed.ros.plant.RosPlant.advance`, on a simulated stream)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.ros.plant import TICK_WINDOW, frames_ready, next_due

PERIOD = 0.02  # 50 Hz control
MOCAP = 0.01  # 100 Hz mocap
STEP = 1e-4  # the simulated clock's resolution, s


def run_ticks(arrivals: list[np.ndarray], ticks: int, start_s: float = 0.0) -> list[float]:
    """Tick times of the plant's loop over per-body arrival times (sorted arrays, s)."""
    n = len(arrivals)
    last = np.full(n, -math.inf)
    nxt, t, out = start_s, start_s, []
    cursor = [0] * n
    for _ in range(ticks):
        due = max(nxt + PERIOD, t)
        woken = False
        while True:
            for i in range(n):  # frames that arrived by t
                while cursor[i] < len(arrivals[i]) and arrivals[i][cursor[i]] <= t:
                    last[i] = arrivals[i][cursor[i]]
                    cursor[i] += 1
            if t >= due + TICK_WINDOW * PERIOD:
                break
            if frames_ready(t, last, due, PERIOD):
                woken = True
                break
            t += STEP
        out.append(t)
        nxt = next_due(due, t, woken, PERIOD)
    return out


@pytest.mark.parametrize("phase_s", [0.0013, 0.0042, 0.0071, 0.0096])
def test_ticks_lock_onto_the_frames_and_keep_the_rate(phase_s: float) -> None:
    k = np.arange(2000)
    a = k * MOCAP + phase_s
    # The second body's frames come 1 ms later (another latency draw): the tick waits for it.
    ticks = run_ticks([a, a + 0.001], 400)
    settled = np.asarray(ticks[50:])
    # Each tick runs right after a frame pair: within two clock steps of the second frame.
    wait = np.array([t - (a + 0.001)[np.searchsorted(a + 0.001, t + 1e-12) - 1] for t in settled])
    assert wait.max() <= 2 * STEP + 1e-12
    # One tick per period on average: every other frame pair.
    assert np.diff(settled).mean() == pytest.approx(PERIOD, abs=1e-4)


def test_without_frames_the_ticks_keep_the_grid() -> None:
    ticks = np.asarray(run_ticks([np.array([]), np.array([])], 100))
    assert np.diff(ticks) == pytest.approx(np.full(99, PERIOD), abs=2 * STEP)


def test_a_silent_body_is_not_waited_for() -> None:
    k = np.arange(2000)
    a = k * MOCAP + 0.003
    silent = np.array([0.0])  # heard once at the start, then silent
    ticks = np.asarray(run_ticks([a, silent], 200))
    settled = ticks[20:]
    wait = np.array([t - a[np.searchsorted(a, t + 1e-12) - 1] for t in settled])
    assert wait.max() <= 2 * STEP + 1e-12
    assert np.diff(settled).mean() == pytest.approx(PERIOD, abs=1e-4)
