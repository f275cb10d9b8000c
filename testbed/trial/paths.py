"""Safe execution order of simultaneous moves: the paper's social convention in flight.

The discrete game keeps UAVs in distinct cells, but two drones flying straight to their
targets at the same time can still cross or swap in flight. :func:`schedule_moves` splits one
joint move into *waves* flown one after the other: in rank order, a drone joins the earliest
wave where its straight path stays at least ``clearance_m`` from the path of every drone
flying in the same wave, and no closer to every drone holding still than its own start and
end points are (so a move next to a hovering drone, which the grid allows, is not blocked).
When two paths come too close they are flown one after the other in rank order, as the
paper's lab convention says: "UAVs take turns to carry out an action" (Sec. III).

Never, in any case, may a path come closer to a hovering drone than ``floor_m`` (the hull
size: closer, the hulls touch). With ``split_vertical`` a move that changes both the floor
position and the altitude is flown as a vertical and a horizontal leg (climb first, descend
last), since a drone's vertical response lags its lateral one and a slanted move is not
flown straight. When no drone can move, the first waiting drone in rank order that can
takes a detour to its final goal: the shortest route through one candidate point (an L
corner, or one of the given via points: the trial passes every cell centre), its legs split
at either corner, that passes every other drone where it is. If no drone has one (a swap of
neighbours: each would end where the other hovers), one steps aside to the nearest point that
keeps ``clearance_m`` from every other drone, its next target and the path between them, and
the others go first. Positions are ENU metres, arrays (n, 3).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
# Below this a move is no move (metres).
STILL_M = 1e-6
EPS_M = 1e-9
# Detours and steps aside allowed per drone of one joint move before giving up.
MAX_ASIDES_PER_DRONE = 4


class NoSafePathError(RuntimeError):
    """No order or detour keeps the drones apart (the reason names the drones)."""


@dataclass(frozen=True)
class Wave:
    """Drones ``movers`` fly at once to ``targets`` (n, 3) m; the others hold their rows."""

    movers: tuple[int, ...]
    targets: FloatArray


def segment_distance(p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray) -> float:
    """Smallest distance (m) between segments p0-p1 and q0-q1 (3-D points, either may be a point)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = float(d1 @ d1)
    e = float(d2 @ d2)
    f = float(d2 @ r)
    if a <= EPS_M and e <= EPS_M:
        return float(np.linalg.norm(r))
    if a <= EPS_M:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = float(d1 @ r)
        if e <= EPS_M:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > EPS_M else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    return float(np.linalg.norm(p0 + s * d1 - (q0 + t * d2)))


def _clear_of_still(
    a0: FloatArray, a1: FloatArray, still: FloatArray, clearance_m: float, floor_m: float
) -> bool:
    """Whether the path a0-a1 keeps clear of a hovering drone.

    The path a0-a1 passes a hovering drone no closer than ``clearance_m`` or its own ends do,
    and never closer than ``floor_m``.
    """
    need = min(clearance_m, float(np.linalg.norm(a0 - still)), float(np.linalg.norm(a1 - still)))
    return segment_distance(a0, a1, still, still) >= max(need, floor_m) - EPS_M


def schedule_moves(
    start_m: FloatArray,
    goal_m: FloatArray,
    rank_order: Sequence[int],
    clearance_m: float,
    names: Sequence[str] | None = None,
    via_points_m: FloatArray | None = None,
    floor_m: float = 0.0,
    split_vertical: bool = False,
) -> list[Wave]:
    """Waves that take every drone from ``start_m`` to ``goal_m`` (n, 3) without close passes.

    Args:
        start_m: (n, 3) start positions, metres.
        goal_m: (n, 3) goal positions, metres.
        rank_order: drone indices, highest rank first (the order of turns).
        clearance_m: the closest two moving paths may come (``world.min_separation_m`` plus
            the hull size).
        names: drone names for the error message.
        via_points_m: (k, 3) points a drone may step aside to (e.g. every cell centre);
            besides them, the two L corners of its straight path are tried.
        floor_m: no path ever comes closer than this to a hovering drone (the hull size).
        split_vertical: fly a move that changes both the floor position and the altitude as
            two legs, climbing first or descending last (a drone's vertical response lags
            its lateral one, so a slanted path is not flown straight).

    Raises:
        NoSafePathError: when no drone can move and the waiting one has nowhere to step aside.
    """
    cur = np.array(start_m, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    n = cur.shape[0]
    label = list(names) if names is not None else [str(i) for i in range(n)]
    # Per drone, the remaining legs (stepping aside adds one in front).
    legs: dict[int, list[FloatArray]] = {
        i: [goal[i]] for i in rank_order if np.linalg.norm(goal[i] - cur[i]) > STILL_M
    }
    if split_vertical:
        legs = {i: _route(cur[i], goal[i], True) for i in legs}
    waves: list[Wave] = []
    asides = 0
    while legs:
        movers: list[int] = []
        for i in rank_order:
            if i not in legs:
                continue
            a0, a1 = cur[i], legs[i][0]
            ok = all(
                segment_distance(a0, a1, cur[j], legs[j][0]) >= clearance_m - EPS_M for j in movers
            ) and all(
                _clear_of_still(a0, a1, cur[j], clearance_m, floor_m)
                for j in range(n)
                if j != i and j not in movers
            )
            if ok:
                movers.append(i)
        if not movers:
            i = next(k for k in rank_order if k in legs)
            asides += 1
            if asides > MAX_ASIDES_PER_DRONE * n:  # stepping aside does not untangle them
                raise _blocked(cur, i, legs[i][0], clearance_m, label)
            fix = _untangle(
                cur, legs, rank_order, clearance_m, floor_m, via_points_m, split_vertical
            )
            if fix is None:
                raise _blocked(cur, i, legs[i][-1], clearance_m, label)
            legs.update(fix)
            continue
        targets = cur.copy()
        for i in movers:
            targets[i] = legs[i].pop(0)
            if not legs[i]:
                del legs[i]
        waves.append(Wave(tuple(movers), targets))
        cur = targets
    return waves


def _candidates(start: FloatArray, goal: FloatArray, via_points_m: FloatArray | None) -> FloatArray:
    """Corner and via points (k, 3), nearest first by the length of start -> point -> goal."""
    corners = [
        np.array([start[0], start[1], goal[2]]),  # vertical leg first
        np.array([goal[0], goal[1], start[2]]),  # horizontal leg first
    ]
    points = np.array(corners if via_points_m is None else [*corners, *via_points_m])
    length = np.linalg.norm(points - start, axis=1) + np.linalg.norm(goal - points, axis=1)
    keep = np.linalg.norm(points - start, axis=1) > STILL_M
    order = np.argsort(length, kind="stable")
    return points[order[keep[order]]]


def _untangle(
    cur: FloatArray,
    legs: dict[int, list[FloatArray]],
    rank_order: Sequence[int],
    clearance_m: float,
    floor_m: float,
    via_points_m: FloatArray | None,
    split_vertical: bool,
) -> dict[int, list[FloatArray]] | None:
    """A new route for one waiting drone when none can move.

    A new route for one waiting drone when none can move, re-planned to its final goal
    (its planned corners may be what blocks): the first drone in rank order with a clear
    detour, else the first that can step aside; None when no drone can do either.
    """
    waiting = [i for i in rank_order if i in legs]
    plans = {i: _candidates(cur[i], legs[i][-1], via_points_m) for i in waiting}
    for i in waiting:
        route = _detour(cur, i, legs[i][-1], plans[i], clearance_m, floor_m, split_vertical)
        if route is not None:
            return {i: route}
    for i in waiting:
        aside = _step_aside(cur, legs, i, plans[i], clearance_m, floor_m)
        if aside is not None:
            final = legs[i][-1]
            return {i: _route(cur[i], aside, split_vertical) + _route(aside, final, split_vertical)}
    return None


def _route(a: FloatArray, b: FloatArray, split_vertical: bool) -> list[FloatArray]:
    """The points after ``a`` on the way to ``b``.

    ``[b]``, or with ``split_vertical`` a slanted move as ``[corner, b]``, climbing first or
    descending last.
    """
    return _routes(a, b, split_vertical)[0]


def _routes(a: FloatArray, b: FloatArray, split_vertical: bool) -> list[list[FloatArray]]:
    """The ways from ``a`` to ``b``, preferred first.

    Straight, or a slanted move split at either corner (with ``split_vertical``).
    """
    b = np.asarray(b)
    if split_vertical and np.linalg.norm(b[:2] - a[:2]) > STILL_M and abs(b[2] - a[2]) > STILL_M:
        over = np.array([a[0], a[1], b[2]])  # vertical leg first
        across = np.array([b[0], b[1], a[2]])  # horizontal leg first
        return [[over, b], [across, b]] if b[2] > a[2] else [[across, b], [over, b]]
    return [[b]]


def _detour(
    cur: FloatArray,
    i: int,
    goal: FloatArray,
    candidates: FloatArray,
    clearance_m: float,
    floor_m: float,
    split_vertical: bool,
) -> list[FloatArray] | None:
    """The shortest detour of drone ``i`` to ``goal``, or None.

    The shortest route of drone ``i`` through one candidate point to ``goal`` whose every
    leg passes the other drones, where they are now, as a move past a hovering drone may;
    None if there is none.
    """
    start = cur[i]
    others = [cur[j] for j in range(cur.shape[0]) if j != i]

    def clear(a: FloatArray, b: FloatArray) -> bool:
        return all(_clear_of_still(a, b, p, clearance_m, floor_m) for p in others)

    for via in candidates:
        if not all(np.linalg.norm(via - p) >= clearance_m - EPS_M for p in others):
            continue
        for first in _routes(start, via, split_vertical):
            if not all(clear(a, b) for a, b in itertools.pairwise([start, *first])):
                continue
            for second in _routes(via, goal, split_vertical):
                if all(clear(a, b) for a, b in itertools.pairwise([via, *second])):
                    return first + second
    return None


def _step_aside(
    cur: FloatArray,
    legs: dict[int, list[FloatArray]],
    i: int,
    candidates: FloatArray,
    clearance_m: float,
    floor_m: float,
) -> FloatArray | None:
    """Where drone ``i`` waits out of the way.

    The nearest candidate it can reach past the hovering drones that keeps ``clearance_m`` from
    every other drone, its next target and the straight path between them; None if there is
    none.
    """
    start = cur[i]
    others = [j for j in range(cur.shape[0]) if j != i]
    paths = [(cur[j], legs[j][0] if j in legs else cur[j]) for j in others]
    for via in candidates:
        if all(
            segment_distance(via, via, p0, p1) >= clearance_m - EPS_M for p0, p1 in paths
        ) and all(_clear_of_still(start, via, cur[j], clearance_m, floor_m) for j in others):
            return np.asarray(via)
    return None


def _blocked(
    cur: FloatArray, i: int, goal: FloatArray, clearance_m: float, label: list[str]
) -> NoSafePathError:
    blockers = ", ".join(label[j] for j in range(cur.shape[0]) if j != i)
    return NoSafePathError(
        f"{label[i]} cannot fly from {np.round(cur[i], 2).tolist()} to "
        f"{np.round(goal, 2).tolist()} m without passing closer than {clearance_m:.3f} m "
        f"to {blockers}, nor step aside"
    )
