"""The discrete coverage game's sections: grid, field of interest, camera FOV, UAVs."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator

from scenarios.base import Section

PositiveFloat = Annotated[float, Field(gt=0)]


class Grid(Section):
    """The discrete 3-D space: ``nx`` x ``ny`` cells on the floor, ``nz`` altitude levels.

    Cell (i, j, k) has its centre at ``origin_m + ((i + 0.5) * cell_size_m, (j + 0.5) * cell_size_m)``
    and altitude ``(k + 1) * level_height_m`` (level k = 0 is the lowest flying level).
    """

    nx: int = Field(7, ge=1, le=64)
    ny: int = Field(7, ge=1, le=64)
    nz: int = Field(4, ge=1, le=32)
    cell_size_m: PositiveFloat = 1.0
    level_height_m: PositiveFloat = 1.0
    origin_m: tuple[float, float] = (0.0, 0.0)


class FieldOfInterest(Section):
    """The field as a readable mask: one string per row, north (largest y) first.

    ``#`` marks a field cell, ``.`` a cell outside the field. Row r of ``mask`` is grid row
    ``y = ny - 1 - r``; character c is ``x = c``.
    """

    mask: tuple[str, ...]

    @field_validator("mask")
    @classmethod
    def _chars(cls, rows: tuple[str, ...]) -> tuple[str, ...]:
        for r, row in enumerate(rows):
            bad = set(row) - {"#", "."}
            if bad:
                raise ValueError(
                    f"row {r} has {''.join(sorted(bad))!r}; expected only '#' (field) and '.'"
                )
        return rows


class Fov(Section):
    """The downward camera's square field of view: half-angles (theta_1, theta_2) in degrees."""

    half_angle_deg: tuple[float, float] = (30.0, 30.0)

    @field_validator("half_angle_deg")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0.0 < a < 89.0 for a in v):
            raise ValueError(f"expected half-angles in (0, 89) degrees, got {list(v)}")
        return v


class Uav(Section):
    """One UAV: its name (the mocap body and ROS namespace) and its rank (1 = highest)."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_]*$")
    rank: int = Field(ge=1)
    pad_m: tuple[float, float] | None = None
