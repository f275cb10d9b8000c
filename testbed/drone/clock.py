"""A multi-rate clock: every loop of the testbed ticks at an integer divisor of the physics rate.

API::

    clock = MultiRateClock.from_scenario(scenario)      # physics, firmware, command, control, mocap, ground_truth
    clock = MultiRateClock(240, {"control": 48})       # or by hand; 50 Hz would raise RateError
    clock.divisor("control") -> int                     # physics ticks per control tick (5)
    clock.is_tick("control", tick) -> bool              # tick = physics ticks since t = 0
    clock.dt_s("control") -> float                      # 1 / 48 s
    clock.time_s(tick) -> float                         # tick / physics rate, seconds

Tick 0 is a tick of every rate, so every loop runs at t = 0. Every event therefore happens
at its loop's exact time (no jitter); a lab's rates (mocap 100 Hz, control 50 Hz, firmware
200 Hz) need a physics rate they all divide, which is why ``lab_2drone`` runs at 400 Hz.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from scenarios import InputError, Scenario


class RateError(InputError):
    """A loop rate that is not a positive integer divisor of the physics rate."""


def _check_rate(name: str, rate_hz: int, physics_hz: int) -> int:
    if not isinstance(rate_hz, int) or isinstance(rate_hz, bool) or rate_hz <= 0:
        raise RateError(f"{name}: {rate_hz!r} Hz; expected a positive whole number of Hz")
    if rate_hz > physics_hz or physics_hz % rate_hz:
        divisors = [d for d in range(1, physics_hz + 1) if physics_hz % d == 0 and d >= 10]
        raise RateError(
            f"{name}: {rate_hz} Hz does not divide the physics rate {physics_hz} Hz "
            f"(physics.rate_hz); expected one of {divisors}"
        )
    return physics_hz // rate_hz


@dataclass(frozen=True)
class MultiRateClock:
    """Loop rates as integer divisors of ``physics_hz`` (checked on construction)."""

    physics_hz: int
    rates_hz: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.physics_hz, int) or self.physics_hz <= 0:
            raise RateError(f"physics.rate_hz: {self.physics_hz!r}; expected a positive integer")
        divisors = {
            name: _check_rate(name, rate, self.physics_hz) for name, rate in self.rates_hz.items()
        }
        divisors["physics"] = 1
        object.__setattr__(self, "rates_hz", MappingProxyType(dict(self.rates_hz)))
        object.__setattr__(self, "_divisors", MappingProxyType(divisors))

    @classmethod
    def from_scenario(cls, s: Scenario) -> MultiRateClock:
        """The testbed's loops: firmware, command link, control, mocap and ground-truth recording."""
        return cls(
            s.physics.rate_hz,
            {
                "firmware": s.firmware.rate_hz,
                "command": s.link.command_hz,
                "control": s.controller.rate_hz,
                "mocap": s.mocap.rate_hz,
                "ground_truth": s.recording.ground_truth_hz,
            },
        )

    def with_rate(self, name: str, rate_hz: int) -> MultiRateClock:
        """A copy with one more (or a changed) loop."""
        return MultiRateClock(self.physics_hz, {**self.rates_hz, name: rate_hz})

    def divisor(self, name: str) -> int:
        """Physics ticks per tick of loop ``name``."""
        try:
            # _divisors is set in __post_init__ (not a field: not compared, not in repr).
            return self._divisors[name]  # type: ignore[attr-defined]
        except KeyError:
            known = ", ".join(self._divisors)  # type: ignore[attr-defined]
            raise KeyError(f"no loop {name!r} on this clock; loops: {known}") from None

    def is_tick(self, name: str, tick: int) -> bool:
        """Whether physics tick ``tick`` is also a tick of loop ``name``."""
        return tick % self.divisor(name) == 0

    def dt_s(self, name: str = "physics") -> float:
        """The period of loop ``name`` in seconds."""
        return self.divisor(name) / self.physics_hz

    def time_s(self, tick: int) -> float:
        """Simulation time of physics tick ``tick`` in seconds."""
        return tick / self.physics_hz
