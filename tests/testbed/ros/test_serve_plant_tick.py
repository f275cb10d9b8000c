"""When the ROS plant's control tick runs against a mocap stream: on a grid of capture times,
as soon as every drone's frame of its capture has arrived, at the controller's rate, whatever
the frames' arrival jitter, losses, clock offset or a late trial (the decision functions of
:meth:`testbed.ros.plant.RosPlant.advance`, driven by simulated streams, event by event as
the plant's thread is woken: by a frame's arrival or by its timeout)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from testbed.ros.plant import (
    LAG_FRAMES,
    TICK_WINDOW,
    capture_s,
    tick_deadline_s,
    tick_grid,
    tick_ready,
    usual_lag_s,
)

PERIOD = 0.02  # 50 Hz control
MOCAP = 0.01  # 100 Hz mocap
COMPUTE = 0.001  # each tick's own work (filters, PD, publishing), s
# A served lab's frames arrive 6 to 13.5 ms after their capture (p1 to p99 of arrival minus
# capture stamp, 2,400 frames of `testbed serve lab_2drone` at real time): a delay and a
# jitter of up to 7 ms, the same for both bodies' frames of one capture or not.
DELAY = 0.006  # s
JITTER = 0.007  # s
START_S = 0.1  # when the plant starts, s


@dataclass
class Stream:
    """Per-body capture stamps and arrival times (s, sorted by arrival)."""

    captures: list[np.ndarray]
    arrivals: list[np.ndarray]


def stream(
    rate_hz: float = 1 / MOCAP,
    phase_s: float = 0.003,
    jitter_s: float = JITTER,
    bodies: int = 2,
    seconds: float = 12.0,
    lost: float = 0.0,
    clock_offset_s: float = 0.0,
    seed: int = 0,
) -> Stream:
    """Frames captured at ``rate_hz`` from ``phase_s``, arriving DELAY + U(0, jitter) later."""
    rng = np.random.default_rng(seed)
    caps, arrs = [], []
    for _ in range(bodies):
        c = np.arange(phase_s, seconds, 1.0 / rate_hz)
        a = c + DELAY + rng.uniform(0.0, jitter_s, len(c))
        keep = rng.random(len(c)) >= lost
        c, a = c[keep], a[keep]
        order = np.argsort(a, kind="stable")  # one TCP connection per topic: in order anyway
        caps.append(c[order] + clock_offset_s)
        arrs.append(a[order])
    return Stream(caps, arrs)


@dataclass
class Run:
    ticks: np.ndarray  # each tick's time (plant s)
    grid: np.ndarray  # each tick's grid point (capture s)
    arrivals: np.ndarray  # every frame's arrival (s), in the order the ticks took them
    waits: np.ndarray  # and its wait, arrival to the tick that takes it (s)

    def wait_after(self, t_s: float) -> float:
        """The longest wait of a frame that arrived after ``t_s`` (s)."""
        return float(self.waits[self.arrivals > t_s].max())


def run_ticks(s: Stream, ticks: int, stall_at: int = -1, stall_s: float = 0.0) -> Run:
    """The plant's loop over ``s``: tick times, grid points, and every frame's wait."""
    n = len(s.arrivals)
    last_cap, last_arr = np.full(n, -math.inf), np.full(n, -math.inf)
    lags = np.full(LAG_FRAMES, math.nan)
    frames = 0
    cursor = [0] * n
    pending: list[float] = []  # arrivals not yet taken by a tick

    def absorb(t: float) -> None:
        nonlocal frames
        for i in range(n):
            a, c = s.arrivals[i], s.captures[i]
            while cursor[i] < len(a) and a[cursor[i]] <= t:
                last_arr[i], last_cap[i] = a[cursor[i]], c[cursor[i]]
                lags[frames % LAG_FRAMES] = a[cursor[i]] - c[cursor[i]]
                frames += 1
                pending.append(float(a[cursor[i]]))
                cursor[i] += 1

    def next_arrival() -> float:
        return min(
            (float(s.arrivals[i][cursor[i]]) for i in range(n) if cursor[i] < len(s.arrivals[i])),
            default=math.inf,
        )

    # The plant starts once frames flow (connect waits for them), its grid on the newest.
    t = START_S
    absorb(t)
    pending.clear()
    grid = float(last_cap.max()) if np.isfinite(last_cap).any() else t
    out_t, out_g, taken, waits = [], [], [], []
    for k in range(ticks):
        if k:
            t += COMPUTE + (stall_s if k == stall_at else 0.0)
        absorb(t)
        lag = usual_lag_s(lags, frames)
        g = tick_grid(grid, t, lag, float(last_cap.max()), float(last_arr.max()), PERIOD)
        timeout = tick_deadline_s(g, lag, PERIOD)
        while True:
            absorb(t)
            if t >= timeout or tick_ready(t, g, last_cap, last_arr, PERIOD):
                break
            t = max(t, min(next_arrival(), timeout))
        taken.extend(pending)
        waits.extend(t - a for a in pending)
        pending.clear()
        out_t.append(t)
        out_g.append(g)
        grid = g
    return Run(np.asarray(out_t), np.asarray(out_g), np.asarray(taken), np.asarray(waits))


@pytest.mark.parametrize("phase_s", [0.0, 0.0013, 0.0042, 0.0071, 0.0096])
def test_ticks_run_on_every_other_capture_as_it_arrives(phase_s: float) -> None:
    s = stream(phase_s=phase_s)
    r = run_ticks(s, 500)
    settled = slice(10, None)
    # One grid point per period, each on a capture (every other one at 100 Hz mocap).
    assert np.diff(r.grid[settled]) == pytest.approx(np.full(489, PERIOD), abs=1e-9)
    on_capture = np.abs(
        (r.grid[settled] - phase_s) / MOCAP - np.round((r.grid[settled] - phase_s) / MOCAP)
    )
    assert on_capture.max() < 1e-6
    # Each tick runs at the arrival of the later of its capture's two frames.
    for t, g in zip(r.ticks[settled], r.grid[settled], strict=True):
        pair = [a[np.argmin(np.abs(c - g))] for c, a in zip(s.captures, s.arrivals, strict=True)]
        assert t == pytest.approx(max(pair), abs=1e-12)
    # No frame waits a control period: the odd captures wait for the next tick, about 10 ms.
    assert r.wait_after(0.3) <= MOCAP + JITTER + 1e-9
    assert np.diff(r.ticks[settled]).mean() == pytest.approx(PERIOD, abs=1e-4)


def test_at_120_hz_mocap_the_ticks_keep_the_controllers_rate() -> None:
    s = stream(rate_hz=120.0, phase_s=0.002)
    r = run_ticks(s, 600)
    assert np.diff(r.grid[10:]) == pytest.approx(np.full(589, PERIOD), abs=1e-9)
    assert np.diff(r.ticks[10:]).mean() == pytest.approx(PERIOD, abs=1e-4)
    # A frame waits at most for the capture after next, 25 ms of capture time apart at most.
    assert r.wait_after(0.3) <= 2 / 120.0 + JITTER + 1e-9


def test_without_frames_the_ticks_keep_the_grid() -> None:
    r = run_ticks(Stream([np.array([]), np.array([])], [np.array([]), np.array([])]), 100)
    assert np.diff(r.ticks) == pytest.approx(np.full(99, PERIOD), abs=1e-9)


def test_a_silent_body_is_not_waited_for() -> None:
    s = stream(bodies=1)
    silent_c, silent_a = np.array([0.0]), np.array([0.001])  # heard once at the start
    r = run_ticks(Stream([s.captures[0], silent_c], [s.arrivals[0], silent_a]), 300)
    settled = slice(10, None)
    for t, g in zip(r.ticks[settled], r.grid[settled], strict=True):
        i = int(np.argmin(np.abs(s.captures[0] - g)))
        assert t == pytest.approx(s.arrivals[0][i], abs=1e-12)
    assert np.diff(r.ticks[settled]).mean() == pytest.approx(PERIOD, abs=1e-4)


def test_lost_frames_delay_a_tick_by_the_window_at_most() -> None:
    s = stream(lost=0.05, seed=3)
    r = run_ticks(s, 500)
    assert np.diff(r.grid[10:]) == pytest.approx(np.full(489, PERIOD), abs=1e-9)
    assert np.diff(r.ticks[10:]).mean() == pytest.approx(PERIOD, abs=2e-4)
    # A lost frame's tick gives up TICK_WINDOW after the usual arrival; no frame waits longer
    # than the odd capture's 10 ms plus that.
    assert r.wait_after(0.3) <= MOCAP + JITTER + TICK_WINDOW * PERIOD + 1e-9


@pytest.mark.parametrize("offset_s", [-3.0, 3.0, 1e3])
def test_a_capture_clock_off_the_plants_does_not_stall_the_ticks(offset_s: float) -> None:
    s = stream(clock_offset_s=offset_s)
    r = run_ticks(s, 400)
    assert np.diff(r.ticks[10:]).mean() == pytest.approx(PERIOD, abs=1e-4)
    assert r.wait_after(1.0) <= MOCAP + JITTER + 1e-9


def test_a_late_trial_runs_on_the_newest_frames_and_takes_up_the_rate_again() -> None:
    s = stream()
    r = run_ticks(s, 400, stall_at=200, stall_s=0.1)
    # The tick after the stall runs at once (on the newest capture), then every period again:
    # no burst of ticks to catch up.
    gaps = np.diff(r.ticks[201:])
    assert (gaps < 0.5 * PERIOD).sum() <= 1
    assert np.diff(r.grid[205:]) == pytest.approx(np.full(194, PERIOD), abs=1e-9)
    assert r.wait_after(4.3) <= MOCAP + JITTER + 1e-9


def test_unstamped_frames_count_as_captured_on_arrival() -> None:
    assert capture_s(0.0, 1.7e9, 12.5) == 12.5
    assert capture_s(1.7e9 + 3.25, 1.7e9, 12.5) == pytest.approx(3.25)
    # Ticking on arrival times instead of stamps: the rate is kept, no frame waits a period
    # plus its jitter.
    s = stream()
    r = run_ticks(Stream(s.arrivals, s.arrivals), 500)
    assert np.diff(r.ticks[10:]).mean() == pytest.approx(PERIOD, abs=1e-4)
    assert r.wait_after(0.3) <= PERIOD + 1e-9
