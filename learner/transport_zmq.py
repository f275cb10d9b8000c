"""The ZeroMQ transport: the :class:`learner.messaging.Transport` protocol over real sockets.

Each endpoint binds one PULL socket (``tcp://host:port`` or ``ipc://path``) and connects one
PUSH socket to every peer's PULL socket: ZeroMQ keeps the messages of one sender to one
receiver in order, which is what the protocol asks. A message travels as a multipart message
``[b"M" + seq + header, *arrays]`` from :func:`learner.messaging.to_frames` (a JSON header
and raw array frames; nothing is pickled), seq a per-link sequence number (drops repeats).

Heartbeats (``b"H" + name``) are sent every ``heartbeat_s`` by a background thread on its own
PUSH sockets (a ZeroMQ socket must stay in one thread). Anything received from a peer counts
as a sign of life; a receive that waits on a peer silent for ``dead_after_s`` raises
:class:`PeerDead`, so a killed agent process is detected whichever message it owed.

Fault injection (scenario ``[agents]``) applies only to links between agents, never to the
driver's link: each message sent to an agent is lost with probability ``loss_prob``, and every
message received from an agent becomes visible ``delay_s`` after it arrived. Heartbeats are
not subject to loss. Whether a message is lost is a pure function (:func:`loss_draw`) of the
loss seed and the message's identity: sender, receiver, data or request (NACK), kind, step,
its index among the sender's messages of that kind and step to that receiver, and the attempt
(0 the original, n the n-th repeat or request). So the n-th attempt of a given message is
lost or not whatever the timing, and how many requests a slow peer causes changes nothing
else: unless a round really times out, the same seed loses the same messages.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import zmq

from learner.messaging import Message, MessageError, MessageTimeout, from_frames, to_frames

log = logging.getLogger(__name__)

DATA = b"M"
BEAT = b"H"
NACK = b"R"
#: Default receive timeout (s) when a caller passes None.
DEFAULT_TIMEOUT_S = 30.0


class PeerDead(MessageError):  # noqa: N818 (a state of a peer, named as such)
    """A peer stopped sending heartbeats (its process died, or its host is gone)."""

    def __init__(self, receiver: str, peer: str, silent_s: float) -> None:
        self.peer = peer
        self.silent_s = silent_s
        super().__init__(f"{receiver}: agent {peer!r} is dead: no heartbeat for {silent_s:.2f} s")


@dataclass(frozen=True)
class LinkFaults:
    """Injected faults on the links to and from agents.

    Attributes:
        delay_s: extra latency of every message received from an agent (s).
        loss_prob: probability that a message sent to an agent is lost.
        exempt: endpoints whose links carry no faults (the driver).
        resend_after_s: a receiver still waiting for a message after this long asks its
            sender again (and again, as long as it waits); 0 = never. The request and the
            repeat can be lost too.
    """

    delay_s: float = 0.0
    loss_prob: float = 0.0
    exempt: frozenset[str] = frozenset()
    resend_after_s: float = 0.0


@dataclass(frozen=True)
class Liveness:
    """Heartbeat period and the silence after which a peer is declared dead (both s)."""

    heartbeat_s: float = 0.2
    dead_after_s: float = 2.0


class ZmqTransport:
    """One endpoint of the team's ZeroMQ network (an agent, or the driver).

    Create it with the address to bind, then :meth:`connect` the peers' addresses (known at
    once when ports are fixed, or learnt from the driver when they are ephemeral).

    Args:
        name: this endpoint's name (the UAV's name, or ``"driver"``).
        bind: ``tcp://HOST:PORT`` (port ``*`` for an ephemeral one) or ``ipc://PATH``.
        liveness: heartbeat settings.
        faults: injected delay and loss on links to and from agents.
        loss_seed: the seed of the loss draws (the scenario seed; see :func:`loss_draw`).
        context: a ZeroMQ context to share (default: the process's global instance).
    """

    def __init__(
        self,
        name: str,
        bind: str,
        *,
        liveness: Liveness = Liveness(),
        faults: LinkFaults = LinkFaults(),
        loss_seed: int = 0,
        context: zmq.Context | None = None,
    ) -> None:
        self._name = name
        self._ctx = context if context is not None else zmq.Context.instance()
        self.liveness = liveness
        self.faults = faults
        self.loss_seed = int(loss_seed)
        self._pull = self._ctx.socket(zmq.PULL)
        self._pull.setsockopt(zmq.LINGER, 0)
        self._pull.bind(bind)
        self.address = self._pull.getsockopt_string(zmq.LAST_ENDPOINT)
        self._push: dict[str, zmq.Socket] = {}
        self._addresses: dict[str, str] = {}
        self._inbox: dict[tuple[str, str, int], deque[tuple[float, Message]]] = {}
        self._last_seen: dict[str, float] = {}
        self.sent = 0
        self.lost = 0
        self.resent = 0
        self._seq: dict[str, int] = {}
        # What was sent on faulty links, for repeats: (to, kind, step) -> [[seq, frames,
        # repeats so far]], in the order sent (the index is the message's nth).
        self._cache: dict[tuple[str, str, int], list[list[Any]]] = {}
        # Messages sent per (to, kind, step): the next one's index (its identity for loss).
        self._nth: dict[tuple[str, str, int], int] = {}
        # Requests (NACKs) sent per (sender, kind, step): the next one's attempt number.
        self._asked: dict[tuple[str, str, int], int] = {}
        # Sequence numbers received per sender, with their step (to drop repeats).
        self._seen: dict[str, dict[bytes, int]] = {}
        self._beats = _Heartbeats(self._ctx, name, liveness.heartbeat_s)
        self._closed = False
        #: Monotonic time (s) after which a receive without its own timeout gives up: the end of
        #: the current decision round (None: :data:`DEFAULT_TIMEOUT_S` per receive).
        self.round_deadline: float | None = None

    @property
    def name(self) -> str:
        """This agent's name (its UAV's name)."""
        return self._name

    def configure(self, liveness: Liveness, faults: LinkFaults, loss_seed: int) -> None:
        """New heartbeat settings, faults and loss seed (an agent learns them at set-up)."""
        self.liveness = liveness
        self.faults = faults
        self.loss_seed = int(loss_seed)
        self._beats.period_s = liveness.heartbeat_s

    @property
    def peers(self) -> tuple[str, ...]:
        """The other agents' names."""
        return tuple(self._push)

    def connect(self, addresses: Mapping[str, str]) -> None:
        """Connect to peers (``name -> address``); this endpoint's own entry is ignored."""
        now = time.monotonic()
        for peer, address in addresses.items():
            if peer == self._name or peer in self._push:
                continue
            sock = self._ctx.socket(zmq.PUSH)
            sock.setsockopt(zmq.LINGER, 0)
            sock.connect(address)
            self._push[peer] = sock
            self._addresses[peer] = address
            # A peer is alive from the moment we know of it until it stays silent too long.
            self._last_seen.setdefault(peer, now)
        self._beats.connect(self._addresses)

    def send(self, to: str, msg: Message) -> None:
        """Deliver ``msg`` to the agent ``to`` (in order per sender and receiver)."""
        sock = self._push.get(to)
        if sock is None:
            raise MessageError(f"{self._name}: no peer {to!r} (peers: {self.peers})")
        self.sent += 1
        seq = self._seq.get(to, 0)
        self._seq[to] = seq + 1
        tag = seq.to_bytes(8, "little")
        frames = to_frames(msg)
        if to in self.faults.exempt:
            self._push_frames(to, [DATA + tag + frames[0], *frames[1:]])
            return
        key = (to, msg.kind, msg.step)
        nth = self._nth.get(key, 0)
        self._nth[key] = nth + 1
        if self.faults.resend_after_s > 0:
            self._cache.setdefault(key, []).append([tag, frames, 0])
        self._push_frames(
            to, [DATA + tag + frames[0], *frames[1:]], (False, msg.kind, msg.step, nth, 0)
        )

    def _push_frames(
        self, to: str, frames: list[bytes], ident: tuple[bool, str, int, int, int] | None = None
    ) -> None:
        """Send on the link to ``to``.

        ``ident`` (nack, kind, step, nth, attempt) identifies the message for its injected loss
        (None: a link without faults).
        """
        p = self.faults.loss_prob
        if ident is not None and p > 0:
            nack, kind, step, nth, attempt = ident
            if loss_draw(self.loss_seed, self._name, to, kind, step, nth, attempt, nack=nack) < p:
                self.lost += 1
                log.debug("%s: lost to %s: %s", self._name, to, ident)
                return
        try:
            self._push[to].send_multipart(frames, flags=zmq.NOBLOCK)
        except zmq.Again:
            # The peer's queue is full (it stopped reading): the message is lost, as on a wire.
            log.warning("%s: send to %s dropped (queue full)", self._name, to)

    def _ask_again(self, kind: str, sender: str, step: int) -> None:
        key = (sender, kind, step)
        attempt = self._asked.get(key, 0)
        self._asked[key] = attempt + 1
        log.debug("%s: NACK %d to %s for %s step %d", self._name, attempt, sender, kind, step)
        frames = [NACK + f"{self._name}\0{kind}\0{step}".encode()]
        self._push_frames(sender, frames, (True, kind, step, 0, attempt))

    def _repeat(self, frames: list[bytes]) -> None:
        """A peer asks again for (kind, step): repeat what was sent to it under that key."""
        to, kind, step_text = frames[0][1:].decode().split("\0")
        step = int(step_text)
        cached = self._cache.get((to, kind, step), ())
        log.debug("%s: NACK from %s for %s step %d: %d cached", self._name, to, kind, step,
                  len(cached))  # fmt: skip
        for nth, entry in enumerate(cached):
            tag, sent, repeats = entry
            entry[2] = repeats + 1
            self.resent += 1
            ident = (False, kind, step, nth, repeats + 1)
            self._push_frames(to, [DATA + tag + sent[0], *sent[1:]], ident)

    def broadcast(self, msg: Message) -> None:
        """Deliver ``msg`` to every peer."""
        for peer in self._push:
            self.send(peer, msg)

    def broadcast_to(self, peers: Iterable[str], msg: Message) -> None:
        """Send ``msg`` to each of ``peers``."""
        for peer in peers:
            self.send(peer, msg)

    def _drain(self) -> None:
        """Take every frame waiting on the socket into the inbox (non-blocking)."""
        while True:
            try:
                frames = self._pull.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                return
            now = time.monotonic()
            head = frames[0]
            kind = head[:1]
            if kind == BEAT:
                self._last_seen[head[1:].decode()] = now
                continue
            if kind == NACK:
                self._last_seen[head[1:].decode().split("\0", 1)[0]] = now
                self._repeat(frames)
                continue
            if kind != DATA:
                log.warning("%s: frame of unknown type %r ignored", self._name, head[:8])
                continue
            tag = head[1:9]
            msg = from_frames([head[9:], *frames[1:]])
            self._last_seen[msg.sender] = now
            if msg.sender not in self.faults.exempt:
                seen = self._seen.setdefault(msg.sender, {})
                if tag in seen:
                    continue  # a repeat of what already arrived
                seen[tag] = msg.step
            delay = 0.0 if msg.sender in self.faults.exempt else self.faults.delay_s
            key = (msg.kind, msg.sender, msg.step)
            self._inbox.setdefault(key, deque()).append((now + delay, msg))

    def _take(self, key: tuple[str, str, int], now: float) -> Message | float | None:
        """The visible message for ``key``, or when the next one becomes visible, or None."""
        q = self._inbox.get(key)
        if not q:
            return None
        visible_at, msg = q[0]
        if visible_at > now:
            return visible_at
        q.popleft()
        if not q:
            del self._inbox[key]
        return msg

    def check_alive(self, peer: str) -> None:
        """Raise :class:`PeerDead` if ``peer`` has been silent longer than ``dead_after_s``."""
        self._drain()
        seen = self._last_seen.get(peer)
        if seen is None:
            return
        silent = time.monotonic() - seen
        if silent > self.liveness.dead_after_s:
            raise PeerDead(self._name, peer, silent)

    def dead_peers(self) -> dict[str, float]:
        """The peers silent longer than ``dead_after_s`` now, with their silence (s)."""
        self._drain()
        now = time.monotonic()
        limit = self.liveness.dead_after_s
        return {p: now - t for p, t in self._last_seen.items() if now - t > limit}

    def receive(self, kind: str, sender: str, step: int, timeout: float | None = None) -> Message:
        """Wait for the message of ``kind`` from ``sender`` for ``step``.

        Raises :class:`MessageTimeout` after ``timeout`` seconds, :class:`PeerDead` as soon as
        ``sender`` has been silent (no heartbeat) for ``dead_after_s``.
        """
        now = time.monotonic()
        if timeout is not None:
            wait_s = timeout
        elif self.round_deadline is not None:
            wait_s = max(0.0, self.round_deadline - now)
        else:
            wait_s = DEFAULT_TIMEOUT_S
        deadline = now + wait_s
        key = (kind, sender, step)
        poll_s = min(self.liveness.heartbeat_s, self.liveness.dead_after_s / 4)
        retry_s = self.faults.resend_after_s if sender not in self.faults.exempt else 0.0
        if retry_s > 0:
            poll_s = min(poll_s, retry_s)
        ask_at = now + retry_s
        while True:
            self._drain()
            now = time.monotonic()
            got = self._take(key, now)
            if isinstance(got, Message):
                return got
            if retry_s > 0 and got is None and now >= ask_at and sender in self._push:
                self._ask_again(kind, sender, step)
                ask_at = now + retry_s
            if (
                sender in self._last_seen
                and now - self._last_seen[sender] > self.liveness.dead_after_s
            ):
                raise PeerDead(self._name, sender, now - self._last_seen[sender])
            if now >= deadline:
                raise MessageTimeout(
                    f"{self._name}: no {kind!r} message from {sender!r} for step {step} "
                    f"within {wait_s:.3g} s"
                )
            until = min(deadline, now + poll_s, got if isinstance(got, float) else deadline)
            self._pull.poll(max(0, int(np.ceil((until - now) * 1000))))

    def discard_before(self, step: int, senders: Iterable[str] | None = None) -> int:
        """Forget messages of steps before ``step``; returns their count.

        Forget messages of steps before ``step`` (late ones after a fallback) from
        ``senders`` (default: every peer), and what was kept for repeats; their count.
        """
        self._drain()
        keep = None if senders is None else set(senders)
        stale = [k for k in self._inbox if k[2] < step and (keep is None or k[1] in keep)]
        n = sum(len(self._inbox[k]) for k in stale)
        for k in stale:
            del self._inbox[k]
        for kept in (self._cache, self._nth, self._asked):
            for k in [k for k in kept if k[2] < step and (keep is None or k[0] in keep)]:
                del kept[k]
        for sender, seen in self._seen.items():
            if keep is None or sender in keep:
                for tag in [t for t, st in seen.items() if st < step]:
                    del seen[tag]
        return n

    def close(self) -> None:
        """Release the transport's resources."""
        if self._closed:
            return
        self._closed = True
        self._beats.stop()
        for sock in self._push.values():
            sock.close(linger=0)
        self._pull.close(linger=0)

    def __enter__(self) -> ZmqTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Heartbeats:
    """A thread that sends ``[b"H", name]`` to every peer every ``period_s`` on its own sockets."""

    def __init__(self, ctx: zmq.Context, name: str, period_s: float) -> None:
        self._ctx = ctx
        self._name = name.encode()
        self.period_s = period_s
        self._wanted: dict[str, str] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"heartbeat-{name}", daemon=True)
        self._thread.start()

    def connect(self, addresses: Mapping[str, str]) -> None:
        with self._lock:
            self._wanted.update(addresses)

    def _run(self) -> None:
        socks: dict[str, zmq.Socket] = {}
        try:
            while not self._stop.is_set():
                with self._lock:
                    wanted = dict(self._wanted)
                for peer, address in wanted.items():
                    if peer not in socks:
                        sock = self._ctx.socket(zmq.PUSH)
                        sock.setsockopt(zmq.LINGER, 0)
                        sock.setsockopt(zmq.SNDHWM, 4)
                        sock.connect(address)
                        socks[peer] = sock
                    with contextlib.suppress(zmq.Again):
                        socks[peer].send(BEAT + self._name, flags=zmq.NOBLOCK)
                self._stop.wait(self.period_s)
        except zmq.ContextTerminated:
            pass
        finally:
            for sock in socks.values():
                sock.close(linger=0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def loss_draw(
    seed: int,
    sender: str,
    receiver: str,
    kind: str,
    step: int,
    nth: int,
    attempt: int,
    *,
    nack: bool = False,
) -> float:
    """The uniform draw in [0, 1) that decides whether one attempt of a message is lost.

    A counter-based draw: a hash (BLAKE2b, 64 bits) of the seed and the message's identity,
    so it depends on nothing else (not on timing, nor on how many other messages were sent).

    Args:
        seed: the loss seed (the scenario seed).
        sender: the link's sending endpoint (for a request: the one asking).
        receiver: the link's receiving endpoint (for a request: the one asked).
        kind: the message's kind.
        step: the message's discrete step.
        nth: its index among the sender's messages of ``kind`` and ``step`` to ``receiver``.
        attempt: 0 the original, n the n-th repeat (for a request: the n-th request, from 0).
        nack: a request to send again (NACK), not the data.
    """
    frame = "R" if nack else "M"
    ident = f"{seed}\0{sender}\0{receiver}\0{frame}\0{kind}\0{step}\0{nth}\0{attempt}"
    digest = hashlib.blake2b(ident.encode(), digest_size=8, person=b"testbed-loss").digest()
    return (int.from_bytes(digest, "little") >> 11) * 2.0**-53


def endpoint_address(transport: str, host: str, port: int, ipc_dir: str, name: str) -> str:
    """The address an endpoint binds: ``tcp://host:port`` (``*`` when port is 0) or ipc."""
    if transport == "ipc":
        return f"ipc://{ipc_dir}/{name}.ipc"
    return f"tcp://{host}:{port if port else '*'}"


__all__ = [
    "LinkFaults",
    "Liveness",
    "PeerDead",
    "ZmqTransport",
    "endpoint_address",
    "loss_draw",
]
