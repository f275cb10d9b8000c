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
# CommandLink.next_due with nothing in flight: later than any tick.
NEVER = 1 << 62


class Delivery(NamedTuple):
    """What arrives at the drones at one physics tick.

    Attributes:
        command: (n, 4) commands; rows where ``fresh`` is False are to be ignored.
        fresh: (n,) a command packet arrived for this drone.
        request: (n,) int8, one of the REQUEST_* codes (REQUEST_NONE for none).
        all_fresh: every drone got a command packet (``fresh.all()``, known without it).
        any_request: some drone got a request (``request.any()``, known without it).
    """

    command: FloatArray
    fresh: BoolArray
    request: NDArray[np.int8]
    all_fresh: bool = False
    any_request: bool = True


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
        self._no_request = np.zeros(n, dtype=np.int8)  # a command-only packet's (read-only)
        self._no_request.setflags(write=False)
        self._in_flight: deque[tuple[int, Delivery]] = deque()
        #: Something to send: a command waiting for the next command tick, a request (the
        #: world calls :meth:`transmit` only then: most ticks have nothing to do).
        self.has_command = False
        self.has_request = False
        #: The tick the first packet in flight arrives at (:meth:`receive` has work from it).
        self.next_due = NEVER
        self.sent = 0
        self.lost = 0

    def offer_command(self, command: FloatArray, mask: BoolArray | None = None) -> None:
        """Queue (n, 4) commands for the drones in ``mask`` (None: all); sent at the next command tick.

        The commands are copied: the caller may reuse its array.
        """
        if mask is None or mask.all():
            self._pending_cmd[:] = command
            self._pending_fresh[:] = True
        else:
            self._pending_cmd[mask] = command[mask]
            self._pending_fresh |= mask
        self.has_command = True

    def offer_request(self, request: int, mask: BoolArray) -> None:
        """Queue an AT*REF request for the drones in ``mask``; sent at the next physics tick."""
        self._pending_request[mask] = request
        self.has_request = True

    def transmit(self, tick: int, command_tick: bool) -> None:
        """Put this tick's packets on the wire (requests every tick, commands at command ticks)."""
        if not (self.has_request or (command_tick and self.has_command)):
            return
        # The pending arrays are replaced, never reused, so the packet can keep them.
        if command_tick:
            fresh = self._pending_fresh
            self._pending_fresh = np.zeros(self.n, dtype=bool)
            self.has_command = False
            count = int(np.count_nonzero(fresh))
            self.sent += count
            if self.loss_prob > 0.0 and count:
                lost = fresh & (self._rng.random(self.n) < self.loss_prob)
                n_lost = int(np.count_nonzero(lost))
                self.lost += n_lost
                if n_lost:
                    fresh = fresh & ~lost
                    count -= n_lost
        else:
            fresh = self._no_command
            count = 0
        due = tick + self.delay_ticks
        if self.has_request:
            request = self._pending_request
            self._pending_request = np.zeros(self.n, dtype=np.int8)
        else:
            request = self._no_request
        packet = Delivery(
            self._pending_cmd.copy(), fresh, request, count == self.n, self.has_request
        )
        self._in_flight.append((due, packet))
        self.next_due = min(self.next_due, due)
        self.has_request = False

    def receive(self, tick: int) -> Delivery | None:
        """Everything due by ``tick`` (later packets overwrite earlier ones), or None."""
        flight = self._in_flight
        if not flight or flight[0][0] > tick:
            return None
        if len(flight) == 1 or flight[1][0] > tick:
            out = flight.popleft()[1]  # the common case: one packet due
        else:
            cmd = np.zeros((self.n, 4))
            fresh = np.zeros(self.n, dtype=bool)
            request = np.zeros(self.n, dtype=np.int8)
            while flight and flight[0][0] <= tick:
                _, d = flight.popleft()
                cmd[d.fresh] = d.command[d.fresh]
                fresh |= d.fresh
                has = d.request != REQUEST_NONE
                request[has] = d.request[has]
            out = Delivery(cmd, fresh, request, bool(fresh.all()), bool(request.any()))
        # Packets leave in order of their due ticks (one latency for all).
        self.next_due = flight[0][0] if flight else NEVER
        return out
