r"""What a truncated bag still holds: topics and message counts of its complete chunks.

A bag cut short (a recorder killed by SIGKILL, a copy interrupted, a full disk) has no index
or summary, so rosbags refuses it. Both formats write self-describing records in order, so a
forward scan recovers the topics and counts of everything before the damage:

- MCAP (ROS 2): magic, then records ``opcode u8, length u64, content``; rosbags writes the
  schemas and channels inside the chunks (``0x06``, zstd-compressed by the testbed), whose records are schema ``0x03``,
  channel ``0x04`` (id u16, schema u16, topic string, ...) and message ``0x05`` (channel u16).
- ROS 1: ``#ROSBAG V2.0\n``, then records ``header_len u32, header, data_len u32, data`` with
  header fields ``len u32, name=value``; chunks (``op=0x05``, uncompressed, bz2 or lz4) hold
  connection (``op=0x07``: conn, topic) and message records (``op=0x02``: conn).

Only counting: no message is decoded. Used to report what could be read of a damaged bag.
"""

from __future__ import annotations

import bz2
import contextlib
import struct
from collections import Counter
from pathlib import Path

from lz4.frame import decompress as lz4_decompress

try:  # the standard library's from Python 3.14, its backport before (as rosbags reads it)
    from compression import zstd  # type: ignore[import-not-found, unused-ignore]
except ImportError:
    from backports import zstd  # type: ignore[no-redef, unused-ignore]

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"


def salvage_counts(path: Path) -> dict[str, int]:
    """Messages per topic in the complete chunks of a (possibly truncated) bag; {} if none."""
    path = Path(path)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    counts: Counter[str] = Counter()
    for f in files:
        with contextlib.suppress(OSError):
            data = f.read_bytes()
            if data.startswith(MCAP_MAGIC):
                counts.update(_mcap(data))
            elif data.startswith(ROS1_MAGIC):
                counts.update(_ros1(data))
    return dict(sorted(counts.items()))


def _mcap_records(buf: bytes, pos: int) -> list[tuple[int, bytes]]:
    out = []
    while pos + 9 <= len(buf):
        op, length = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        start, end = pos + 9, pos + 9 + length
        if end > len(buf):
            break  # cut inside this record
        out.append((op, buf[start:end]))
        pos = end
    return out


def _decompress(compression: bytes, body: bytes) -> bytes:
    """An MCAP chunk's records: ``zstd`` (the testbed's bags), ``lz4`` or uncompressed."""
    if not compression:
        return body
    if compression == b"zstd":
        return bytes(zstd.decompress(body))
    if compression == b"lz4":
        return bytes(lz4_decompress(body))
    raise ValueError(f"chunk compression {compression!r}")


def _mcap(data: bytes) -> Counter[str]:
    topics: dict[int, str] = {}
    counts: Counter[int] = Counter()

    def inner(records: list[tuple[int, bytes]]) -> None:
        for op, rec in records:
            if op == 0x04:  # channel: id u16, schema u16, topic string
                cid = struct.unpack_from("<H", rec, 0)[0]
                n = struct.unpack_from("<I", rec, 4)[0]
                topics[cid] = rec[8 : 8 + n].decode(errors="replace")
            elif op == 0x05:
                counts[struct.unpack_from("<H", rec, 0)[0]] += 1

    for op, rec in _mcap_records(data, len(MCAP_MAGIC)):
        if op == 0x06:  # chunk: start, end, uncompressed size u64, crc u32, compression, size
            n = struct.unpack_from("<I", rec, 28)[0]
            compression = rec[32 : 32 + n]
            size = struct.unpack_from("<Q", rec, 32 + n)[0]
            body = rec[40 + n : 40 + n + size]
            try:
                body = _decompress(compression, body)
            except Exception:  # a cut or damaged chunk: its messages are not counted
                continue
            inner(_mcap_records(body, 0))
        else:
            inner([(op, rec)])
    return Counter({topics.get(c, f"<channel {c}>"): k for c, k in counts.items()})


def _ros1_fields(header: bytes) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos + 4 <= len(header):
        n = struct.unpack_from("<I", header, pos)[0]
        name, _, value = header[pos + 4 : pos + 4 + n].partition(b"=")
        fields[name.decode(errors="replace")] = value
        pos += 4 + n
    return fields


def _ros1_records(buf: bytes, pos: int) -> list[tuple[dict[str, bytes], bytes]]:
    out = []
    while pos + 4 <= len(buf):
        hlen = struct.unpack_from("<I", buf, pos)[0]
        if pos + 8 + hlen > len(buf):
            break
        header = _ros1_fields(buf[pos + 4 : pos + 4 + hlen])
        dlen = struct.unpack_from("<I", buf, pos + 4 + hlen)[0]
        start = pos + 8 + hlen
        if start + dlen > len(buf):
            break
        out.append((header, buf[start : start + dlen]))
        pos = start + dlen
    return out


def _ros1(data: bytes) -> Counter[str]:
    topics: dict[int, str] = {}
    counts: Counter[int] = Counter()
    for header, body in _ros1_records(data, len(ROS1_MAGIC)):
        if header.get("op") != b"\x05":
            continue
        compression = header.get("compression", b"none")
        try:
            if compression == b"bz2":
                body = bz2.decompress(body)
            elif compression != b"none":
                continue  # lz4: not needed for the testbed's own bags
        except (OSError, ValueError):
            continue
        for h, _ in _ros1_records(body, 0):
            op, conn = h.get("op"), h.get("conn")
            if conn is None or len(conn) != 4:
                continue
            cid = struct.unpack("<I", conn)[0]
            if op == b"\x07":
                topics[cid] = h.get("topic", b"?").decode(errors="replace")
            elif op == b"\x02":
                counts[cid] += 1
    return Counter({topics.get(c, f"<connection {c}>"): k for c, k in counts.items()})
