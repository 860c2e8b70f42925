"""ROS 1 bags (format 2.0) read through their own records: the fast path for
fixed-layout messages, and the chunk scan of a bag whose index is missing or damaged.

A bag is records: `u32 header length, header fields (u32 length, name=value), u32
data length, data`. The bag header (op 3) points at the index: connection records
(op 7: topic, type, definition) and chunk infos (op 6: where each chunk is, which
connections it holds). Each chunk (op 5; none, bz2 or lz4) holds message records
(op 2: connection, time) and is followed by one index record (op 4) a connection,
listing each message's time and offset in the decompressed chunk. So the fast path
decompresses the chunks that hold a wanted connection, takes the offsets from the
index records and decodes the payloads in place (layouts.py). Without an index the
chunks are walked record by record instead.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..flight import Flight, LogFormat, SourceInfo, TopicInfo
from .base import Choice
from .families import rosbags_errors
from .layouts import decode_in_buffer, decode_payloads, join_blocks
from .rosbase import Collector, add_columns, candidates, expand, header_stamp, stamp_columns

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAG, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONN = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
MAX_RECORD = 1 << 31  # a longer header or data block is damage, not data


class BagFormatError(ValueError):
    """The bag's records are not where, or what, its index says."""


def _fields(raw: bytes) -> dict[str, bytes]:
    out, pos = {}, 0
    while pos + 4 <= len(raw):
        (n,) = struct.unpack_from("<I", raw, pos)
        if pos + 4 + n > len(raw):
            raise BagFormatError("a header field runs past its header")
        name, sep, value = raw[pos + 4 : pos + 4 + n].partition(b"=")
        if not sep:
            raise BagFormatError("a header field without '='")
        out[name.decode("latin-1")] = value
        pos += 4 + n
    return out


def read_record(fh: BinaryIO, allow_short: bool = False) -> tuple[dict[str, bytes], bytes] | None:
    """The next record (header fields, data); None at a clean end of file. With
    `allow_short`, a record whose data the file cuts off comes with what there is."""
    head = fh.read(4)
    if not head:
        return None
    if len(head) < 4:
        raise BagFormatError("the file ends inside a record")
    (hlen,) = struct.unpack("<I", head)
    if hlen > MAX_RECORD:
        raise BagFormatError(f"absurd header length {hlen}")
    raw = fh.read(hlen)
    size = fh.read(4)
    if len(raw) < hlen or len(size) < 4:
        raise BagFormatError("the file ends inside a record")
    (dlen,) = struct.unpack("<I", size)
    data = fh.read(dlen)
    if len(data) < dlen and not allow_short:
        raise BagFormatError("the file ends inside a record's data")
    return _fields(raw), data


def _op(header: dict[str, bytes]) -> int:
    op = header.get("op")
    if op is None or len(op) != 1:
        raise BagFormatError("a record without its op")
    return op[0]


def _u32(header: dict[str, bytes], name: str) -> int:
    return struct.unpack("<I", header[name])[0]


def _decompress_partial(compression: bytes, data: bytes) -> bytes:
    """As much of a cut-off chunk as decompresses."""
    if compression == b"none":
        return data
    try:
        if compression == b"bz2":
            import bz2

            return bz2.BZ2Decompressor().decompress(data)
        if compression == b"lz4":
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(data)
    except (OSError, ValueError, RuntimeError, EOFError):
        return b""
    return b""


def _decompress(compression: bytes, data: bytes) -> bytes:
    if compression == b"none":
        return data
    if compression == b"bz2":
        import bz2

        return bz2.decompress(data)
    if compression == b"lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise BagFormatError(f"unknown chunk compression {compression!r}")


@dataclass
class Connection:
    topic: str
    type: str  # e.g. geometry_msgs/WrenchStamped
    definition: str


@dataclass
class BagIndex:
    connections: dict[int, Connection] = field(default_factory=dict)
    chunks: list[tuple[int, dict[int, int]]] = field(default_factory=list)  # (position, connection → count)
    start_ns: int = 0
    end_ns: int = 0

    def counts(self) -> dict[int, int]:
        out: dict[int, int] = {}
        for _, counts in self.chunks:
            for cid, n in counts.items():
                out[cid] = out.get(cid, 0) + n
        return out


def _time(raw: bytes) -> int:
    sec, nsec = struct.unpack("<II", raw)
    return sec * 1_000_000_000 + nsec


def _connection(header: dict[str, bytes], data: bytes) -> tuple[int, Connection]:
    info = _fields(data)
    return _u32(header, "conn"), Connection(header["topic"].decode(), info.get("type", b"").decode(),
                                            info.get("message_definition", b"").decode(errors="replace"))


def read_index(fh: BinaryIO) -> BagIndex:
    """The connections and chunk infos the bag header points at."""
    fh.seek(0)
    if fh.read(len(MAGIC)) != MAGIC:
        raise BagFormatError("not a ROS bag 2.0")
    rec = read_record(fh)
    if rec is None or _op(rec[0]) != OP_BAG:
        raise BagFormatError("no bag header record")
    header = rec[0]
    index_pos = struct.unpack("<Q", header["index_pos"])[0]
    n_conn, n_chunk = _u32(header, "conn_count"), _u32(header, "chunk_count")
    if index_pos == 0:
        raise BagFormatError("the bag has no index (it was not closed)")
    fh.seek(index_pos)
    index = BagIndex()
    for _ in range(n_conn + n_chunk):
        rec = read_record(fh)
        if rec is None:
            raise BagFormatError("the index ends early")
        header, data = rec
        if _op(header) == OP_CONN:
            cid, conn = _connection(header, data)
            index.connections[cid] = conn
        elif _op(header) == OP_CHUNK_INFO:
            pos = struct.unpack("<Q", header["chunk_pos"])[0]
            pairs = np.frombuffer(data, dtype="<u4").reshape(-1, 2)
            index.chunks.append((pos, {int(c): int(n) for c, n in pairs}))
            start, end = _time(header["start_time"]), _time(header["end_time"])
            index.start_ns = start if len(index.chunks) == 1 else min(index.start_ns, start)
            index.end_ns = max(index.end_ns, end)
    if not index.connections:
        raise BagFormatError("the index lists no connection")
    return index


def first_payload(fh: BinaryIO, index: BagIndex, cid: int) -> bytes | None:
    """The first message of one connection (for its frame), from the first chunk holding it."""
    for pos, counts in sorted(index.chunks):
        if cid not in counts:
            continue
        fh.seek(pos)
        rec = read_record(fh)
        if rec is None or _op(rec[0]) != OP_CHUNK:
            raise BagFormatError("a chunk is not where the index says")
        import io

        chunk = io.BytesIO(_decompress(rec[0]["compression"], rec[1]))
        while (inner := read_record(chunk)) is not None:
            if _op(inner[0]) == OP_MSG and _u32(inner[0], "conn") == cid:
                return inner[1]
    return None


def read_connections(fh: BinaryIO, index: BagIndex, wanted: dict[int, list[str]]
                     ) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """For each wanted connection (→ the fields to decode): log times (ns since the
    epoch) and float64 columns, decoded a chunk at a time through the index records."""
    parts: dict[int, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {c: [] for c in wanted}
    for pos, counts in sorted(index.chunks):
        if not any(c in counts for c in wanted):
            continue
        fh.seek(pos)
        rec = read_record(fh)
        if rec is None or _op(rec[0]) != OP_CHUNK:
            raise BagFormatError("a chunk is not where the index says")
        buf = np.frombuffer(_decompress(rec[0]["compression"], rec[1]), dtype=np.uint8)
        for _ in range(len(counts)):  # the chunk's index records follow it, one a connection
            rec = read_record(fh)
            if rec is None or _op(rec[0]) != OP_INDEX:
                raise BagFormatError("a chunk's index records are missing")
            cid = _u32(rec[0], "conn")
            if cid not in wanted:
                continue
            entries = np.frombuffer(rec[1], dtype=np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")]))
            times = entries["sec"].astype(np.int64) * 1_000_000_000 + entries["nsec"].astype(np.int64)
            offsets = entries["offset"].astype(np.int64)
            hlen = _u32_at(buf, offsets)
            dlen = _u32_at(buf, offsets + 4 + hlen)
            starts = offsets + 8 + hlen
            if starts.size and int((starts + dlen).max()) > buf.size:
                raise BagFormatError("a message runs past its chunk")
            conn = index.connections[cid]
            parts[cid].append((times, decode_in_buffer(conn.type, buf, starts, dlen, wanted[cid], "ros1")))
    return join_blocks(parts)


def _u32_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    if offsets.size and int(offsets.max()) + 4 > buf.size:
        raise BagFormatError("an index offset past its chunk")
    return buf[offsets[:, None] + np.arange(4)].copy().view("<u4").ravel().astype(np.int64)


@dataclass
class Scan:
    """What a record-by-record walk of an unindexed bag found."""

    connections: dict[int, Connection] = field(default_factory=dict)
    messages: dict[int, tuple[list[int], list[bytes]]] = field(default_factory=dict)  # conn → (times, payloads)
    stopped_at: str | None = None
    chunks: int = 0


def scan(fh: BinaryIO) -> Scan:
    """Every connection and message, walking the chunks in file order up to any damage."""
    out = Scan()
    fh.seek(0)
    if fh.read(len(MAGIC)) != MAGIC:
        raise BagFormatError("not a ROS bag 2.0")
    while True:
        where = fh.tell()
        try:
            rec = read_record(fh, allow_short=True)
            if rec is None:
                break
            header, data = rec
            op = _op(header)
            if op == OP_CHUNK:
                import io

                whole = len(data) == _u32(header, "size") or header["compression"] != b"none"
                try:
                    chunk = _decompress(header["compression"], data)
                except (OSError, ValueError, RuntimeError, EOFError):
                    chunk, whole = _decompress_partial(header["compression"], data), False
                _walk(io.BytesIO(chunk), out)
                out.chunks += 1
                if not whole or len(chunk) < _u32(header, "size"):
                    raise BagFormatError("the file ends inside a chunk")
            elif op in (OP_CONN, OP_MSG):
                _take(header, data, out)
        except (BagFormatError, KeyError, struct.error, OSError, ValueError, EOFError) as exc:
            out.stopped_at = f"offset {where}: {exc}"
            break
    return out


def _walk(fh: BinaryIO, out: Scan) -> None:
    """The records of one chunk, up to the first that does not parse (a cut-off chunk)."""
    try:
        while (rec := read_record(fh)) is not None:
            _take(*rec, out)
    except (BagFormatError, KeyError, struct.error):
        return


def _take(header: dict[str, bytes], data: bytes, out: Scan) -> None:
    op = _op(header)
    if op == OP_CONN:
        cid, conn = _connection(header, data)
        out.connections.setdefault(cid, conn)
    elif op == OP_MSG:
        cid = _u32(header, "conn")
        sec, nsec = struct.unpack("<II", header["time"])
        times, payloads = out.messages.setdefault(cid, ([], []))
        times.append(sec * 1_000_000_000 + nsec)
        payloads.append(data)


def ros2_type_name(type_name: str) -> str:
    pkg, _, name = type_name.partition("/")
    return f"{pkg}/msg/{name}" if "/msg/" not in type_name else type_name


class ScannedBag:
    """A ROS 1 bag whose index is missing or damaged (rosbags will not open it), read
    by walking its chunks record by record, up to any damage."""

    format = LogFormat.ROS1_BAG_SCANNED

    def __init__(self, path: Path, time: str = "log", why: str = "") -> None:
        self.path = path
        self.time = time
        with path.open("rb") as fh:
            self._scan = scan(fh)
        if not self._scan.connections:
            raise BagFormatError("no connection record could be read")
        counts = sum(len(t) for t, _ in self._scan.messages.values())
        self.warnings = [f"{path}: the bag's index is missing or damaged ({why or 'no index'}): read by scanning "
                         f"its {self._scan.chunks} chunks"]
        self.recovered = {"messages_read": counts, "chunks_read": self._scan.chunks,
                          "stopped_at": self._scan.stopped_at}
        if self._scan.stopped_at:
            self.warnings.append(f"reading stopped at damage in the bag ({self._scan.stopped_at})")
        times = [t for ts, _ in self._scan.messages.values() for t in (ts[0], ts[-1]) if ts]
        self.origin = min(times) if times else 0
        self._end = max(times) if times else 0

    def topics(self) -> list[TopicInfo]:
        by_topic: dict[str, tuple[str, list[int]]] = {}
        for cid, conn in self._scan.connections.items():
            entry = by_topic.setdefault(conn.topic, (conn.type, []))
            entry[1].extend(self._scan.messages.get(cid, ([], []))[0])
        out = []
        for topic, (type_name, times) in sorted(by_topic.items()):
            first, last = (min(times), max(times)) if times else (None, None)
            span = (last - first) * 1e-9 if first is not None and last is not None else 0.0
            rate = (len(times) - 1) / span if len(times) > 1 and span > 1e-3 else None
            out.append(TopicInfo(topic, type_name, len(times), first, last, rate))
        return out

    def candidates(self, role: str) -> list[Choice]:
        return candidates({(c.topic, c.type) for c in self._scan.connections.values()}, role)

    def read(self, choices: dict[str, Choice]) -> Flight:
        from .layouts import supports

        topics = {c.topic for c in self._scan.connections.values()}
        collector = Collector.for_choices(choices, topics, str(self.path), self.time)
        wanted = collector.wanted
        store = None
        for cid, conn in sorted(self._scan.connections.items()):
            if conn.topic not in wanted or cid not in self._scan.messages:
                continue
            times, payloads = self._scan.messages[cid]
            t = np.asarray(times, dtype=np.int64)
            items = wanted[conn.topic]
            if all(supports(conn.type, "ros1", f, r) for r, f, _ in items):
                names = [n for _, f, _ in items for n in expand(f)] + stamp_columns(conn.type)
                try:
                    cols = decode_payloads(conn.type, payloads, names, "ros1")
                except (ValueError, KeyError):
                    cols = None
                if cols is not None:
                    if self.time == "header" and "sec" in cols:
                        collector.note_offsets(conn.topic, t, cols)
                        t = cols["sec"].astype(np.int64) * 1_000_000_000 + cols["nanosec"].astype(np.int64)
                        add_columns(collector, items, t - self.origin, cols)
                    else:
                        add_columns(collector, items, t - self.origin, cols, conn.topic, self.origin)
                    continue
            store = store or _typestore_for(self._scan.connections.values())
            msgtype = ros2_type_name(conn.type)
            for stamp, data in zip(times, payloads):
                try:
                    msg = store.deserialize_ros1(data, msgtype)
                except rosbags_errors():  # one bad message is skipped
                    continue
                header = header_stamp(msg)
                collector.note_offset(conn.topic, stamp, header)
                when = (header or stamp) if self.time == "header" else stamp
                collector.add(conn.topic, msg, when - self.origin, header - self.origin if header else None)
        warnings = list(self.warnings)
        frame = None
        if (topic := collector.topic_of("velocity")) is not None:
            from .layouts import velocity_frame

            first = next(((self._scan.messages[cid][1][0], c.type) for cid, c in sorted(self._scan.connections.items())
                          if c.topic == topic and self._scan.messages.get(cid, ([], []))[1]), None)
            frame = (velocity_frame(first[0], first[1], "ros1") if first else None, topic)
        signals = collector.signals(warnings, frame)
        source = SourceInfo(str(self.path), self.format, self.origin, (self._end - self.origin) * 1e-9,
                            self.topics(), self.recovered, warnings, collector.clock_offsets,
                            collector.stamp_aligned, collector.own_clock)
        return Flight(source, signals)


def _typestore_for(connections) -> Any:
    """ROS 1 types, with the bag's own definitions registered (custom messages too)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    for conn in connections:
        if conn.definition:
            try:
                store.register(get_types_from_msg(conn.definition, ros2_type_name(conn.type)))
            except rosbags_errors():  # a definition rosbags cannot parse: its messages are skipped
                continue
    return store
