"""The ground station to drone command link: command rate, latency and packet loss.

The ground station (``LabWorld.send_command``) hands the link a fresh command; at each
command tick the link sends the freshest command of every drone that got one since the
last tick, as ARDroneLib sends an AT*PCMD packet. A packet is lost with probability
``loss_prob`` (per drone, from a seeded generator) and otherwise arrives ``latency_s`` later,
rounded to physics ticks. Take-off, land, emergency and reset are AT*REF packets, which
ARDroneLib repeats until acknowledged: they are delayed like the others but never lost.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from scenarios.vehicle import Link

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# AT*REF requests carried by the link (codes for Delivery.request).
REQUEST_NONE = 0
REQUEST_TAKEOFF = 1
REQUEST_LAND = 2
REQUEST_EMERGENCY = 3
REQUEST_RESET = 4


class Delivery(NamedTuple):
    """What arrives at the drones at one physics tick.

    Attributes:
        command: (n, 4) commands; rows where ``fresh`` is False are to be ignored.
        fresh: (n,) a command packet arrived for this drone.
        request: (n,) int8, one of the REQUEST_* codes (REQUEST_NONE for none).
    """

    command: FloatArray
    fresh: BoolArray
    request: NDArray[np.int8]


class CommandLink:
    """Latency and loss between the ground station and ``n`` drones."""

    def __init__(self, n: int, section: Link, physics_hz: int, rng: np.random.Generator) -> None:
        self.n = n
        self.loss_prob = section.loss_prob
        self.delay_ticks = round(section.latency_s * physics_hz)
        self._rng = rng
        self._pending_cmd = np.zeros((n, 4))
        self._pending_fresh = np.zeros(n, dtype=bool)
        self._pending_request = np.zeros(n, dtype=np.int8)
        self._no_command = np.zeros(n, dtype=bool)  # a request-only packet's (read-only)
        self._no_command.setflags(write=False)
        self._in_flight: deque[tuple[int, Delivery]] = deque()
        self._has_command = False
        self._has_request = False
        self.sent = 0
        self.lost = 0

    def offer_command(self, command: FloatArray, mask: BoolArray) -> None:
        """Queue (n, 4) commands for the drones in ``mask``; sent at the next command tick."""
        if mask.all():
            self._pending_cmd[:] = command
            self._pending_fresh[:] = True
        else:
            self._pending_cmd[mask] = command[mask]
            self._pending_fresh |= mask
        self._has_command = True

    def offer_request(self, request: int, mask: BoolArray) -> None:
        """Queue an AT*REF request for the drones in ``mask``; sent at the next physics tick."""
        self._pending_request[mask] = request
        self._has_request = True

    def transmit(self, tick: int, command_tick: bool) -> None:
        """Put this tick's packets on the wire (requests every tick, commands at command ticks)."""
        if not (self._has_request or (command_tick and self._has_command)):
            return
        # The pending arrays are replaced, never reused, so the packet can keep them.
        if command_tick:
            fresh = self._pending_fresh
            self._pending_fresh = np.zeros(self.n, dtype=bool)
            self._has_command = False
            self.sent += int(np.count_nonzero(fresh))
            if self.loss_prob > 0.0 and fresh.any():
                lost = fresh & (self._rng.random(self.n) < self.loss_prob)
                self.lost += int(np.count_nonzero(lost))
                fresh = fresh & ~lost
        else:
            fresh = self._no_command
        self._in_flight.append(
            (
                tick + self.delay_ticks,
                Delivery(self._pending_cmd.copy(), fresh, self._pending_request),
            )
        )
        self._pending_request = np.zeros(self.n, dtype=np.int8)
        self._has_request = False

    def receive(self, tick: int) -> Delivery | None:
        """Everything due by ``tick`` (later packets overwrite earlier ones), or None."""
        if not self._in_flight or self._in_flight[0][0] > tick:
            return None
        if len(self._in_flight) == 1 or self._in_flight[1][0] > tick:
            return self._in_flight.popleft()[1]  # the common case: one packet due
        cmd = np.zeros((self.n, 4))
        fresh = np.zeros(self.n, dtype=bool)
        request = np.zeros(self.n, dtype=np.int8)
        while self._in_flight and self._in_flight[0][0] <= tick:
            _, d = self._in_flight.popleft()
            cmd[d.fresh] = d.command[d.fresh]
            fresh |= d.fresh
            has = d.request != REQUEST_NONE
            request[has] = d.request[has]
        return Delivery(cmd, fresh, request)
