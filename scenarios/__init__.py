"""Scenario files (TOML) and their typed, validated loading.

A scenario is the one source of a run's parameters::

    from scenarios import load_scenario
    s = load_scenario("lab_2drone")        # shipped name, or a path to a .toml file
    s.grid.nx, s.learner.alpha, s.field_cells()
"""

from scenarios.errors import InputError, ScenarioError
from scenarios.loading import (
    check_consistency,
    load_scenario,
    resolve_source,
    scenario_from_dict,
    shipped_names,
    to_toml,
    with_overrides,
)
from scenarios.model import Scenario

__all__ = [
    "InputError",
    "Scenario",
    "ScenarioError",
    "check_consistency",
    "load_scenario",
    "resolve_source",
    "scenario_from_dict",
    "shipped_names",
    "to_toml",
    "with_overrides",
]
