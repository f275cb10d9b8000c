"""The coverage game as a PettingZoo ``ParallelEnv``, for other multi-agent RL libraries.

Agents are the scenario's UAV names. Every agent observes the joint state: the cells of all
UAVs in team order, flattened to ``(x_0, y_0, z_0, x_1, ...)`` (a ``MultiDiscrete``). Actions
are ``Discrete(6)`` (:data:`learner.game.ACTIONS`). Rewards are the global reward GR of the
state reached (``reward="global"``, the paper's), or each UAV's own coverage minus the
penalty per overlapping cell (``reward="individual"``, the paper's baseline). An episode
terminates when the team reaches the goal and is truncated after ``max_steps``.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from learner.game import ACTIONS, N_ACTIONS, CoverageGame
from scenarios import Scenario, load_scenario

#: What ``step`` returns, per agent name: observations, rewards, terminations, truncations, infos.
StepResult = tuple[
    dict[str, np.ndarray],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]


class CoverageParallelEnv(ParallelEnv):
    """The coverage game of one scenario as a PettingZoo parallel environment (module doc).

    Args:
        scenario: a scenario or the name of a shipped one.
        max_steps: steps before an episode is truncated (default: ``learner.max_steps``).
        reward: ``global`` (the shared GR) or ``individual`` (the baseline's own rewards).
        overlap_on: where overlap counts (default: the scenario's).
        render_mode: ``ansi`` or None.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "coverage_v0",
        "render_modes": ["ansi"],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario | str = "lab_2drone",
        *,
        max_steps: int | None = None,
        reward: str = "global",
        overlap_on: str | None = None,
        render_mode: str | None = None,
    ) -> None:
        s = load_scenario(scenario) if isinstance(scenario, str) else scenario
        if reward not in ("global", "individual"):
            raise ValueError(f"reward must be 'global' or 'individual', not {reward!r}")
        self.game = CoverageGame(s, overlap_on=overlap_on)
        self.reward_kind = reward
        self.max_steps = int(max_steps or s.learner.max_steps)
        self.possible_agents = list(self.game.names)
        self.agents: list[str] = []
        self.render_mode = render_mode
        nx, ny, nz = self.game.shape
        self._nvec = np.array([nx, ny, nz] * self.game.m, dtype=np.int64)
        self._rng = np.random.default_rng(s.seed)
        self.state_cells = np.zeros((self.game.m, 3), dtype=np.int64)
        self._t = 0

    @functools.cache  # noqa: B019 (spaces must be the same objects each call)
    def observation_space(self, agent: str) -> spaces.Space:
        """The joint state's cells, flattened: one ``MultiDiscrete`` for every agent."""
        return spaces.MultiDiscrete(self._nvec)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        """``Discrete(6)``: the six moves of :data:`learner.game.ACTIONS`."""
        return spaces.Discrete(N_ACTIONS)

    def _obs(self) -> dict[str, np.ndarray]:
        flat = self.state_cells.reshape(-1).astype(np.int64)
        return {a: flat.copy() for a in self.agents}

    def _info(self) -> dict[str, dict[str, Any]]:
        f, o = self.game.counts(self.state_cells)
        idx = {n: i for i, n in enumerate(self.possible_agents)}
        return {a: {"covered": int(f[idx[a]]), "overlap": int(o[idx[a]])} for a in self.agents}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode: random distinct cells, or ``options["cells"]`` (m, 3).

        Returns:
            The observations and infos (``covered`` and ``overlap`` per agent).
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        start = None if options is None else options.get("cells")
        if start is not None:
            self.state_cells = np.asarray(start, dtype=np.int64).reshape(self.game.m, 3)
        else:
            self.state_cells = self.game.random_state(self._rng)
        self._t = 0
        return self._obs(), self._info()

    def step(self, actions: dict[str, int]) -> StepResult:
        """One move of every UAV (an agent missing from ``actions`` takes action 0, ``N``).

        Returns:
            See :data:`StepResult`.

        Raises:
            RuntimeError: after the episode ended (call :meth:`reset`).
        """
        if not self.agents:
            raise RuntimeError("step() after the episode ended; call reset()")
        acts = [int(actions.get(a, 0)) if a in self.agents else 0 for a in self.possible_agents]
        self.state_cells = self.game.step_cells(self.state_cells, acts)
        self._t += 1
        done = self.game.success(self.state_cells)
        r = self.game.rewards(self.state_cells, done, own=self.reward_kind == "individual")
        if self.reward_kind == "global":
            rewards = {a: float(r) for a in self.agents}
        else:
            own = np.asarray(r, dtype=float)  # the UAVs' own rewards, (m,)
            rewards = {a: float(own[i]) for i, a in enumerate(self.possible_agents)}
        trunc = self._t >= self.max_steps and not done
        terminations = {a: bool(done) for a in self.agents}
        truncations = {a: bool(trunc) for a in self.agents}
        obs = self._obs()
        infos = self._info()
        if done or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self) -> str | None:
        """The field and the UAVs' cells as text (``ansi``), else None."""
        if self.render_mode != "ansi":
            return None
        nx, ny, _ = self.game.shape
        rows = [["#" if (x, y) in set(map(tuple, self.game.field_cells.tolist())) else "."
                 for x in range(nx)] for y in range(ny)]  # fmt: skip
        for i, (x, y, _z) in enumerate(self.state_cells.tolist()):
            rows[y][x] = str(i + 1)
        lines = ["".join(r) for r in reversed(rows)]
        lines.append(
            " ".join(
                f"{n}@z{c[2]}"
                for n, c in zip(self.possible_agents, self.state_cells.tolist(), strict=True)
            )
        )
        return "\n".join(lines)

    def close(self) -> None:
        """Nothing to release (no renderer, no resources)."""
        pass


def parallel_env(**kwargs: Any) -> CoverageParallelEnv:
    """PettingZoo's conventional constructor."""
    return CoverageParallelEnv(**kwargs)


__all__ = ["ACTIONS", "CoverageParallelEnv", "parallel_env"]
