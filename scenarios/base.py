"""Shared base for the scenario sections: frozen, strict, unknown keys refused."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A frozen scenario section.

    Unknown keys are errors, values are not coerced from strings, and every float is finite
    (TOML's ``inf`` and ``nan`` are refused).
    """

    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, validate_default=True, allow_inf_nan=False
    )
