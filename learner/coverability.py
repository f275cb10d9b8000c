"""The field check, by brute force.

The field check: can the team cover the field fully without overlap, and does it need all
of its UAVs to? By brute force.

A field no configuration covers can never give the global reward, so training on it would
run for ever; the check refuses it before any work, naming ``field.mask``. A field that fewer
UAVs than the team can cover does not test cooperation (the paper's lab result, "two UAVs
coordinated to cover the whole field", needs a field no single UAV covers): the check reports
the cells from which one UAV covers everything and the smallest team that covers the field,
and :func:`log_cover` warns in one line.

API::

    cover = cover_check(CoverageGame(scenario), "lab_2drone")
    cover["cover_configurations"], cover["solo_cover_cells"], cover["fewer_uavs_can_cover"]
    log_cover(cover, "lab_2drone")      # info line, plus a warning line when fewer UAVs suffice
"""

from __future__ import annotations

import logging
from typing import Any

from learner.game import CoverageGame
from scenarios import ScenarioError

log = logging.getLogger(__name__)

# Joint configurations beyond this are not enumerated (the check is skipped, and says so).
SEARCH_LIMIT = 5_000_000


def solo_cover_cells(game: CoverageGame) -> list[tuple[int, int, int]]:
    """The cells ``(x, y, z)`` from which one UAV alone covers at least ``fb`` field points."""
    return [
        (int(c[0]), int(c[1]), int(c[2]))
        for c, n in zip(game.cells, game.f_list, strict=True)
        if n >= game.fb
    ]


def can_cover_with(game: CoverageGame, k: int) -> bool:
    """Whether ``k`` UAVs cover the field without overlap.

    Whether ``k`` UAVs in distinct cells cover ``fb`` field points with no overlap (on
    ``game.overlap_on``) among them; the other UAVs of the team are not counted (absent).

    Exhaustive with pruning: overlap-free FOVs are disjoint bit masks, and no branch is
    followed whose best possible total stays below ``fb``.
    """
    if k < 1:
        return False
    fbits, obits, fcount = game.field_bits, game.overlap_bits, game.f_list
    best = max(fcount)
    n = game.n_cells

    def rec(start: int, left: int, seen: int, total: int) -> bool:
        if total >= game.fb:
            return True  # the remaining UAVs may stay outside the field (or be absent)
        if left == 0 or total + left * best < game.fb:
            return False
        for c in range(start, n):
            if obits[c] & seen or not fbits[c]:
                continue
            if rec(c + 1, left - 1, seen | obits[c], total + fcount[c]):
                return True
        return False

    return rec(0, k, 0, 0)


def min_team_size(game: CoverageGame) -> int | None:
    """The fewest UAVs (1..m) that cover the field without overlap; None if even m cannot."""
    for k in range(1, game.m + 1):
        if can_cover_with(game, k):
            return k
    return None


def cover_check(game: CoverageGame, source: str) -> dict[str, Any]:
    """Brute force: can the team cover the field fully without overlap, and with fewer UAVs?

    Args:
        game: the scenario's discrete game.
        source: the scenario file or name, for the error message.

    Returns:
        ``{"cover_searched": False}`` when the joint space exceeds :data:`SEARCH_LIMIT`, else
        ``cover_searched`` True, ``cover_configurations`` (sets of m distinct cells that reach
        the goal), ``solo_cover_cells`` (cells ``[x, y, z]`` from which one UAV covers
        everything), ``solo_cover_configurations`` (the goal configurations in which one UAV
        covers everything), ``idle_uav_configurations`` (goal configurations in which at
        least one UAV covers no field point), ``min_team_size`` (fewest UAVs that cover the
        field without overlap) and ``fewer_uavs_can_cover`` (``min_team_size < m``).

    Raises:
        ScenarioError: on ``field.mask`` when no configuration of the m UAVs covers the field.
    """
    space = game.n_cells ** max(game.m - 1, 1)
    if space > SEARCH_LIMIT:
        return {"cover_searched": False}
    covers = game.full_cover_configurations()
    if not covers:
        raise ScenarioError(
            source,
            "field.mask",
            f"no configuration of the {game.m} UAVs covers the {game.n_points} field cells "
            f"fully (fb = {game.fb}) without overlap (on {game.overlap_on}); expected a "
            "coverable field",
        )
    solo = solo_cover_cells(game)
    solo_flat = {game.flat(c) for c in solo}
    smallest = min_team_size(game)
    return {
        "cover_searched": True,
        "cover_configurations": len(covers),
        "solo_cover_cells": [list(c) for c in solo],
        "solo_cover_configurations": sum(1 for cfg in covers if solo_flat.intersection(cfg)),
        "idle_uav_configurations": sum(
            1 for cfg in covers if any(game.f_list[c] == 0 for c in cfg)
        ),
        "min_team_size": smallest,
        "fewer_uavs_can_cover": smallest is not None and smallest < game.m,
    }


def cover_warning(cover: dict[str, Any], m: int, source: str) -> str | None:
    """The one-line warning for a field that fewer than the team's ``m`` UAVs cover, else None."""
    if not cover.get("fewer_uavs_can_cover"):
        return None
    k = cover["min_team_size"]
    solo = cover["solo_cover_cells"]
    where = f"; one UAV covers it all from {len(solo)} cells, e.g. {solo[0]}" if solo else ""
    return (
        f"{source}: field.mask: {k} UAV(s) suffice to cover the field without overlap (the "
        f"team has {m}){where}; the field does not need the whole team"
    )


def log_cover(cover: dict[str, Any], m: int, source: str) -> None:
    """Log the field check: one info line, and one warning line when fewer UAVs suffice."""
    if not cover.get("cover_searched"):
        log.info("field check skipped: the joint space exceeds %d configurations", SEARCH_LIMIT)
        return
    log.info(
        "field check: %d overlap-free full covers, %d solo cover cells, min team size %s",
        cover["cover_configurations"],
        len(cover["solo_cover_cells"]),
        cover["min_team_size"],
    )
    warning = cover_warning(cover, m, source)
    if warning is not None:
        log.warning(warning)
