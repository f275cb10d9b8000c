"""The learner as the trial uses it, without physics.

::

    from learner.policy import TeamPolicy
    pol = TeamPolicy.load("runs/learn/policy.npz", learning=False)   # or TeamPolicy(scenario)
    cells = pol.snap(estimates_m)            # (m, 3) metres -> (m, 3) cells
    actions, targets = pol.decide(cells)     # joint action (m,) and target cells (m, 3)
    waypoints = pol.cell_to_m(targets)       # (m, 3) cell centres and altitudes in metres
    ... fly, settle, estimate ...
    reward, done = pol.observe(pol.snap(new_estimates_m))   # GR from the discrete game
    # or pol.observe(next_cells, reward=gr_from_estimates, done=...)
    pol.save("policy.npz")

Every decision goes through the agents and their messages (one :class:`~learner.agents.Team`
in this process). ``decide`` uses epsilon (default 0: greedy); ``observe`` applies the online
update when ``learning`` is on. The coverage rule on continuous positions (the trial's
estimates) is :func:`learner.game.coverage_counts`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from learner.agents import Team
from learner.game import CoverageGame, coverage_counts
from learner.train import load_policy, save_policy
from scenarios import Scenario


class TeamPolicy:
    """The m agents of a scenario, stepped one discrete step at a time by a caller."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        approx: str | None = None,
        thetas: list[np.ndarray] | None = None,
        learning: bool = False,
        seed: int | None = None,
        episodes_done: int = 0,
    ) -> None:
        self.scenario = scenario
        self.game = CoverageGame(scenario)
        self.team = Team(self.game, approx, seed, thetas=thetas)
        self.learning = learning
        self.team.set_learning(learning)
        self.episodes_done = episodes_done
        self._state: np.ndarray | None = None
        self._pending = False

    @classmethod
    def load(
        cls, path: Path | str, *, learning: bool = False, scenario: Scenario | None = None
    ) -> TeamPolicy:
        """From a ``policy.npz`` (its own resolved scenario unless ``scenario`` is given)."""
        ck = load_policy(path)
        return cls(
            scenario or ck.scenario,
            approx=ck.approx,
            thetas=ck.thetas,
            learning=learning,
            seed=ck.meta.get("seed"),
            episodes_done=int(ck.meta.get("episodes_done", 0)),
        )

    def save(self, path: Path | str) -> None:
        """Write the policy as ``policy.npz`` (:func:`learner.train.save_policy`)."""
        save_policy(path, self.scenario, self.team, episodes_done=self.episodes_done)

    # -- geometry ----------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """The UAVs' names, in team order."""
        return self.game.names

    def cell_to_m(self, cells: np.ndarray) -> np.ndarray:
        """Cells (..., 3) to waypoints (..., 3) in metres: cell centre, level altitude."""
        return self.game.geo.cell_to_m(cells)

    def snap(self, positions_m: np.ndarray) -> np.ndarray:
        """Positions (..., 3) in metres to the nearest cells (..., 3), clamped into the grid."""
        return self.game.geo.snap(positions_m)

    def coverage(self, positions_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, o, mask) of the field for UAVs at continuous positions (eq. 1 and 6)."""
        over = self.game.cell_points_m if self.game.overlap_on == "cells" else None
        return coverage_counts(
            positions_m, self.game.points_m, self.game.tan_half, overlap_points_m=over
        )

    def reward_of(self, positions_m: np.ndarray) -> tuple[float, bool]:
        """GR (eq. 7) and the goal flag for UAVs at continuous positions."""
        f, o, _ = self.coverage(positions_m)
        done = bool(f.sum() >= self.game.fb and o.sum() <= 0)
        return (self.game.reward if done else 0.0), done

    # -- one discrete step -------------------------------------------------------------------
    def decide(self, cells: np.ndarray, epsilon: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The agreed joint action at ``cells`` and the target cells it gives.

        The agreed joint action (m,) at joint state ``cells`` (m, 3) and the target cells
        the discrete game gives for it (moves out of the space stay, no shared cells).
        """
        cells = np.asarray(cells, dtype=np.int64).reshape(self.game.m, 3)
        if self._pending:
            raise RuntimeError("decide() twice without observe() in between")
        self._state = cells
        actions = self.team.act(cells, float(epsilon))
        self._pending = True
        return actions, self.game.step_cells(cells, actions)

    def observe(
        self,
        next_cells: np.ndarray,
        reward: float | np.ndarray | None = None,
        done: bool | None = None,
    ) -> tuple[float | np.ndarray, bool]:
        """After the step: the joint state reached.

        ``reward`` and ``done`` default to the discrete game's (GR, or the baseline's own
        rewards). Updates theta when learning.
        """
        if not self._pending:
            raise RuntimeError("observe() without decide()")
        nxt = np.asarray(next_cells, dtype=np.int64).reshape(self.game.m, 3)
        ok = self.game.success(nxt) if done is None else bool(done)
        if reward is None:
            reward = self.game.rewards(nxt, ok, own=self.team.approx == "baseline")
        self.team.observe(reward, ok)
        self._pending = False
        self._state = nxt
        return reward, ok

    def end_episode(self, last_cells: np.ndarray | None = None) -> None:
        """An episode cut short (step limit): bootstrap the last update from ``last_cells``."""
        if self.learning and last_cells is not None:
            self.team.finish(np.asarray(last_cells, dtype=np.int64).reshape(self.game.m, 3))
        for a in self.team.agents:
            a.drop_pending()
        self.episodes_done += 1
