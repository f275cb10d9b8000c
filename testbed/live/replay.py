"""``testbed replay BAG --live``: a recorded bag streamed to the live view at its own pace.

The bag's poses (ground truth when recorded, else the mocap frames), commands and decisions
are handed to a :class:`testbed.live.server.LiveView` in time order on a grid of
:data:`GRID_HZ`, paced to the bag's clock (one bag second per wall second), so a Foxglove
viewer sees the flight as it was flown.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from mocap.bags.recorded import Recorded
from testbed.live.server import LiveView

FloatArray = NDArray[np.float64]
GRID_HZ = 30.0


def _poses(rec: Recorded) -> dict[str, tuple[FloatArray, FloatArray, FloatArray]]:
    """Per body: times (k,) s, positions (k, 3), quaternions (k, 4), truth first, else mocap."""
    out = {}
    for b in rec.bodies:
        if len(b.ground_truth):
            v = b.ground_truth.values
            out[b.body] = (b.ground_truth.t_s, v[:, 0:3], v[:, 3:7])
        elif len(b.frames):
            f = b.frames
            out[b.body] = (f.capture_time_s, f.position_m, f.quaternion_xyzw)
    return out


def stream_recorded(
    view: LiveView,
    rec: Recorded,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Stream ``rec`` to ``view`` paced to the bag's clock; the grid steps sent.

    Args:
        view: the live view (its ``epoch_ns`` is set to the bag's start: log times are the bag's).
        rec: what the bag recorded.
        sleep: waits that many wall-clock seconds (pacing).
        clock: the wall clock, seconds.
    """
    poses = _poses(rec)
    if not poses:
        return 0
    t0 = rec.start_s
    t_end = max(float(t[-1]) for t, _, _ in poses.values())
    view.epoch_ns = round(t0 * 1e9)
    names = tuple(poses)
    decisions = sorted(rec.decisions, key=lambda d: d.stamp_ns)
    next_decision = 0
    grid = np.arange(t0, t_end + 1e-9, 1.0 / GRID_HZ)
    wall0 = clock()
    for k, t in enumerate(grid.tolist()):
        ahead = (t - t0) - (clock() - wall0)
        if ahead > 0:
            sleep(ahead)
        pos = np.empty((len(names), 3))
        quat = np.empty((len(names), 4))
        for i, n in enumerate(names):
            ts, p, q = poses[n]
            j = max(int(np.searchsorted(ts, t, side="right")) - 1, 0)
            pos[i], quat[i] = p[j], q[j]
        while next_decision < len(decisions) and decisions[next_decision].stamp_ns <= t * 1e9:
            d = decisions[next_decision]
            view.decision(
                t - t0, d.episode, d.step, d.next_state, d.reward, d.coverage, d.overlap, d.uavs
            )
            next_decision += 1
        for b in rec.bodies:
            c = b.commands
            if len(c):
                j = int(np.searchsorted(c.t_s, t, side="right")) - 1
                if j >= 0:
                    view.commands(t - t0, [b.body], c.values[j : j + 1])
        view.ground_truth(t - t0, names, pos, quat)
        if k == len(grid) - 1:
            view.flush()
    return len(grid)
