"""The paper's discrete field-coverage game: grid, moves, the FOV rule, f_i, o_i and GR.

Conventions used everywhere in :mod:`learner`:

- A UAV's state is its cell ``(x, y, z)``: ``x`` east, ``y`` north, ``z`` the altitude level
  (0 = lowest flying level). Cell centres and altitudes in metres follow the scenario
  (:class:`scenarios.game.Grid`): centre ``origin_m + (i + 0.5, j + 0.5) * cell_size_m``,
  altitude ``(k + 1) * level_height_m``.
- Actions: :data:`ACTIONS` = N (+y), S (-y), E (+x), W (-x), up (+z), down (-z), indices 0..5.
- The team order is the scenario's ``[[uavs]]`` order; a joint action is the index
  ``sum_i a_i * 6 ** (m - 1 - i)`` (numpy's ``ravel_multi_index`` over ``(6,) * m``).
- A field point is the centre of a field cell. UAV i covers point q when
  ``|q - c_i| <= z_i tan(theta)`` on each axis (eq. 1, a square FOV), with ``c_i`` the UAV's
  lateral position and ``z_i`` its altitude above the floor in metres.
- ``f_i`` = field points covered by UAV i; ``o_i`` = points (field points by default, or all
  grid cell centres) that UAV i covers together with at least one other UAV (eq. 6).
- ``GR = r`` when ``sum f_i >= fb`` and ``sum o_i <= 0``, else 0 (eq. 7); ``fb`` defaults to
  the number of field points. The reward of a step is GR of the joint state the step reaches
  (the state the joint action produced); reaching it ends the episode.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from scenarios import Scenario

ACTIONS = ("N", "S", "E", "W", "up", "down")
N_ACTIONS = 6
MOVES = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], np.int64)
_MOVES_T = tuple(tuple(int(v) for v in row) for row in MOVES)
# Points at exactly the FOV edge count as covered; this absorbs rounding in z tan(theta).
EDGE_TOL_M = 1e-9


def coverage_counts(
    positions_m: np.ndarray,
    points_m: np.ndarray,
    tan_half: np.ndarray | tuple[float, float],
    *,
    overlap_points_m: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The FOV rule (eq. 1) and f_i, o_i (eq. 6) for UAVs at continuous positions.

    Args:
        positions_m: (m, 3) UAV positions ``(x, y, z)`` in metres, ``z`` above the floor
            (a UAV at or below the floor covers only points directly under it).
        points_m: (P, 2) field points in metres.
        tan_half: ``(tan theta_1, tan theta_2)`` of the camera's half-angles (x and y axes).
        overlap_points_m: (Q, 2) points on which overlap is counted; default ``points_m``
            (the paper's figure counts field points), or e.g. every grid cell centre.

    Returns:
        ``(covered, overlap, mask)``: ``covered[i]`` = f_i, the field points UAV i covers;
        ``overlap[i]`` = o_i, the overlap points UAV i shares with at least one other UAV;
        ``mask`` (m, P) bool, ``mask[i, p]`` when UAV i covers field point p.
    """
    pos = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    pts = np.asarray(points_m, dtype=float).reshape(-1, 2)
    tan = np.asarray(tan_half, dtype=float).reshape(2)
    half = np.maximum(pos[:, 2:3], 0.0) * tan[None, :] + EDGE_TOL_M  # (m, 2)
    mask = np.all(np.abs(pts[None, :, :] - pos[:, None, :2]) <= half[:, None, :], axis=2)
    covered = mask.sum(axis=1)
    if overlap_points_m is None:
        omask = mask
    else:
        opts = np.asarray(overlap_points_m, dtype=float).reshape(-1, 2)
        omask = np.all(np.abs(opts[None, :, :] - pos[:, None, :2]) <= half[:, None, :], axis=2)
    shared = omask.sum(axis=0) >= 2
    overlap = (omask & shared[None, :]).sum(axis=1)
    return covered, overlap, mask


def _bits(row: np.ndarray) -> int:
    return int(sum(1 << int(i) for i in np.flatnonzero(row)))


@dataclass(frozen=True)
class GridGeometry:
    """Cell <-> metres for one scenario's grid."""

    nx: int
    ny: int
    nz: int
    cell_size_m: float
    level_height_m: float
    origin_m: tuple[float, float]

    @classmethod
    def from_scenario(cls, s: Scenario) -> GridGeometry:
        """The geometry of the scenario's ``[grid]``."""
        g = s.grid
        return cls(g.nx, g.ny, g.nz, g.cell_size_m, g.level_height_m, g.origin_m)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz) cells."""
        return (self.nx, self.ny, self.nz)

    def cell_to_m(self, cells: np.ndarray) -> np.ndarray:
        """(..., 3) cells to (..., 3) metres: cell centre and the level's altitude (waypoints)."""
        c = np.asarray(cells, dtype=float)
        out = np.empty(c.shape, dtype=float)
        out[..., 0] = self.origin_m[0] + (c[..., 0] + 0.5) * self.cell_size_m
        out[..., 1] = self.origin_m[1] + (c[..., 1] + 0.5) * self.cell_size_m
        out[..., 2] = (c[..., 2] + 1.0) * self.level_height_m
        return out

    def snap(self, positions_m: np.ndarray) -> np.ndarray:
        """(..., 3) metres to the nearest cell (..., 3) int64, clamped into the grid."""
        p = np.asarray(positions_m, dtype=float)
        i = np.floor((p[..., 0] - self.origin_m[0]) / self.cell_size_m)
        j = np.floor((p[..., 1] - self.origin_m[1]) / self.cell_size_m)
        k = np.rint(p[..., 2] / self.level_height_m - 1.0)
        out = np.stack([i, j, k], axis=-1)
        hi = np.array([self.nx - 1, self.ny - 1, self.nz - 1], dtype=float)
        return np.clip(out, 0, hi).astype(np.int64)


class CoverageGame:
    """The discrete game of one scenario: moves, coverage counts, GR, and precomputed tables.

    ``overlap_on`` is ``"field"`` (the paper's figure: overlap counted on field points) or
    ``"cells"`` (on every grid cell centre). Everything per cell is precomputed: the field
    points each cell's FOV covers (bool table and Python-int bit masks), so that a step of the
    game costs a few integer operations.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        overlap_on: str | None = None,
        coverage_bound: int | None = None,
        reward: float | None = None,
    ) -> None:
        self.scenario = scenario
        self.geo = GridGeometry.from_scenario(scenario)
        lr = scenario.learner
        self.overlap_on = overlap_on or lr.overlap_on
        if self.overlap_on not in ("field", "cells"):
            raise ValueError(f"overlap_on must be 'field' or 'cells', not {self.overlap_on!r}")
        self.m = len(scenario.uavs)
        self.names = tuple(u.name for u in scenario.uavs)
        self.ranks = tuple(u.rank for u in scenario.uavs)
        # Team indices in rank order (highest rank first): the social convention's turn order.
        self.rank_order = tuple(int(i) for i in np.argsort(self.ranks, kind="stable"))
        self.n_joint = N_ACTIONS**self.m
        nx, ny, nz = self.geo.shape
        self.shape = (nx, ny, nz)
        self._nx, self._ny, self._nz = nx, ny, nz
        self.n_cells = nx * ny * nz
        self.field_cells = np.array(scenario.field_cells(), dtype=np.int64).reshape(-1, 2)
        self.n_points = len(self.field_cells)
        self.points_m = self.geo.cell_to_m(
            np.column_stack([self.field_cells, np.zeros(self.n_points, np.int64)])
        )[:, :2]
        all_xy = np.array([(x, y) for x in range(nx) for y in range(ny)], dtype=np.int64)
        self.cell_points_m = self.geo.cell_to_m(
            np.column_stack([all_xy, np.zeros(len(all_xy), np.int64)])
        )[:, :2]
        self.tan_half = np.tan(np.radians(np.asarray(scenario.fov.half_angle_deg, dtype=float)))
        self.fb = int(coverage_bound or lr.coverage_bound or self.n_points)
        self.reward = float(reward if reward is not None else lr.reward)
        # Per-cell tables, indexed by the flat cell index (x * ny + y) * nz + z.
        cells = np.array(list(np.ndindex(nx, ny, nz)), dtype=np.int64)
        self.cells = cells
        pos = self.geo.cell_to_m(cells)
        half = pos[:, 2:3] * self.tan_half[None, :] + EDGE_TOL_M
        self.cover_table = np.all(
            np.abs(self.points_m[None, :, :] - pos[:, None, :2]) <= half[:, None, :], axis=2
        )  # (n_cells, P)
        self.cell_cover_table = np.all(
            np.abs(self.cell_points_m[None, :, :] - pos[:, None, :2]) <= half[:, None, :], axis=2
        )
        self.field_bits = [_bits(r) for r in self.cover_table]
        self.all_bits = [_bits(r) for r in self.cell_cover_table]
        self.overlap_bits = self.field_bits if self.overlap_on == "field" else self.all_bits
        self.full_bits = (1 << self.n_points) - 1
        self.f_counts = self.cover_table.sum(axis=1)
        self.f_list = [int(c) for c in self.f_counts]
        self._admissible: dict[tuple[int, ...], np.ndarray] = {}
        # target() of every cell of the grid and action, by cell tuple (step_cells' look-up).
        self._targets: dict[tuple[int, int, int], tuple[tuple[int, int, int], ...]] = {
            c: tuple(self.target(c, a) for a in range(N_ACTIONS))
            for c in ((int(x), int(y), int(z)) for x, y, z in cells.tolist())
        }

    # -- cells --------------------------------------------------------------------------
    def flat(self, cell: tuple[int, int, int] | np.ndarray) -> int:
        """The flat index ``(x * ny + y) * nz + z`` of one cell."""
        return (int(cell[0]) * self._ny + int(cell[1])) * self._nz + int(cell[2])

    def flat_many(self, cells: np.ndarray) -> np.ndarray:
        """The flat indices of cells (..., 3)."""
        c = np.asarray(cells, dtype=np.int64)
        return (c[..., 0] * self.shape[1] + c[..., 1]) * self.shape[2] + c[..., 2]

    def in_grid(self, cell: np.ndarray) -> bool:
        """Whether ``cell`` (3,) is inside the grid."""
        return bool(np.all(cell >= 0) and np.all(cell < np.array(self.shape)))

    def random_state(self, rng: np.random.Generator) -> np.ndarray:
        """m distinct cells drawn uniformly (a random start)."""
        flat = rng.choice(self.n_cells, size=self.m, replace=False)
        return self.cells[flat].copy()

    # -- moves --------------------------------------------------------------------------
    def target(self, cell: Sequence[int] | np.ndarray, action: int) -> tuple[int, int, int]:
        """Where ``action`` takes a UAV from ``cell`` alone: out of the space means stay."""
        dx, dy, dz = _MOVES_T[action]
        x, y, z = int(cell[0]), int(cell[1]), int(cell[2])
        tx, ty, tz = x + dx, y + dy, z + dz
        if 0 <= tx < self._nx and 0 <= ty < self._ny and 0 <= tz < self._nz:
            return (tx, ty, tz)
        return (x, y, z)

    def step_cells(self, state: np.ndarray, actions: np.ndarray | list[int]) -> np.ndarray:
        """The next joint state: UAVs move in rank order.

        A UAV whose target is occupied (by a UAV that moved already or one that has not moved
        yet) stays. Two UAVs never share a cell, and two UAVs cannot swap cells.
        """
        cur = []
        for c in np.asarray(state).tolist():
            cur.append(tuple(c))
        nxt = list(cur)
        acts = np.asarray(actions).tolist()
        table = self._targets
        for i in self.rank_order:
            row = table.get(cur[i])
            t = row[acts[i]] if row is not None else self.target(cur[i], acts[i])
            if t != nxt[i] and t not in nxt:
                nxt[i] = t
        return np.array(nxt, dtype=np.int64)

    def admissible(self, state: ArrayLike) -> np.ndarray:
        """(6**m,) bool: the joint actions that execute as intended from ``state``.

        Every UAV stays inside the space, and no two UAVs end in one cell or swap cells. Cached.
        """
        key = tuple(np.asarray(state).ravel().tolist())
        hit = self._admissible.get(key)
        if hit is not None:
            return hit
        cells = [tuple(key[3 * i : 3 * i + 3]) for i in range(self.m)]
        tgt = [[self.target(c, a) for a in range(N_ACTIONS)] for c in cells]
        ok_own = [np.array([t != c for t in tg]) for c, tg in zip(cells, tgt, strict=True)]
        shape = (N_ACTIONS,) * self.m
        ok = np.ones(shape, dtype=bool)
        for i in range(self.m):
            sh = [1] * self.m
            sh[i] = N_ACTIONS
            ok &= ok_own[i].reshape(sh)
        for i in range(self.m):
            for j in range(i + 1, self.m):
                clash = np.array(
                    [
                        [ti == tj or (ti == cells[j] and tj == cells[i]) for tj in tgt[j]]
                        for ti in tgt[i]
                    ]
                )
                sh = [1] * self.m
                sh[i] = N_ACTIONS
                sh[j] = N_ACTIONS
                ok &= ~clash.reshape(sh)
        out = ok.ravel()
        if len(self._admissible) > 500_000:
            self._admissible.clear()
        self._admissible[key] = out
        return out

    def joint_index(self, actions: np.ndarray | list[int]) -> int:
        """The joint index of one action per UAV (UAV 0's action the slowest digit)."""
        j = 0
        for a in actions:
            j = j * N_ACTIONS + int(a)
        return j

    def joint_actions(self, joint: int) -> list[int]:
        """The actions per UAV of joint index ``joint`` (the inverse of :meth:`joint_index`)."""
        out = []
        for _ in range(self.m):
            out.append(joint % N_ACTIONS)
            joint //= N_ACTIONS
        return out[::-1]

    # -- coverage and reward --------------------------------------------------------------
    def counts(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f, o): per-UAV covered field points and overlap points (eq. 6)."""
        flats = [self.flat(c) for c in state]
        f = np.array([int(self.f_counts[k]) for k in flats], dtype=np.int64)
        bits = [self.overlap_bits[k] for k in flats]
        o = np.zeros(self.m, dtype=np.int64)
        for i in range(self.m):
            others = 0
            for j in range(self.m):
                if j != i:
                    others |= bits[j]
            o[i] = (bits[i] & others).bit_count()
        return f, o

    def success_flat(self, flats: list[int] | tuple[int, ...]) -> bool:
        """The team's goal (eq. 7 condition) for cells given by flat index; fast path."""
        seen = 0
        total = 0
        for k in flats:
            b = self.overlap_bits[k]
            if seen & b:
                return False
            seen |= b
            total += self.f_list[k]
        return total >= self.fb

    def success(self, state: np.ndarray) -> bool:
        """Whether ``state`` is a goal: at least ``fb`` field points covered, no overlap."""
        f, o = self.counts(state)
        return bool(f.sum() >= self.fb and o.sum() <= 0)

    def global_reward(self, state: np.ndarray) -> float:
        """GR (eq. 7) of a joint state."""
        return self.reward if self.success(state) else 0.0

    def baseline_rewards(self, state: np.ndarray, penalty: float) -> np.ndarray:
        """The baseline's individual rewards.

        Own coverage (in units of ``reward`` per whole field) minus ``penalty`` per overlapping
        cell.
        """
        f, o = self.counts(state)
        return self.reward * f / max(self.n_points, 1) - penalty * o

    def rewards(self, nxt: np.ndarray, done: bool, own: bool = False) -> np.ndarray | float:
        """The rewards of reaching ``nxt`` (m, 3).

        With ``own`` the baseline's individual rewards (m,) (the scenario's
        ``baseline_overlap_penalty``), else the shared GR (``reward`` when ``done``, the goal,
        else 0).
        """
        if own:
            return self.baseline_rewards(nxt, self.scenario.learner.baseline_overlap_penalty)
        return self.reward if done else 0.0

    # -- brute force ----------------------------------------------------------------------
    def full_cover_configurations(self, limit: int | None = None) -> list[tuple[int, ...]]:
        """Every set of m distinct cells (flat indices, sorted) that reaches the goal.

        The whole field covered (``sum f_i >= fb``) with no overlap. Exhaustive; fast because
        per-cell coverage is a bit mask, overlap-free covers are disjoint, and the last UAV of a
        full cover must cover exactly the points still uncovered (a table look-up).
        """
        m = self.m
        found: list[tuple[int, ...]] = []
        obits = self.overlap_bits
        fbits = self.field_bits
        fcount = self.f_list
        best = max(fcount)
        exact = self.overlap_on == "field" and self.fb >= self.n_points
        by_bits: dict[int, list[int]] = {}
        for k, b in enumerate(fbits):
            by_bits.setdefault(b, []).append(k)

        def rec(start: int, chosen: list[int], seen: int, total: int) -> bool:
            left = m - len(chosen)
            if left == 0:
                if total >= self.fb:
                    found.append(tuple(chosen))
                    return limit is not None and len(found) >= limit
                return False
            if total + left * best < self.fb:
                return False
            if left == 1 and exact:
                for k in by_bits.get(self.full_bits & ~seen, ()):
                    if k >= start:
                        found.append((*chosen, k))
                        if limit is not None and len(found) >= limit:
                            return True
                return False
            for k in range(start, self.n_cells - left + 1):
                if obits[k] & seen:
                    continue
                chosen.append(k)
                stop = rec(k + 1, chosen, seen | obits[k], total + fcount[k])
                chosen.pop()
                if stop:
                    return True
            return False

        rec(0, [], 0, 0)
        return found

    def coverable(self) -> bool:
        """True when some configuration of the team covers the field fully without overlap."""
        return bool(self.full_cover_configurations(limit=1))

    def describe_cover(self) -> str:
        """One line for logs: how many overlap-free full covers exist (or that none does)."""
        n = len(self.full_cover_configurations())
        if n == 0:
            return (
                f"no configuration of the {self.m} UAVs covers the {self.n_points} field points "
                f"fully (fb = {self.fb}) without overlap on {self.overlap_on}"
            )
        return (
            f"{n} sets of {self.m} cells cover the {self.n_points} field points fully "
            f"(fb = {self.fb}) without overlap on {self.overlap_on}"
        )


def all_joint_actions(m: int) -> np.ndarray:
    """(6**m, m) the own actions of every joint action, in joint-index order."""
    return np.array(list(itertools.product(range(N_ACTIONS), repeat=m)), dtype=np.int64)
