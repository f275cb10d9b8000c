"""The field check: can the team cover the field fully without overlap at all? By brute force.

A field no configuration covers can never give the global reward, so training on it would
run for ever; the check refuses it before any work, naming ``field.mask``.
"""

from __future__ import annotations

from typing import Any

from learner.game import CoverageGame
from scenarios import ScenarioError

# Joint configurations beyond this are not enumerated (the check is skipped, and says so).
SEARCH_LIMIT = 5_000_000


def cover_check(game: CoverageGame, source: str) -> dict[str, Any]:
    """Brute force: can the team cover the field fully without overlap? Refuses if not."""
    space = game.n_cells ** max(game.m - 1, 1)
    if space > SEARCH_LIMIT:
        return {"cover_searched": False}
    n = len(game.full_cover_configurations())
    if n == 0:
        raise ScenarioError(
            source,
            "field.mask",
            f"no configuration of the {game.m} UAVs covers the {game.n_points} field cells "
            f"fully (fb = {game.fb}) without overlap (on {game.overlap_on}); expected a "
            "coverable field",
        )
    return {"cover_searched": True, "cover_configurations": n}
