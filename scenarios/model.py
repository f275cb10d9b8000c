"""The whole scenario: one frozen object holding every section of a run's parameters."""

from __future__ import annotations

from pydantic import Field

from scenarios.base import Section
from scenarios.control import Controller
from scenarios.game import FieldOfInterest, Fov, Grid, Uav
from scenarios.learning import Learner
from scenarios.run import Agents, Faults, Recording, Ros, Trial
from scenarios.sensing import Filter, Mocap
from scenarios.vehicle import Drone, Firmware, Link, Physics, World


class Scenario(Section):
    """A run's parameters. Build it with :func:`scenarios.load_scenario`, never by hand-parsing."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    seed: int = Field(0, ge=0)
    grid: Grid = Grid()
    field: FieldOfInterest
    fov: Fov = Fov()
    uavs: tuple[Uav, ...] = Field(min_length=1)
    learner: Learner = Learner()
    drone: Drone = Drone()
    firmware: Firmware = Firmware()
    physics: Physics = Physics()
    link: Link = Link()
    world: World = World()
    mocap: Mocap = Mocap()
    filter: Filter = Filter()
    controller: Controller = Controller()
    recording: Recording = Recording()
    trial: Trial = Trial()
    faults: Faults = Faults()
    agents: Agents = Agents()
    ros: Ros = Ros()

    def field_cells(self) -> tuple[tuple[int, int], ...]:
        """The field's cells as (x, y) grid indices, x east, y north, sorted by (x, y)."""
        ny = len(self.field.mask)
        cells = [
            (x, ny - 1 - r)
            for r, row in enumerate(self.field.mask)
            for x, ch in enumerate(row)
            if ch == "#"
        ]
        return tuple(sorted(cells))

    def uavs_by_rank(self) -> tuple[Uav, ...]:
        """The UAVs, highest rank (1) first."""
        return tuple(sorted(self.uavs, key=lambda u: u.rank))
