"""ROS bag I/O with rosbags: a streaming writer (ROS 2 MCAP, ROS 2 sqlite3, ROS 1) and a reader.

Writing::

    with bag_writer(path, "mcap", typestore) as bag:      # always closed readable
        bag.write("/ardrone1/cmd_vel", "geometry_msgs/msg/Twist", stamp_ns, msg)

Reading (any ROS 1 ``.bag`` or ROS 2 bag folder, whoever wrote it)::

    with open_bag(path) as bag:
        bag.topics                                   # {topic: TopicInfo}
        for m in bag.messages(["/vrpn_client_node/ardrone1/pose"]):
            m.topic, m.stamp_ns, m.message            # message deserialised
        for m in bag.messages(deserialize=False):
            m.message                                 # raw bytes, no decoding

Messages are written as ROS 2 typestore objects (``mocap.bags.rosmsg`` / ``mocap.bags.messages``). A ROS 1
bag stores the ROS 1 definitions (``std_msgs/Header`` with its ``seq``, the md5 sums a ROS 1 tool
expects); ROS 2 bags store the ROS 2 definitions. Stamps are integer nanoseconds (simulation
time for the testbed's bags). MCAP chunks are zstd-compressed. Both writers stream: rosbags flushes a chunk to disk every 1 MiB
(MCAP, ROS 1) and sqlite3 spills its transaction to the file, so memory stays flat.

Bad input raises :class:`BagError` subclasses (all :class:`scenarios.InputError`): one line
naming the bag and what was expected.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import lzma
import os
import sqlite3
import struct
import sys
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

try:  # zstd as rosbags reads it: the standard library's from Python 3.14, its backport before
    from compression import zstd  # type: ignore[import-not-found, unused-ignore]
except ImportError:
    from backports import zstd  # type: ignore[no-redef, unused-ignore]
import apsw
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, Nodetype
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from mocap.bags.groups import ROS1_PRESERIALISED, expand_group
from mocap.bags.salvage import salvage_counts
from scenarios.errors import InputError

log = logging.getLogger(__name__)

BagFormat = Literal["mcap", "sqlite3", "ros1"]
BAG_FORMATS: tuple[BagFormat, ...] = get_args(BagFormat)

# rosbag2 format version 9 (Jazzy); rosbags 0.11 writes 8 or 9 and needs it named.
ROS2_BAG_VERSION: Literal[9] = 9
_HEADER = "std_msgs/msg/Header"


# As ``rosbag record --min-space``: recording stops while this much room is left on the
# bag's file system, enough to close the bag (index, metadata) and write the run's summary.
MIN_SPACE_BYTES = 1 << 20
# rosbags keeps up to one chunk (1 MiB, MCAP and ROS 1) in memory until it is full, and
# writes it at close: the room it will take is kept on top of the reserve.
CHUNK_BYTES = 1 << 20
# Free space is looked up (os.statvfs, about a microsecond) after every this many bytes.
CHECK_SPACE_EVERY_BYTES = 64 << 10


class DiskFullError(OSError):
    """Recording stopped: the bag's file system is (nearly) full.

    An :class:`OSError` with ``errno.ENOSPC``, so that whoever handles a full disk handles
    this one too; raised while the reserve (:data:`MIN_SPACE_BYTES` plus a chunk) is left.
    """


class SpaceGuard:
    """Stop a bag's writing before its file system is full, as ``rosbag record --min-space``.

    Args:
        folder: a folder on the bag's file system.
        min_space_bytes: the reserve kept free (bytes).
        check_every_bytes: how many bytes written between two looks at the free space.
    """

    def __init__(
        self,
        folder: Path,
        min_space_bytes: int = MIN_SPACE_BYTES + CHUNK_BYTES,
        check_every_bytes: int = CHECK_SPACE_EVERY_BYTES,
    ) -> None:
        self.folder = Path(folder)
        self.min_space_bytes = int(min_space_bytes)
        self.check_every_bytes = int(check_every_bytes)
        self._since = 0

    def free_bytes(self) -> int:
        """Bytes an unprivileged writer may still use on the folder's file system."""
        st = os.statvfs(self.folder)
        return st.f_bavail * st.f_frsize

    def wrote(self, nbytes: int) -> None:
        """Count ``nbytes`` written; look at the free space every ``check_every_bytes``.

        Raises:
            DiskFullError: less than the reserve is left.
        """
        self._since += nbytes
        if self._since >= self.check_every_bytes:
            self._since = 0
            self.check()

    def check(self) -> None:
        """Raise :class:`DiskFullError` if less than the reserve is free now."""
        free = self.free_bytes()
        if free < self.min_space_bytes:
            raise DiskFullError(
                errno.ENOSPC,
                f"disk full: {free / 2**20:.2f} MiB left, below the "
                f"{self.min_space_bytes / 2**20:.2f} MiB kept to close the bag and end the run; "
                "recording stopped",
                str(self.folder),
            )


# A library's error text quoted in a bag error (rosbags quotes whole message definitions)
# is cut to this many characters, so that the message stays one readable line.
QUOTED_MAX_CHARS = 240


def _bound_sqlite_cache(writer: Ros1Writer | Ros2Writer) -> None:
    """Keep sqlite3's unwritten pages within the chunk allowance of the space reserve.

    rosbags writes a sqlite3 bag in one transaction: pages beyond sqlite's page cache (2 MiB
    by default) spill into the file as it grows, the rest is written at the commit in
    ``close``. A cache of :data:`CHUNK_BYTES` keeps what the commit adds within the reserve
    that :class:`SpaceGuard` keeps free.
    """
    conn = getattr(getattr(writer, "storage", None), "conn", None)
    if conn is not None and hasattr(conn, "execute"):
        conn.execute(f"PRAGMA cache_size = -{CHUNK_BYTES // 1024}")


class BagError(InputError):
    """A bag that cannot be used (one line: the bag and what was expected).

    Whatever the message quotes (a library's error text, over several lines) is joined into
    one line and cut to :data:`QUOTED_MAX_CHARS` in the middle of its text.
    """

    def __init__(self, message: str, *args: object) -> None:
        text = " ".join(str(message).split())
        if len(text) > 2 * QUOTED_MAX_CHARS:
            text = text[:QUOTED_MAX_CHARS] + " ... " + text[-QUOTED_MAX_CHARS:]
        super().__init__(text, *args)


class BagNotFoundError(BagError):
    """The path does not exist."""


class NotABagError(BagError):
    """The path exists but is not a ROS 1 or ROS 2 bag."""


class CorruptBagError(BagError):
    """A truncated or damaged bag. ``read`` counts the messages read before the damage, per topic."""

    def __init__(self, message: str, read: dict[str, int] | None = None) -> None:
        super().__init__(message)
        self.read = dict(read or {})


class UndefinedTypeError(BagError):
    """A topic's message type has no definition in the bag (nor in the standard ROS 2 types)."""


def bag_path(folder: Path, fmt: BagFormat, stem: str = "trial") -> Path:
    """Where a bag of format ``fmt`` goes in ``folder``: ``stem.bag`` (ROS 1) or the folder ``stem``."""
    return folder / f"{stem}.bag" if fmt == "ros1" else folder / stem


def check_format(fmt: str, source: str = "--bag-format") -> BagFormat:
    """``fmt`` as a :data:`BagFormat`, or a one-line :class:`InputError`."""
    if fmt not in BAG_FORMATS:
        raise InputError(f"{source}: {fmt!r}: expected one of {', '.join(BAG_FORMATS)}")
    return fmt  # narrowed to BagFormat by the membership test


@dataclass(frozen=True)
class _Topic:
    connection: Connection
    msgtype: str
    seq_prefix: bool  # ROS 1 only: prepend the Header's uint32 seq (ROS 2 has none)


class BagWriter:
    """A streaming bag writer; topics are added on their first message.

    Use :func:`bag_writer` (a context manager that always closes the bag). ``typestore`` holds
    the ROS 2 definitions of every message type written (``mocap.bags.messages.TYPESTORE``).
    """

    def __init__(self, path: Path, fmt: BagFormat, typestore: Typestore) -> None:
        self.path = Path(path)
        self.format = check_format(fmt, str(path))
        self.typestore = typestore
        self._topics: dict[str, _Topic] = {}
        self.counts: dict[str, int] = {}
        self._writer: Ros1Writer | Ros2Writer | None = None
        self._ros1_store: Typestore | None = None
        self._space: SpaceGuard | None = None
        # Set when the disk filled: later messages are dropped (counted), the bag closes.
        self.full: DiskFullError | None = None
        self.dropped = 0

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> None:
        """Create the bag (its parent folder too). The path must not exist yet."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            raise InputError(f"{self.path}: exists already; expected a new bag path")
        if self.format == "ros1":
            writer: Ros1Writer | Ros2Writer = Ros1Writer(self.path)
        else:
            plugin = StoragePlugin.MCAP if self.format == "mcap" else StoragePlugin.SQLITE3
            writer = Ros2Writer(self.path, version=ROS2_BAG_VERSION, storage_plugin=plugin)
            if self.format == "mcap":
                # zstd chunks, as ``ros2 bag record --storage-preset-profile zstd_fast``.
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._space = SpaceGuard(self.path.parent)
        self._space.check()  # no room to start: refused before the first message
        writer.open()
        self._writer = writer
        _bound_sqlite_cache(writer)
        log.debug("bag %s opened (%s)", self.path, self.format)

    @property
    def is_open(self) -> bool:
        """Whether the bag is still open for writing."""
        return self._writer is not None

    def close(self) -> None:
        """Write the index and metadata; the bag is readable afterwards. Safe to call twice."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
            log.info("bag %s closed: %d messages", self.path, sum(self.counts.values()))

    # -- writing ------------------------------------------------------------------------------
    def _ros1_typestore(self) -> Typestore:
        if self._ros1_store is None:
            # ROS 1's standard types (Header with seq); this project's own types are added
            # on first use from the ROS 2 store (see _add).
            self._ros1_store = get_typestore(Stores.ROS1_NOETIC)
        return self._ros1_store

    def _entry(self, topic: str, msgtype: str) -> _Topic:
        """The topic's connection, added on first use; a second type on it is a ValueError."""
        entry = self._topics.get(topic) or self._add(topic, msgtype)
        if entry.msgtype != msgtype:
            raise ValueError(f"topic {topic} carries {entry.msgtype}, not {msgtype}")
        return entry

    def _add(self, topic: str, msgtype: str) -> _Topic:
        writer = self._writer
        if writer is None:
            raise RuntimeError(f"bag {self.path} is not open")
        if isinstance(writer, Ros1Writer):
            store = self._ros1_typestore()
            missing = {
                t: self.typestore.fielddefs[t]
                for t in nested_types(self.typestore, msgtype, known=store.fielddefs.keys())
            }
            if missing:
                store.register(missing)
            # Scene and /tf bytes come built with ROS 1's definitions (write_raw only).
            seq_prefix = msgtype not in ROS1_PRESERIALISED and header_first_only(
                self.typestore, msgtype
            )
            conn = writer.add_connection(topic, msgtype, typestore=store)
        else:
            seq_prefix = False
            conn = writer.add_connection(topic, msgtype, typestore=self.typestore)
        entry = _Topic(conn, msgtype, seq_prefix)
        self._topics[topic] = entry
        self.counts[topic] = 0
        return entry

    def serialize(self, message: object, msgtype: str, *, seq_prefix: bool = False) -> bytes:
        """The bytes of ``message`` in this bag's encoding (CDR for ROS 2, ROS 1 otherwise)."""
        return serialize_message(self.typestore, self.format, message, msgtype, seq_prefix)

    @property
    def encoding(self) -> str:
        """The bytes a message takes in this bag: ``cdr`` (ROS 2) or ``ros1``."""
        return "ros1" if self.format == "ros1" else "cdr"

    def write_raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """Write one message already serialised in this bag's :attr:`encoding` (the fast path).

        For ROS 1 the bytes are those of the ROS 1 definition (Header with ``seq``).
        """
        if self.full is not None:
            self.dropped += 1
            return
        entry = self._entry(topic, msgtype)
        assert self._writer is not None
        self._writer.write(entry.connection, int(stamp_ns), data)
        self.counts[topic] += 1
        self._wrote(len(data))

    def _wrote(self, nbytes: int) -> None:
        """Count the bytes against the free space; stop recording when the reserve is hit."""
        if self._space is None:
            return
        try:
            self._space.wrote(nbytes)
        except DiskFullError as exc:
            self.full = exc
            log.info("bag %s: %s", self.path, exc.strerror)
            raise

    def write_group(
        self,
        kind: str,
        msgtype: str,
        topics: tuple[str, ...],
        which: Sequence[int],
        payload: tuple[Any, ...],
    ) -> None:
        """Write a group of ``msgtype`` messages (:func:`mocap.bags.messages.expand_group`).

        ``topics``: the group's topics, which the expansion's topic indices point into;
        ``which``: the topic index of each message, in order (as the expansion gives them;
        the writer process counts from it without expanding).
        """
        for i, stamp, data in expand_group(self.encoding, kind, payload):
            self.write_raw(topics[i], msgtype, stamp, data)

    def write(self, topic: str, msgtype: str, stamp_ns: int, message: object) -> None:
        """Write one message (a ROS 2 typestore object) at ``stamp_ns`` (integer nanoseconds)."""
        if self.full is not None:
            self.dropped += 1
            return
        entry = self._entry(topic, msgtype)
        data = self.serialize(message, msgtype, seq_prefix=entry.seq_prefix)
        assert self._writer is not None
        self._writer.write(entry.connection, int(stamp_ns), data)
        self.counts[topic] += 1
        self._wrote(len(data))


def serialize_message(
    store: Typestore, fmt: BagFormat, message: object, msgtype: str, seq_prefix: bool = False
) -> bytes:
    """The bytes of ``message`` (a ROS 2 typestore object) in a bag of format ``fmt``.

    ``seq_prefix`` (ROS 1 only): the type's one Header is its first field
    (:func:`header_first_only`).
    """
    if fmt != "ros1":
        return bytes(store.serialize_cdr(message, msgtype))
    raw = bytes(store.serialize_ros1(message, msgtype))
    # ROS 1's Header is ROS 2's with a leading uint32 seq; for a type whose only Header is
    # its first field the ROS 1 bytes are the ROS 2 type's ROS 1 bytes behind a zero seq.
    return b"\0\0\0\0" + raw if seq_prefix else raw


def nested_types(store: Typestore, msgtype: str, known: Iterable[str] = ()) -> set[str]:
    """``msgtype`` and every message type it nests, recursively, except those ``known``."""
    skip = set(known)
    seen: set[str] = set()
    todo = [msgtype]
    while todo:
        typ = todo.pop()
        if typ in seen or typ in skip:
            continue
        seen.add(typ)
        for _name, desc in store.fielddefs[typ][1]:
            todo.extend(_named_types(desc))
    return seen


def header_first_only(store: Typestore, msgtype: str) -> bool:
    """True when ``msgtype`` has a Header as first field and nowhere else (checked recursively)."""
    fields = store.fielddefs[msgtype][1]
    if not fields:
        return False

    def headers(typ: str) -> int:
        if typ == _HEADER:
            return 1
        total = 0
        for _name, desc in store.fielddefs[typ][1]:
            total += sum(headers(t) for t in _named_types(desc))
        return total

    first = list(_named_types(fields[0][1]))
    if first != [_HEADER] or fields[0][1][0] != Nodetype.NAME:
        if headers(msgtype):
            raise ValueError(f"{msgtype}: a std_msgs/Header not first is not supported in ROS 1")
        return False
    if headers(msgtype) != 1:
        raise ValueError(f"{msgtype}: more than one std_msgs/Header is not supported in ROS 1")
    return True


def _named_types(desc: Any) -> Iterator[str]:
    """The message type names inside a rosbags field description (nested, arrays, sequences)."""
    kind, detail = desc
    if kind == Nodetype.NAME:
        yield detail
    elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):  # detail: (element desc, size)
        yield from _named_types(detail[0])


@contextlib.contextmanager
def bag_writer(path: Path, fmt: BagFormat, typestore: Typestore) -> Iterator[BagWriter]:
    """Open a bag for streaming writes; it is closed readable on every exit.

    An exception, SIGINT (KeyboardInterrupt) or SIGTERM (``testbed.runs.Interrupted``, a
    BaseException) still writes the index and metadata before propagating.
    """
    writer = BagWriter(path, fmt, typestore)
    writer.open()
    try:
        yield writer
    finally:
        writer.close()


# -- reading ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: its type, message count and whether its type can be decoded."""

    topic: str
    msgtype: str
    count: int
    decodable: bool


@dataclass(frozen=True)
class BagMessage:
    """One message: ``message`` is the decoded object, or the raw bytes when not deserialising."""

    topic: str
    msgtype: str
    stamp_ns: int
    message: Any


# rosbags' verdicts on a bag's bytes: damaged, whichever code raised them.
READER_ERRORS: tuple[type[Exception], ...] = (
    AnyReaderError,
    Ros1ReaderError,
    Ros2ReaderError,
    SerdeError,
    sqlite3.DatabaseError,
    apsw.Error,  # rosbags reads sqlite3 bags through apsw
)
# What cut or garbled bytes make the decoding code raise (a length field read as a huge
# count, a chunk that does not decompress, text that is not UTF-8, a header cut short):
# damage only when raised inside the reading libraries (READING_PACKAGES), a bug when raised
# by the project's own code.
BYTE_ERRORS: tuple[type[Exception], ...] = (
    struct.error,
    EOFError,
    ValueError,  # UnicodeDecodeError among them
    OverflowError,
    IndexError,
    KeyError,
    OSError,
    MemoryError,
    AssertionError,  # rosbags' ROS 1 reader asserts on the bytes it reads
    zlib.error,
    lzma.LZMAError,
    zstd.ZstdError,  # a damaged zstd chunk of an MCAP bag
)
# The packages outside the standard library that read a bag's bytes on rosbags' behalf.
READING_PACKAGES = frozenset(
    {"rosbags", "lz4", "zstandard", "backports", "compression", "ruamel", "yaml"}
)


def _raised_by_reader(exc: BaseException) -> bool:
    """Whether the code that raised ``exc`` is the reading libraries', not the project's.

    The innermost frame outside the standard library decides (rosbags reads the bag through
    ``pathlib``, ``struct``, ``sqlite3``, ``bz2``...): rosbags' or its decoders' (damaged
    bytes), or anyone else's, the project's own code included (a bug).
    """
    names: list[str] = []
    tb = exc.__traceback__
    while tb is not None:
        names.append(str(tb.tb_frame.f_globals.get("__name__", "")).partition(".")[0])
        tb = tb.tb_next
    for name in reversed(names):
        if name not in sys.stdlib_module_names:
            return name in READING_PACKAGES
    return False


def is_damage(exc: BaseException) -> bool:
    """Whether ``exc``, caught around a rosbags call on a bag, means the bag's bytes are damaged.

    Args:
        exc: the exception caught.

    Returns:
        True for rosbags' reader and deserialisation errors, and for the low-level errors of
        damaged bytes (:data:`BYTE_ERRORS`) raised inside the reading libraries (rosbags and
        what it reads with); False for anything else: a bug, to be raised as it is, not
        reported as bad user data.
    """
    if isinstance(exc, READER_ERRORS):
        return True
    return isinstance(exc, BYTE_ERRORS) and _raised_by_reader(exc)


def _default_typestore() -> Typestore:
    """Standard ROS 2 types, for bags that carry no definitions (rosbag2 before format 4)."""
    return get_typestore(Stores.LATEST)


def _resolve_path(path: Path) -> Path:
    """Accept a ROS 2 bag's storage file (``x.mcap``, ``x.db3``) for its folder."""
    if (
        path.is_file()
        and path.suffix in (".mcap", ".db3")
        and (path.parent / "metadata.yaml").exists()
    ):
        return path.parent
    return path


class BagReader:
    """A ROS 1 or ROS 2 bag opened for reading (see :func:`open_bag`)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagNotFoundError(
                f"{self.path}: no such file or folder; expected a ROS 1 .bag file or a ROS 2 bag folder"
            )
        resolved = _resolve_path(self.path)
        if resolved.is_file() and resolved.suffix != ".bag":
            raise NotABagError(
                f"{self.path}: not a bag; expected a ROS 1 .bag file or a ROS 2 bag folder (metadata.yaml)"
            )
        self._resolved = resolved
        self.is_ros1 = resolved.suffix == ".bag"
        storage = [*resolved.glob("*.mcap"), *resolved.glob("*.db3")] if resolved.is_dir() else []
        if storage and not (resolved / "metadata.yaml").exists():
            read = salvage_counts(resolved)
            raise CorruptBagError(
                f"{self.path}: a ROS 2 bag never closed (no metadata.yaml; its complete chunks "
                f"hold {sum(read.values())} messages on {len(read)} topics); expected a bag "
                "closed by its recorder (ros2 bag reindex can rebuild it)",
                read,
            )
        default = _default_typestore()
        try:
            self._reader = AnyReader([resolved], default_typestore=default)
            self._reader.open()
        except FileNotFoundError as exc:
            raise NotABagError(
                f"{self.path}: not a bag ({exc}); expected a ROS 2 bag folder with metadata.yaml"
            ) from None
        except Exception as exc:
            if not is_damage(exc):
                raise
            raise _open_error(self.path, resolved, exc) from None
        self._add_standard_types()
        self.topics = self._list_topics()

    def _add_standard_types(self) -> None:
        """Types a connection does not define but ROS 2 standardises (a bag that defines only some)."""
        store = self._reader.typestore
        default = _default_typestore()
        wanted = {
            c.msgtype
            for c in self._reader.connections
            if c.msgtype not in store.fielddefs and c.msgtype in default.fielddefs
        }
        extra = {
            t: default.fielddefs[t]
            for m in wanted
            for t in nested_types(default, m, known=store.fielddefs.keys())
        }
        if extra:
            store.register(extra)

    def _list_topics(self) -> dict[str, TopicInfo]:
        known = self._reader.typestore.fielddefs
        out: dict[str, TopicInfo] = {}
        for name, info in self._reader.topics.items():
            msgtype = info.msgtype or "?"
            out[name] = TopicInfo(name, msgtype, int(info.msgcount), msgtype in known)
        return dict(sorted(out.items()))

    @property
    def format(self) -> str:
        """``ros1``, or the ROS 2 storage: ``mcap`` or ``sqlite3``."""
        if self.is_ros1:
            return "ros1"
        suffixes = {p.suffix for p in self._resolved.iterdir()}
        return "mcap" if ".mcap" in suffixes else "sqlite3" if ".db3" in suffixes else "ros2"

    @property
    def message_count(self) -> int:
        """Messages in the bag, over all topics."""
        return sum(t.count for t in self.topics.values())

    @property
    def start_ns(self) -> int:
        """The first message's log time, ns (0 for an empty bag)."""
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """The last message's log time, ns (0 for an empty bag)."""
        return int(self._reader.end_time) if self.message_count else 0

    def close(self) -> None:
        """Close the reader (errors of a damaged bag are ignored; any other is raised)."""
        try:
            self._reader.close()
        except Exception as exc:
            if not is_damage(exc):
                raise

    def require_decodable(self, topics: Iterable[str]) -> None:
        """Raise :class:`UndefinedTypeError` if any of ``topics`` has a type the bag does not define."""
        bad = [t for t in topics if t in self.topics and not self.topics[t].decodable]
        if bad:
            listing = ", ".join(f"{t} ({self.topics[t].msgtype})" for t in bad)
            raise UndefinedTypeError(
                f"{self.path}: no message definition for {listing}; expected the bag to carry "
                "its types' definitions (record with rosbag2 format >= 4 or ROS 1)"
            )

    def messages(
        self, topics: Iterable[str] | None = None, *, deserialize: bool = True
    ) -> Iterator[BagMessage]:
        """Messages in stamp order, of ``topics`` (all when None); decoded unless ``deserialize`` is False.

        Damage met while reading raises :class:`CorruptBagError` with the counts read so far.
        """
        wanted = set(self.topics) if topics is None else set(topics)
        missing = wanted - set(self.topics)
        if missing:
            raise BagError(f"{self.path}: no topic {', '.join(sorted(missing))} in the bag")
        if deserialize:
            self.require_decodable(wanted)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        read: dict[str, int] = dict.fromkeys(wanted, 0)
        if not conns:
            return
        deser = self._reader.deserialize
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, stamp, raw = next(it)
                message = deser(raw, conn.msgtype) if deserialize else raw
            except StopIteration:
                return
            except Exception as exc:
                if not is_damage(exc):
                    raise
                total = sum(read.values())
                raise CorruptBagError(
                    f"{self.path}: damaged after {total} messages ({type(exc).__name__}: {exc}); "
                    "expected a complete bag",
                    read,
                ) from None
            read[conn.topic] += 1
            yield BagMessage(conn.topic, conn.msgtype, int(stamp), message)


def _open_error(path: Path, resolved: Path, exc: Exception) -> BagError:
    text = str(exc) or type(exc).__name__
    lowered = text.lower()
    if (
        "magic is invalid" in lowered and "end" not in lowered
    ) or "unrecognized storage" in lowered:
        return NotABagError(f"{path}: not a bag ({text}); expected a ROS 1 or ROS 2 bag")
    if "no type definitions" in lowered:
        return UndefinedTypeError(f"{path}: {text}; expected message definitions in the bag")
    read = salvage_counts(resolved)
    found = (
        f"; its complete chunks hold {sum(read.values())} messages on {len(read)} topics "
        f"({', '.join(f'{t}: {n}' for t, n in read.items())})"
        if read
        else ""
    )
    return CorruptBagError(
        f"{path}: truncated or damaged bag ({text}){found}; expected a bag closed by its recorder",
        read,
    )


@contextlib.contextmanager
def open_bag(path: Path | str) -> Iterator[BagReader]:
    """Open a ROS 1 ``.bag`` or a ROS 2 bag folder (or its ``.mcap``/``.db3``) for reading."""
    reader = BagReader(Path(path))
    try:
        yield reader
    finally:
        reader.close()
