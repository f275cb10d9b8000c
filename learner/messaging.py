"""How the CE-Q agents talk: typed, serialisable messages behind a small transport protocol.

Agents learn only from what they receive through a :class:`Transport`. The agent code never
knows which transport it has: :class:`InProcessHub` delivers in memory (one process, agents
stepped in phases by a driver), and a ZeroMQ transport (:mod:`learner.transport_zmq`) implements the same protocol
with each agent in its own process.

A :class:`Message` is plain data: a ``kind`` (one of :data:`KINDS`), the ``sender`` (the UAV's
name), the discrete ``step`` it belongs to, and a ``payload`` mapping strings to numpy arrays,
ints, floats, bools or strings. :func:`to_frames` / :func:`from_frames` turn a message into a
list of ``bytes`` frames (a JSON header, then one raw frame per array) and back, which is what
a multipart ZeroMQ message carries; nothing is pickled.

Protocol of one discrete step (see :mod:`learner.agents`), every message with the step index:

====================  ==========================================================  =============
kind                  payload                                                     sent by
====================  ==========================================================  =============
``state``             ``cell``: int64 (3,) the sender's cell (x, y, z)              every agent
``q``                 ``q``: float64 (6**m,) the sender's Q(S, .) at the joint      CE-Q agents
                      state, joint actions in team order (see :mod:`learner.game`)
``theta``             ``theta``: float64 array, the sender's parameters           on request
``action``            ``action``: int, the sender's own action; ``joint``: int,     every agent,
                      the joint action it agreed (-1 if none); ``rank``: int        in rank order
``reward``            ``reward``: float, what the sender observed                  optional
``hello``/``bye``     anything plain                                                transports
====================  ==========================================================  =============

A transport must deliver the messages of one sender to one receiver in the order sent. A
sender hands over its payload: it must not mutate a sent array afterwards (the in-process
transport passes references; send ``theta.copy()``, not ``theta``). A
receiver asks for a message by (kind, sender, step); messages of other kinds, senders or steps
that arrive meanwhile are kept for later asks.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

KINDS = ("state", "q", "theta", "action", "reward", "hello", "bye")

Plain = int | float | bool | str | np.ndarray


class MessageError(RuntimeError):
    """A message that is malformed, or a protocol violation between agents."""


class MessageTimeout(MessageError):  # noqa: N818 (a timeout, named as such)
    """The message asked for did not arrive in time (in-process: it was not sent yet)."""


@dataclass(slots=True)
class Message:
    """One message between agents. ``payload`` holds only plain values (see module doc)."""

    kind: str
    sender: str
    step: int
    payload: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise MessageError(f"unknown message kind {self.kind!r}; expected one of {KINDS}")


def _check_plain(key: str, value: Any) -> None:
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf" or value.dtype.byteorder == ">":
            raise MessageError(f"payload {key!r}: array dtype {value.dtype} is not plain")
        return
    if not isinstance(value, bool | int | float | str | np.integer | np.floating):
        raise MessageError(f"payload {key!r}: {type(value).__name__} is not a plain value")


def to_frames(msg: Message) -> list[bytes]:
    """Serialise: frame 0 is a UTF-8 JSON header, then one raw frame per array (C order)."""
    header: dict[str, Any] = {"kind": msg.kind, "sender": msg.sender, "step": int(msg.step)}
    scalars: dict[str, Any] = {}
    arrays: list[dict[str, Any]] = []
    frames: list[bytes] = []
    for key, value in msg.payload.items():
        _check_plain(key, value)
        if isinstance(value, np.ndarray):
            arr = np.ascontiguousarray(value)
            arrays.append({"key": key, "dtype": arr.dtype.str, "shape": list(arr.shape)})
            frames.append(arr.tobytes())
        elif isinstance(value, np.integer):
            scalars[key] = int(value)
        elif isinstance(value, np.floating):
            scalars[key] = float(value)
        else:
            scalars[key] = value
    header["scalars"] = scalars
    header["arrays"] = arrays
    return [json.dumps(header, separators=(",", ":")).encode(), *frames]


def from_frames(frames: Iterable[bytes]) -> Message:
    """The inverse of :func:`to_frames`; refuses malformed input with :class:`MessageError`."""
    parts = list(frames)
    if not parts:
        raise MessageError("empty message")
    try:
        header = json.loads(parts[0].decode())
        payload: dict[str, Any] = dict(header["scalars"])
        specs = header["arrays"]
        if len(specs) != len(parts) - 1:
            raise MessageError(f"{len(specs)} arrays announced, {len(parts) - 1} frames sent")
        for spec, raw in zip(specs, parts[1:], strict=True):
            arr = np.frombuffer(raw, dtype=np.dtype(spec["dtype"])).reshape(spec["shape"])
            payload[spec["key"]] = arr.copy()
        return Message(header["kind"], header["sender"], int(header["step"]), payload)
    except (KeyError, ValueError, TypeError) as exc:
        raise MessageError(f"malformed message: {exc}") from None


@runtime_checkable
class Transport(Protocol):
    """One agent's end of the team's message network."""

    @property
    def name(self) -> str:
        """This agent's name (its UAV's name)."""
        ...

    @property
    def peers(self) -> tuple[str, ...]:
        """The other agents' names."""
        ...

    def send(self, to: str, msg: Message) -> None:
        """Deliver ``msg`` to the agent ``to`` (in order per sender and receiver)."""
        ...

    def broadcast(self, msg: Message) -> None:
        """Deliver ``msg`` to every peer."""
        ...

    def receive(self, kind: str, sender: str, step: int, timeout: float | None = None) -> Message:
        """The message of ``kind`` from ``sender`` for ``step``.

        :class:`MessageTimeout` if it does not arrive within ``timeout`` seconds (None: the
        transport's default).
        """
        ...

    def close(self) -> None:
        """Release the transport's resources."""
        ...


class InProcessHub:
    """In-memory delivery between the agents of one process.

    ``hub.endpoint(name)`` gives each agent its :class:`InProcessTransport`. Messages are
    passed by reference, so a sender must not mutate an array after sending it (send a copy
    of anything it keeps changing, such as theta), and a receive of a message that was not sent yet fails at once with
    :class:`MessageTimeout`: in one thread, waiting could never succeed, so the driver must
    step the agents in phase order (every send of a phase before the receives of the next).

    ``count`` counts messages sent (deliveries); ``frames`` > 0 serialises every message
    through :func:`to_frames`/:func:`from_frames` on the way, as a network would (for tests).
    """

    def __init__(self, names: Iterable[str], *, serialise: bool = False) -> None:
        self.names = tuple(names)
        if len(set(self.names)) != len(self.names):
            raise MessageError(f"duplicate agent names in {self.names}")
        self.serialise = serialise
        self.count = 0
        self._boxes: dict[str, dict[tuple[str, str, int], Message | list[Message]]] = {
            n: {} for n in self.names
        }

    def endpoint(self, name: str) -> InProcessTransport:
        """The transport of agent ``name``."""
        if name not in self._boxes:
            raise MessageError(f"no agent {name!r} in this hub ({self.names})")
        return InProcessTransport(self, name)

    def deliver(self, to: str, msg: Message) -> None:
        """Put ``msg`` in the box of agent ``to`` (serialised and back when ``serialise``)."""
        box = self._boxes.get(to)
        if box is None:
            raise MessageError(f"no agent {to!r} in this hub ({self.names})")
        if self.serialise:
            msg = from_frames(to_frames(msg))
        key = (msg.kind, msg.sender, msg.step)
        prev = box.get(key)
        if prev is None:
            box[key] = msg
        elif isinstance(prev, list):
            prev.append(msg)
        else:
            box[key] = [prev, msg]
        self.count += 1

    def take(self, to: str, kind: str, sender: str, step: int) -> Message:
        """Take the message of ``kind`` from ``sender`` for ``step`` out of the box of ``to``."""
        box = self._boxes[to]
        key = (kind, sender, step)
        got = box.pop(key, None)
        if got is None:
            raise MessageTimeout(
                f"{to}: no {kind!r} message from {sender!r} for step {step} (not sent yet)"
            )
        if isinstance(got, list):
            msg = got.pop(0)
            box[key] = got if len(got) > 1 else got[0]
            return msg
        return got

    def pending(self, to: str) -> int:
        """Messages waiting for ``to`` (a clean protocol leaves none behind)."""
        return sum(len(v) if isinstance(v, list) else 1 for v in self._boxes[to].values())

    def clear(self) -> None:
        """Empty every box."""
        for box in self._boxes.values():
            box.clear()


class InProcessTransport:
    """An agent's end of an :class:`InProcessHub`."""

    __slots__ = ("_box", "_hub", "_name", "_peers")

    def __init__(self, hub: InProcessHub, name: str) -> None:
        self._hub = hub
        self._name = name
        self._peers = tuple(n for n in hub.names if n != name)
        self._box = hub._boxes[name]

    @property
    def name(self) -> str:
        """This agent's name (its UAV's name)."""
        return self._name

    @property
    def peers(self) -> tuple[str, ...]:
        """The other agents' names."""
        return self._peers

    def send(self, to: str, msg: Message) -> None:
        """Deliver ``msg`` to the agent ``to`` (in order per sender and receiver)."""
        self._hub.deliver(to, msg)

    def broadcast(self, msg: Message) -> None:
        """Deliver ``msg`` to every peer."""
        for peer in self._peers:
            self._hub.deliver(peer, msg)

    def receive(self, kind: str, sender: str, step: int, timeout: float | None = None) -> Message:
        # The common case (one message under its key) straight from the own box; the rest
        # (not sent yet, or several under one key) as InProcessHub.take does it.
        """The message of ``kind`` from ``sender`` for ``step``."""
        got = self._box.get((kind, sender, step))
        if got is None or isinstance(got, list):
            return self._hub.take(self._name, kind, sender, step)
        del self._box[(kind, sender, step)]
        return got

    def close(self) -> None:
        """Release the transport's resources."""
        pass


def wait_all(
    transport: Transport,
    kind: str,
    senders: Iterable[str],
    step: int,
    timeout: float | None = None,
) -> dict[str, Message]:
    """Receive one ``kind`` message for ``step`` from each of ``senders``, with one deadline."""
    out: dict[str, Message] = {}
    deadline = None if timeout is None else time.monotonic() + timeout
    for s in senders:
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        out[s] = transport.receive(kind, s, step, left)
    return out


def make_message(kind: str, sender: str, step: int, **payload: Plain) -> Message:
    """A message with its payload checked for plain values."""
    for k, v in payload.items():
        _check_plain(k, v)
    return Message(kind, sender, step, dict(payload))


__all__ = [
    "KINDS",
    "InProcessHub",
    "InProcessTransport",
    "Message",
    "MessageError",
    "MessageTimeout",
    "Transport",
    "from_frames",
    "make_message",
    "to_frames",
    "wait_all",
]
