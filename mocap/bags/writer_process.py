"""A bag written by a separate writer process, as a lab records with ``rosbag record``.

:class:`ProcessBagWriter` has :class:`mocap.bags.bagfile.BagWriter`'s interface; the recording
process only serialises each message (``write``) or takes its bytes (``write_raw``), and
hands them over in batches to a child process (:mod:`mocap.bags.writer_child`) that owns the real
``BagWriter`` (with the definitions of the project's typestore, :func:`mocap.bags.messages.typestore`,
of the types written) and writes them::

    with ProcessBagWriter(path, "mcap") as bag:         # opened; closed readable on exit
        bag.write_raw("/ardrone1/cmd_vel", "geometry_msgs/msg/Twist", stamp_ns, data)
    bag.counts                                        # messages handed over, per topic

The bag holds the same messages (topics, types, stamps, bytes, order) as the in-process
writer given the same calls. ``open`` does the in-process writer's checks of the path (so a
bad folder fails there, the same way) and starts the child, which imports while the caller
goes on (``open`` blocks about as long as starting a process takes). Whatever fails in the
child (disk full) is raised in the parent, as the in-process writer's exception type and
message, at the next batch handed over or at ``close``; ``close`` flushes and waits for the
child. The child ignores SIGINT and SIGTERM (and runs in its own session, out of the
terminal's reach) and ends when the parent's end of the connection closes: after ``close``,
or when the parent dies, even by SIGKILL; it then closes the bag, which stays readable,
holding everything handed over up to the last batch sent.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import pickle
import select
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.typesys.store import Typestore

from mocap.bags import messages as msgs
from mocap.bags import writer_child as bag_child
from mocap.bags.bagfile import (
    BagFormat,
    check_format,
    header_first_only,
    nested_types,
    serialize_message,
)
from scenarios import InputError
from scenarios.stop_signals import signals_deferred

log = logging.getLogger(__name__)

# Messages per batch handed to the child. A trial records ~560 messages per simulated
# second (~180 kB). Each batch wakes the child, which then writes it with cold caches: in
# the lab_2drone trial at 40x the child spends 6 ms of CPU per simulated second with 4096,
# 7.5 with 1024 (and 1024 spent 0.08 ms per simulated second in the parent's sends against
# 0.2 to 0.8 for 256). A parent killed hard loses at most the last seven simulated seconds
# (~0.2 s of wall time at 40x; FLUSH_AFTER_S bounds it at slower runs).
BATCH_MESSAGES = 4096
# ... or after this long (wall time) since the last hand-over, whichever comes first: a slow
# run (a GUI trial in real time records ~530 messages a second) still hands over twice a
# second, so a parent killed hard loses at most about this much.
FLUSH_AFTER_S = 0.5
# The connection's send buffer: the kernel holds this much for the writer process while it
# starts (0.3 s of imports) or waits for a core, so that the recording process does not
# block on a full socket (the default 208 kB is half a second of a 40x trial). Linux caps it
# at net.core.wmem_max.
SEND_BUFFER_BYTES = 4 << 20
# How long close() waits for the child to write what it was sent and close the bag.
CLOSE_TIMEOUT_S = 120.0


def _grow_send_buffer(conn: Connection) -> None:
    """Ask for a :data:`SEND_BUFFER_BYTES` send buffer on the socket under ``conn``."""
    try:
        with socket.fromfd(conn.fileno(), socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
    except OSError as exc:  # a platform without it: the default buffer still works
        log.debug("send buffer left as it is: %s", exc)


class BagWriterProcessError(RuntimeError):
    """The writer process ended without an answer (it crashed or was killed)."""


class ProcessBagWriter:
    """A streaming bag writer whose bag is written by a child process (see the module doc).

    Args:
        path: the bag (a ROS 1 ``.bag`` file or a ROS 2 bag folder); must not exist yet.
        fmt: ``mcap``, ``sqlite3`` or ``ros1``.
        typestore: must be the project's (:func:`mocap.bags.messages.typestore`), the one the child
            registers; None means that one.
        batch_messages: messages per batch handed over.
    """

    def __init__(
        self,
        path: Path,
        fmt: BagFormat,
        typestore: Typestore | None = None,
        *,
        batch_messages: int = BATCH_MESSAGES,
    ) -> None:
        if typestore is not None and typestore is not msgs.typestore():
            raise ValueError(
                "ProcessBagWriter writes with the project's typestore (mocap.bags.messages.typestore());"
                " use mocap.bags.bagfile.BagWriter for another"
            )
        if batch_messages < 1:
            raise ValueError(f"batch_messages {batch_messages}: expected at least 1")
        self.path = Path(path)
        self.format = check_format(fmt, str(path))
        self.typestore = msgs.typestore()
        self.batch_messages = int(batch_messages)
        # topic -> [tid, msgtype, seq_prefix]; counts per tid in _counts.
        self._topics: dict[str, tuple[int, str, bool]] = {}
        self._names: list[str] = []
        self._counts: list[int] = []
        # New topics since the last batch: (tid, topic, msgtype, definitions not sent yet).
        self._new: list[tuple[int, str, str, dict[str, Any]]] = []
        self._defined: set[str] = set()  # message types whose definitions the child has
        # Items: (tid, stamp_ns, bytes) or a group (kind, tids, payload); _pending messages.
        self._buf: list[tuple[Any, ...]] = []
        self._pending = 0
        self._flush_at = math.inf  # set at open, then at every hand-over
        self._groups: dict[tuple[tuple[str, ...], str], tuple[int, ...]] = {}
        self._conn: Connection | None = None
        self._readable: select.poll | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._error: BaseException | None = None  # the child's, until raised
        self._raised = False
        self._closing = False
        self.open_s = 0.0  # wall time open() blocked, seconds
        self.dropped = 0  # messages not handed over after the child's error

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> None:
        """Check the path as :meth:`BagWriter.open` does, then start the writer process."""
        t0 = time.perf_counter()
        if self._conn is not None:
            raise RuntimeError(f"bag {self.path} is open already")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            raise InputError(f"{self.path}: exists already; expected a new bag path")
        if not os.access(self.path.parent, os.W_OK | os.X_OK):
            # What creating the bag in the child would raise (rosbags: mkdir / open).
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self.path))
        ours, theirs = Pipe(duplex=True)
        try:
            _grow_send_buffer(ours)
            fd = theirs.fileno()
            self._proc = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    bag_child.BOOTSTRAP,
                    bag_child.__file__,
                    str(fd),
                    os.pathsep.join(sys.path),
                ],
                pass_fds=(fd,),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                start_new_session=True,  # a terminal's Ctrl-C goes to the parent alone
            )
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self._conn = ours
        self._send(("open", str(self.path), self.format))
        self._flush_at = time.monotonic() + FLUSH_AFTER_S
        self.open_s = time.perf_counter() - t0
        log.debug(
            "bag %s: writer process %d started (%s), open blocked %.1f ms",
            self.path,
            self._proc.pid,
            self.format,
            1e3 * self.open_s,
        )

    @property
    def is_open(self) -> bool:
        """Whether the writer is still open."""
        return self._conn is not None

    @property
    def pid(self) -> int | None:
        """The writer process's id while open."""
        return None if self._proc is None else self._proc.pid

    def __enter__(self) -> ProcessBagWriter:
        if not self.is_open:
            self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except Exception:
            # The exception in flight is the story; the child's failure goes to the log.
            log.exception("bag %s: closing after %s failed", self.path, type(exc).__name__)

    def close(self) -> None:
        """Hand over the rest, let the child close the bag and wait for it; raise its error.

        Safe to call twice. The bag is readable afterwards (up to a child's failure).
        """
        conn, proc = self._conn, self._proc
        if conn is None or proc is None:
            return
        self._closing = True  # the child's error is raised once the child is done
        try:
            if self._error is None:
                self._flush()
                self._send(("close",))
            if self._error is None:
                self._await_done()
        except BagWriterProcessError as exc:
            self._error = exc
        finally:
            self._closing = False
            self._conn, self._readable = None, None
            conn.close()  # the child, if still reading, sees end of file and closes the bag
        try:
            proc.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.warning("bag %s: writer process %d still running", self.path, proc.pid)
        self._proc = None
        log.info(
            "bag %s closed by writer process %d: %d messages",
            self.path,
            proc.pid,
            sum(self._counts),
        )
        self._raise_child_error()

    # -- writing ------------------------------------------------------------------------------
    @property
    def encoding(self) -> str:
        """The bytes a message takes in this bag: ``cdr`` (ROS 2) or ``ros1``."""
        return "ros1" if self.format == "ros1" else "cdr"

    @property
    def counts(self) -> dict[str, int]:
        """Messages handed over per topic (buffered ones included)."""
        return dict(zip(self._names, self._counts, strict=True))

    def _entry(self, topic: str, msgtype: str) -> tuple[int, str, bool]:
        """The topic's entry, added on first use; a second type on it is a ValueError."""
        entry = self._topics.get(topic) or self._add(topic, msgtype)
        if entry[1] != msgtype:
            raise ValueError(f"topic {topic} carries {entry[1]}, not {msgtype}")
        return entry

    def _add(self, topic: str, msgtype: str) -> tuple[int, str, bool]:
        """A new topic, checked as the in-process writer checks it (same errors)."""
        if self._conn is None:
            raise RuntimeError(f"bag {self.path} is not open")
        if self.format == "ros1":
            # KeyError for an unknown type, ValueError for a Header ROS 1 cannot take.
            seq_prefix = msgtype not in msgs.ROS1_PRESERIALISED and header_first_only(
                self.typestore, msgtype
            )
        else:
            self.typestore.generate_msgdef(msgtype, ros_version=2)  # TypesysError if unknown
            seq_prefix = False
        entry = (len(self._names), msgtype, seq_prefix)
        self._topics[topic] = entry
        self._names.append(topic)
        self._counts.append(0)
        self._new.append((entry[0], topic, msgtype, self._definitions(msgtype)))
        return entry

    def _definitions(self, msgtype: str) -> dict[str, Any]:
        """The typestore definitions of ``msgtype`` and the types it nests, less those sent.

        The child registers them in an empty typestore: importing rosbags' ROS 2 stores would
        take a third of its start-up.
        """
        fielddefs = self.typestore.fielddefs
        new = {t: fielddefs[t] for t in nested_types(self.typestore, msgtype, known=self._defined)}
        self._defined.update(new)
        return new

    def write_raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """Hand over one message already serialised in this bag's :attr:`encoding`.

        After the child's error was raised (a full disk: recording stopped), messages are
        dropped and counted in :attr:`dropped`, so a run can still land and end itself.
        """
        if self._raised:
            self.dropped += 1
            return
        entry = self._entry(topic, msgtype)
        tid = entry[0]
        self._buf.append((tid, int(stamp_ns), data))
        self._counts[tid] += 1
        self._pending += 1
        if self._pending >= self.batch_messages or time.monotonic() >= self._flush_at:
            self._flush()

    def write_group(
        self,
        kind: str,
        msgtype: str,
        topics: tuple[str, ...],
        which: Sequence[int],
        payload: tuple[Any, ...],
    ) -> None:
        """Hand over a group of messages as its payload.

        The child expands it (:func:`mocap.bags.messages.expand_group`, as
        :meth:`BagWriter.write_group` does).

        ``which``: the topic index of each message, in order (counted here).
        """
        if self._raised:
            self.dropped += len(which)
            return
        ids = self._groups.get((topics, msgtype))
        if ids is None:
            ids = self._group_ids(topics, msgtype)
        counts = self._counts
        for i in which:
            counts[ids[i]] += 1
        self._buf.append((kind, ids, payload))
        self._pending += len(which)
        if self._pending >= self.batch_messages or time.monotonic() >= self._flush_at:
            self._flush()

    def _group_ids(self, topics: tuple[str, ...], msgtype: str) -> tuple[int, ...]:
        ids = tuple(self._entry(topic, msgtype)[0] for topic in topics)
        self._groups[(topics, msgtype)] = ids
        return ids

    def write(self, topic: str, msgtype: str, stamp_ns: int, message: object) -> None:
        """Serialise one message (a ROS 2 typestore object) here and hand it over."""
        if self._raised:
            self.dropped += 1
            return
        entry = self._entry(topic, msgtype)
        data = serialize_message(self.typestore, self.format, message, msgtype, entry[2])
        self.write_raw(topic, msgtype, stamp_ns, data)

    def serialize(self, message: object, msgtype: str, *, seq_prefix: bool = False) -> bytes:
        """The bytes of ``message`` in this bag's encoding (as :meth:`BagWriter.serialize`)."""
        return serialize_message(self.typestore, self.format, message, msgtype, seq_prefix)

    def flush(self) -> None:
        """Hand the buffered messages to the child now."""
        if self._conn is not None and self._error is None:
            self._flush()

    # -- the connection -----------------------------------------------------------------------
    def _flush(self) -> None:
        if not self._buf and not self._new:
            return
        # A signal between taking the buffer and the end of its send would lose the batch,
        # or cut a message in half on the wire: the hand-over finishes first.
        with signals_deferred():
            buf, self._buf = self._buf, []
            new, self._new = self._new, []
            self._pending = 0
            self._flush_at = time.monotonic() + FLUSH_AFTER_S
            self._send(("batch", new, buf))

    def _send(self, message: tuple[Any, ...]) -> None:
        conn = self._conn
        if conn is None:
            raise RuntimeError(f"bag {self.path} is not open")
        self._poll_child()
        try:
            with signals_deferred():
                conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:
            # The child is gone: its own error if it sent one, else how it ended.
            self._poll_child(wait_s=1.0)
            if self._error is None:
                self._error = self._died()
            self._raise_child_error()

    def _poll_child(self, wait_s: float = 0.0) -> None:
        """Take in the child's error, if it sent one, and raise it (once)."""
        conn = self._conn
        if conn is None or self._error is not None:
            return
        try:
            # A poll object made once: Connection.poll builds a selector per call (~40 us).
            if self._readable is None:
                self._readable = select.poll()
                self._readable.register(conn.fileno(), select.POLLIN)
            if not self._readable.poll(1e3 * wait_s):
                return
            with signals_deferred():  # a message read whole, or not at all
                kind, payload = pickle.loads(conn.recv_bytes())
        except (EOFError, OSError):
            return
        if kind == "error":
            self._error = payload
            self._raise_child_error()

    def _await_done(self) -> None:
        """Read the child's replies until ``done`` (its error, if any, kept in ``_error``)."""
        conn = self._conn
        assert conn is not None
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                if not conn.poll(0.5):
                    if self._proc is not None and self._proc.poll() is not None:
                        raise self._died()
                    continue
                with signals_deferred():
                    kind, payload = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):
                raise self._died() from None
            if kind == "error":
                self._error = self._error or payload
            elif kind == "done":
                if payload != self.counts and self._error is None:
                    log.warning(
                        "bag %s: child wrote %s, handed %s", self.path, payload, self.counts
                    )
                return
        raise BagWriterProcessError(
            f"{self.path}: the bag writer process did not finish in {CLOSE_TIMEOUT_S:.0f} s"
        )

    def _died(self) -> BagWriterProcessError:
        code = None if self._proc is None else self._proc.poll()
        return BagWriterProcessError(
            f"{self.path}: the bag writer process ended without closing the bag (exit code "
            f"{code}); expected it to run until the recorder closes"
        )

    def _raise_child_error(self) -> None:
        if self._error is not None and not self._raised and not self._closing:
            self._raised = True
            raise self._error
