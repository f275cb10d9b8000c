"""The learner's section: CE-Q with FSR or RBF features, or the independent-learner baseline."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from scenarios.base import Section


class Learner(Section):
    """Learning settings.

    Paper values: alpha 0.1, gamma 0.9, epsilon 0.9 diminishing, r = 0.1, fb = all field points,
    at most 2000 steps per episode.
    """

    approx: Literal["fsr", "rbf", "rbf_paper", "baseline"] = "fsr"
    # "compiled": in-process runs step the team in the numba kernels (learner.compiled), the
    # same episodes as the agent objects; "agents": the agent objects and their messages.
    engine: Literal["compiled", "agents"] = "compiled"
    episodes: int = Field(300, ge=1)
    max_steps: int = Field(2000, ge=1)
    alpha: float = Field(0.1, gt=0, le=1)
    gamma: float = Field(0.9, ge=0, lt=1)
    epsilon_start: float = Field(0.9, ge=0, le=1)
    epsilon_decay: float = Field(0.98, gt=0, le=1)
    epsilon_min: float = Field(0.0, ge=0, le=1)
    reward: float = Field(0.1, gt=0)
    coverage_bound: int | None = Field(None, ge=1)
    overlap_on: Literal["field", "cells"] = "field"
    ce: Literal["uCE", "eCE", "rCE", "lCE"] = "uCE"
    ce_solver: Literal["auto", "highspy", "cvxpy", "osqp"] = "auto"
    backup: Literal["max", "ce"] = "max"
    rbf_centres: int = Field(8, ge=1)
    rbf_width: float = Field(2.0, gt=0)
    baseline_overlap_penalty: float = Field(0.01, ge=0)
    eval_starts: int = Field(200, ge=1)
    eval_max_steps: int = Field(100, ge=1)
