"""What training, checkpoints and the trial need of a team, as typing protocols.

:class:`TeamLike` is a team stepped phase by phase: :class:`learner.agents.Team` (the m agents
in one process) and :class:`learner.process_team.ProcessTeam` (one OS process per agent).
:class:`EpisodeTeam` is a team that runs whole episodes itself
(:class:`learner.compiled.CompiledTeam`). Both are a :class:`TrainedTeam`, what checkpoints
and summaries read. Code that drives any of them takes an :data:`AnyTeam`, so
``Team | ProcessTeam | CompiledTeam`` type-checks wherever a team is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    # Only the type checker reads TypeIs (typing has it from Python 3.13 on).
    from typing_extensions import TypeIs

    from learner.game import CoverageGame


class AgentLike(Protocol):
    """What checkpoints and summaries read of one agent.

    Attributes:
        name: the agent's UAV name (as in the scenario's ``[[uav]]`` list).
        theta: its linear Q-function parameters (the shape its features give).
    """

    @property
    def name(self) -> str:
        """The agent's UAV name."""
        ...

    @property
    def theta(self) -> NDArray[np.float64]:
        """The agent's parameters."""
        ...


class TrainedTeam(Protocol):
    """What checkpoints, summaries and the greedy evaluation read of any team.

    Attributes:
        game: the coverage game the team plays.
        approx: the Q-function approximation (``fsr``, ``rbf``, ... or ``baseline``).
        seed: the team's seed (written into checkpoints).
    """

    game: CoverageGame
    approx: str
    seed: int

    @property
    def agents(self) -> Sequence[AgentLike]:
        """One entry per UAV, in team order."""
        ...

    @property
    def thetas(self) -> list[NDArray[np.float64]]:
        """Each agent's parameters, in team order."""
        ...

    def set_learning(self, on: bool) -> None:
        """Learning on or off (off: greedy evaluation, nothing updated)."""
        ...


class EpisodeTeam(TrainedTeam, Protocol):
    """A team that runs whole episodes itself (the compiled kernels)."""

    def run_episode(
        self, start: NDArray[np.int64], epsilon: float, max_steps: int
    ) -> tuple[int, bool]:
        """One episode from ``start`` (m, 3) cells: (steps taken, goal reached)."""
        ...


class TeamLike(TrainedTeam, Protocol):
    """A team stepped phase by phase (Algorithm 1 of the paper): act, observe, finish."""

    def act(self, state: NDArray[np.int64], epsilon: float) -> NDArray[np.int64]:
        """The agreed joint action.

        Args:
            state: the joint state, (m, 3) cells (row, column, altitude level) per UAV.
            epsilon: the exploration probability of this decision.

        Returns:
            One action index per UAV, shape (m,).
        """
        ...

    def observe(self, rewards: NDArray[np.float64] | float, done: bool) -> None:
        """Phase 4: each agent's reward (a scalar is the shared global reward) and the end flag."""
        ...

    def finish(self, state: NDArray[np.int64]) -> None:
        """An episode cut at the step limit: the last update bootstraps from ``state`` (m, 3)."""
        ...


#: Any team training and evaluation drive.
AnyTeam = TeamLike | EpisodeTeam


def runs_whole_episodes(team: AnyTeam) -> TypeIs[EpisodeTeam]:
    """Whether ``team`` runs whole episodes itself (else it is stepped phase by phase)."""
    return callable(getattr(team, "run_episode", None))
