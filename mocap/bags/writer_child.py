"""The bag writer process: the child side of :class:`mocap.bags.writer_process.ProcessBagWriter`.

Like ``rosbag record`` beside a lab's nodes, this process owns the real
:class:`mocap.bags.bagfile.BagWriter` and writes what the recording process hands it. It is started
as a fresh interpreter (never a fork of a parent holding PyBullet and numba) that runs this
file by path (``runpy.run_path``), so its first lines run before the ``mocap`` package (and
filterpy, numpy, rosbags) is imported: a reader thread drains the connection into memory
while the main thread imports, so the parent never waits on a full socket at start-up.

Protocol (pickled tuples, one per ``send_bytes``), parent to child:

- ``("open", path, fmt)``: create the bag (first message);
- ``("batch", new_topics, items)``: ``new_topics`` ``[(tid, topic, msgtype, definitions)]``
  defined since the last batch, with the typestore definitions (``Typestore.fielddefs``
  entries) of ``msgtype`` and the types it nests that were not sent before; ``items`` in
  call order, each one message ``(tid, stamp_ns, data)`` (``data`` the bytes in the bag's
  encoding) or a group ``(kind, tids, payload)`` expanded here by
  :func:`mocap.bags.groups.expand_group` (its topic indices point into ``tids``);
- ``("close",)``: close the bag and reply.

Child to parent: ``("error", exc)`` as soon as a call fails (the child then closes the bag,
keeping what it wrote, and drains the rest), and ``("done", counts)`` after ``close``.
SIGINT and SIGTERM are ignored: the child ends when the parent closes (or, dying, drops)
its end of the connection, and then closes the bag so that it stays readable.

Only the standard library is imported at module level (see above), and the child imports
``mocap.bags.bagfile`` and ``mocap.bags.groups`` without the ``__init__`` of ``mocap``,
``mocap.bags`` and ``scenarios``, and registers the parent's definitions in an empty typestore
instead of importing rosbags' ROS 2 stores: 0.35 s of start-up (CPU) instead of 0.8 s.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import pickle
import signal
import sys
import threading
import types
from multiprocessing.connection import Connection
from pathlib import Path
from queue import Queue
from typing import Any

# What the parent runs with ``python -c``: ignore the signals first, then run this file.
BOOTSTRAP = (
    "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "signal.signal(signal.SIGTERM, signal.SIG_IGN); "
    "import runpy, sys; runpy.run_path(sys.argv[1])['main'](int(sys.argv[2]), sys.argv[3])"
)


SWITCH_INTERVAL_S = 0.0002
DEFAULT_SWITCH_INTERVAL_S = sys.getswitchinterval()
# Batches read ahead of the writing at start-up (~1.4 MB each in a trial: ~22 MB at most).
MAX_QUEUED_BATCHES = 16


def _yield_to_the_recorder() -> None:
    """Batch scheduling (Linux).

    This process, woken by each batch it is sent, does not preempt the recording process on its
    core (it runs when a core is free), which would otherwise wait in its send for the batch to
    be written.
    """
    if hasattr(os, "SCHED_BATCH"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))


def _import_packages_without_their_init() -> None:
    """Make the submodules this process needs importable without their packages' ``__init__``.

    ``mocap/__init__.py`` imports the emulator and the filters (filterpy, scipy), and
    ``mocap/bags/__init__.py`` the readers and this writer's parent side; ``scenarios/__init__.py``
    the scenario model (pydantic): about 0.3 s of CPU of a 0.7 s start-up that this process
    does not need. A bare package module over each folder lets ``mocap.bags.bagfile``,
    ``mocap.bags.groups`` and ``scenarios.errors`` import alone.
    """
    bags = Path(__file__).resolve().parent
    spec = importlib.util.find_spec("scenarios")  # found on the path, not imported
    folders = {
        "mocap": [str(bags.parent)],
        "mocap.bags": [str(bags)],
        "scenarios": [] if spec is None else list(spec.submodule_search_locations or ()),
    }
    for name, path in folders.items():
        if name not in sys.modules and path:
            package = types.ModuleType(name)
            package.__path__ = path
            sys.modules[name] = package


_HANDED_OVER = b""  # the reader thread's last item: read the connection itself from now on


def _reader(conn: Connection, inbox: Queue[bytes | None], stop: threading.Event) -> None:
    """Move messages from the connection to ``inbox`` until ``stop``; None at end of file.

    After ``stop`` is set it moves one more message (it is blocked reading it), then puts
    :data:`_HANDED_OVER` and ends.
    """
    try:
        while not stop.is_set():
            inbox.put(conn.recv_bytes())
    except (EOFError, OSError):  # the parent closed its end, or died
        inbox.put(None)
        return
    inbox.put(_HANDED_OVER)


class _Inbox:
    """The parent's messages in order: from a reader thread at start-up, then read directly.

    The thread drains the connection while the main thread imports (0.3 to 0.8 s), so the
    parent never waits on a full socket at start-up. Once the bag is open it hands over: a
    second thread waking for every batch would contend for the GIL with the writing, and the
    4 MiB send buffer (:data:`mocap.bags.writer_process.SEND_BUFFER_BYTES`) holds the batches
    the parent sends while one is written.
    """

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        # Bounded: a writer slower than the recording process (a slow disk) holds the
        # parent back through the socket instead of growing without end here.
        self._queue: Queue[bytes | None] = Queue(maxsize=MAX_QUEUED_BATCHES)
        self._stop = threading.Event()
        self._direct = False
        threading.Thread(target=_reader, args=(conn, self._queue, self._stop), daemon=True).start()

    def hand_over(self) -> None:
        """Let the reader thread end after its current message (see the class doc)."""
        self._stop.set()

    def get(self) -> bytes | None:
        """The next message's bytes, or None at end of file."""
        if not self._direct:
            raw = self._queue.get()
            if raw is not _HANDED_OVER:
                return raw
            self._direct = True
            sys.setswitchinterval(DEFAULT_SWITCH_INTERVAL_S)  # one thread left
        try:
            return self._conn.recv_bytes()
        except (EOFError, OSError):  # the parent closed its end, or died
            return None


def _reply(conn: Connection, message: tuple[Any, ...]) -> None:
    """Send ``message``; an exception that does not pickle goes as its type name and text."""
    try:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        pickle.loads(data)  # an exception class may pickle but not unpickle
    except Exception:
        exc = message[1]
        data = pickle.dumps(
            (message[0], RuntimeError(f"{type(exc).__name__}: {exc}")),
            protocol=pickle.HIGHEST_PROTOCOL,
        )
    with contextlib.suppress(OSError):  # the parent is gone: nobody to tell
        conn.send_bytes(data)


def main(fd: int, search_path: str = "") -> None:
    """Serve one bag over the connection on file descriptor ``fd`` until close or end of file.

    ``search_path``: the parent's ``sys.path`` (``os.pathsep``-joined), so that this process
    imports the same ``scenarios``, numpy and rosbags as the parent.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _yield_to_the_recorder()
    # While importing, the reader thread must get the GIL back soon after each message it
    # waits for, or the parent's sends block on a full socket (default 5 ms).
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    conn = Connection(fd)
    inbox = _Inbox(conn)

    if search_path:
        sys.path[:] = search_path.split(os.pathsep)
    _import_packages_without_their_init()
    from rosbags.typesys import Stores, get_typestore

    from mocap.bags import groups
    from mocap.bags.bagfile import BagWriter

    store = get_typestore(Stores.EMPTY)  # the parent's definitions, as its topics come

    writer: BagWriter | None = None
    topics: dict[int, tuple[str, str]] = {}
    failed = False
    closing = False
    try:
        while True:
            raw = inbox.get()
            if raw is None:
                break
            msg = pickle.loads(raw)
            kind = msg[0]
            if kind == "close":
                closing = True
                break
            if failed:
                continue  # drain: the parent learns of the error and stops
            try:
                if kind == "open":
                    writer = BagWriter(Path(msg[1]), msg[2], store)
                    writer.open()
                    inbox.hand_over()  # started: the main thread reads from now on
                elif kind == "batch":
                    assert writer is not None
                    for tid, topic, msgtype, definitions in msg[1]:
                        if definitions:
                            store.register(definitions)
                        topics[tid] = (topic, msgtype)
                    write_raw, encoding = writer.write_raw, writer.encoding
                    for item in msg[2]:
                        if type(item[0]) is int:  # one message: (tid, stamp_ns, data)
                            topic, msgtype = topics[item[0]]
                            write_raw(topic, msgtype, item[1], item[2])
                            continue
                        kind, tids, payload = item  # a group (mocap.bags.groups.expand_group)
                        for i, stamp, data in groups.expand_group(encoding, kind, payload):
                            topic, msgtype = topics[tids[i]]
                            write_raw(topic, msgtype, stamp, data)
                else:
                    raise ValueError(f"bag writer process: unknown request {kind!r}")
            except Exception as exc:
                failed = True
                if writer is not None:
                    # Keep what was written readable; a second error is the first one's echo.
                    with contextlib.suppress(Exception):
                        writer.close()
                _reply(conn, ("error", exc))
    finally:
        counts: dict[str, int] = {}
        error: Exception | None = None
        if writer is not None:
            counts = dict(writer.counts)
            try:
                writer.close()
            except Exception as exc:
                error = exc
        if error is not None and not failed:
            _reply(conn, ("error", error))
        if closing:
            _reply(conn, ("done", counts))
        conn.close()


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 else "")
