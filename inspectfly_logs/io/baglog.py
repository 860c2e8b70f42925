"""ROS bags: ROS 1 `.bag` files, ROS 2 bag directories (SQLite3 or MCAP storage, split
over several files) and a lone `.db3`, through rosbags' AnyReader and its typestores
(custom message definitions embedded in the log included).

A ROS 2 bag directory that rosbags cannot open (no `metadata.yaml`, a definition it
cannot parse, a serialization that is not CDR) is read from its MCAP storage files
instead, when it has any.

The fast path for SQLite3 storage: the wanted topics' rows are selected straight from
the `messages` table, a batch at a time, and fixed-layout CDR messages decoded in bulk
(layouts.decode_payloads); any surprise leaves the topic to rosbags.
"""

from __future__ import annotations

import struct
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UnreadableLog
from ..flight import Flight, LogFormat, SourceInfo, TopicInfo
from .base import Choice
from .families import rosbags_errors
from .rosbase import (
    Collector,
    add_columns,
    candidates,
    expand,
    frame_of,
    header_stamp,
    stamp_columns,
)


def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


class BagLog:
    """A ROS 1 bag, a ROS 2 bag directory or a lone `.db3` behind the reader interface."""

    def __init__(self, path: Path, time: str = "log") -> None:
        self.path = path
        self.time = time
        self.warnings: list[str] = []
        self.recovered: dict[str, Any] | None = None
        self.decoded_fast: set[str] = set()  # the topics the fast path decoded
        self._ros1_index: Any = None
        self._damaged = False  # rosbags could not open it: the fast path only
        if not ((path.is_file() and self._open_ros1_index()) or (path.is_dir() and self._open_metadata())):
            from rosbags.highlevel import AnyReader  # (0.1–0.2 s to import: only where the bag needs it)

            try:
                with AnyReader([path], default_typestore=typestore()) as reader:
                    self.format = LogFormat.ROS1_BAG if reader.is2 is False else LogFormat.ROS2_BAG
                    self._connections = [(c.topic, c.msgtype, c.msgcount) for c in reader.connections]
                    self._start, self._end = reader.start_time, reader.end_time
            except rosbags_errors() as exc:  # rosbags raises many kinds; all mean "cannot open"
                why = f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}" if str(exc) else type(exc).__name__
                if not (path.is_file() and self._open_damaged_sqlite(why)):  # a directory: its files, by open_bag
                    raise UnreadableLog(f"{path}: not a readable bag ({why})", reason=why) from None
            if self.format == LogFormat.ROS2_BAG and path.is_dir():
                self.format = LogFormat.ROS2_BAG_DIR
        # A damaged metadata.yaml can leave a topic without its type (`type:` and nothing
        # after, which rosbags takes as None): such a topic cannot be decoded, and is left out.
        untyped = sorted(str(t) for t, ty, _ in self._connections if not (isinstance(ty, str) and ty))
        if untyped:
            self.warnings.append(f"the bag gives no message type for {', '.join(untyped)}: left out")
            self._connections = [c for c in self._connections if isinstance(c[1], str) and c[1]]

    def _open_metadata(self) -> bool:
        """A ROS 2 bag directory's topics, counts and span from its metadata.yaml, as
        rosbags takes them, without rosbags: SQLite3 storage (rosbags counts every
        message with a join to open one, a second at 30 minutes), or one MCAP file that
        opens by its summary (rosbags' type store and reader cost 0.2–0.3 s a log, and
        the fast path reads the file itself). False: anything else (compressed, split
        MCAP, damaged, unreadable), for rosbags."""
        import yaml

        try:
            info = yaml.safe_load((self.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            files = [self.path / f for f in info["relative_file_paths"]]
            storage = info.get("storage_identifier")
            if info.get("compression_format") or not files or not all(f.is_file() for f in files):
                return False
            if storage == "sqlite3":
                if not all(f.suffix == ".db3" for f in files):
                    return False
            elif storage != "mcap" or len(files) != 1 or files[0].suffix != ".mcap" or self._mcap_storage is None:
                return False
            start = int(info["starting_time"]["nanoseconds_since_epoch"])
            end = start + int(info["duration"]["nanoseconds"]) + 1  # exclusive, as rosbags reads it
            connections = [(t["topic_metadata"]["name"], t["topic_metadata"]["type"], int(t["message_count"]))
                           for t in info["topics_with_message_count"]]
        except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
            return False
        self.format = LogFormat.ROS2_BAG_DIR
        self._connections = connections
        self._start, self._end = start, end
        return True

    def _open_damaged_sqlite(self, why: str) -> bool:
        """SQLite3 storage rosbags will not open (a damaged page): its topics from the
        `topics` table, its messages counted in time order up to the damage. Only the
        fast path's types can then be read."""
        import sqlite3

        files = self._sqlite_files()
        if not files:
            return False
        connections: dict[str, list] = {}
        start = end = None
        stop = None
        for db in files:
            try:
                con = sqlite3.connect(f"file:{db}?mode=ro&immutable=1", uri=True)
                names = {i: (n, t) for i, n, t in con.execute("SELECT id, name, type FROM topics")}
            except sqlite3.Error:
                return False
            try:
                for topic_id, stamp in con.execute("SELECT topic_id, timestamp FROM messages ORDER BY timestamp"):
                    name, type_name = names.get(topic_id, ("", ""))
                    connections.setdefault(name, [name, type_name, 0])[2] += 1
                    start = stamp if start is None else min(start, stamp)
                    end = stamp if end is None else max(end, stamp)
            except sqlite3.DatabaseError as exc:
                stop = f"{db.name}: {exc}"
            finally:
                con.close()
            for name, type_name in names.values():
                connections.setdefault(name, [name, type_name, 0])
        if start is None or end is None:
            return False
        self.format = LogFormat.ROS2_BAG
        self._connections = [tuple(c) for c in connections.values()]
        self._start, self._end = start, end
        self._damaged = True
        self.warnings.append(f"rosbags could not open the bag ({why}): read from its SQLite3 tables"
                             + (f" up to a damaged page ({stop})" if stop else ""))
        return True

    def _open_ros1_index(self) -> bool:
        """A ROS 1 bag's topics and span from its own index (rosbags reads every index
        entry, message by message, to open one); False: not one, or its index is unusable."""
        from .ros1bag import MAGIC, BagFormatError, read_index, ros2_type_name

        try:
            with self.path.open("rb") as fh:
                if fh.read(len(MAGIC)) != MAGIC:
                    return False
                index = read_index(fh)
        except (BagFormatError, OSError, KeyError, struct.error, ValueError):
            return False
        counts = index.counts()
        self.format = LogFormat.ROS1_BAG
        self._ros1_index = index
        self._connections = [(c.topic, ros2_type_name(c.type), counts.get(cid, 0))
                             for cid, c in sorted(index.connections.items())]
        self._start, self._end = index.start_ns, index.end_ns
        return True

    @property
    def origin(self) -> int:
        return int(self._start)

    def _fast_frame(self, topic: str) -> str | None:
        """The frame of a velocity topic read fast, from its first payload (no library pass for it)."""
        from .layouts import velocity_frame

        try:
            if self._ros1_index is not None:
                from .ros1bag import first_payload

                cids = [cid for cid, c in self._ros1_index.connections.items() if c.topic == topic]
                with self.path.open("rb") as fh:
                    payload = first_payload(fh, self._ros1_index, cids[0]) if cids else None
                kind = self._ros1_index.connections[cids[0]].type if cids else ""
                return velocity_frame(payload, kind, "ros1") if payload else None
            if (storage := self._mcap_storage) is not None:
                return storage._first_frame(topic)
            import sqlite3

            kind = next((ty for t, ty, _ in self._connections if t == topic), "")
            for db in self._sqlite_files():
                con = sqlite3.connect(f"file:{db}?mode=ro&immutable=1", uri=True)
                try:
                    row = con.execute("SELECT m.data FROM messages m JOIN topics t ON m.topic_id = t.id "
                                      "WHERE t.name = ? ORDER BY m.id LIMIT 1", (topic,)).fetchone()
                finally:
                    con.close()
                if row is not None:
                    return velocity_frame(row[0], kind, "cdr")
        except rosbags_errors():  # no frame to be had this way
            return None
        return None

    def _sqlite_files(self) -> list[Path]:
        if self.path.is_file():
            return [self.path] if self.path.suffix == ".db3" else []
        files = storage_files(self.path)
        return files if files and all(f.suffix == ".db3" for f in files) else []

    @cached_property
    def _mcap_storage(self) -> Any:
        """The one MCAP storage file of a ROS 2 bag directory, opened once (its summary
        read for the fast path and the velocity's frame alike); None: another storage,
        split, or damaged (rosbags then says what it can read)."""
        files = storage_files(self.path) if self.path.is_dir() else []
        if len(files) != 1 or files[0].suffix != ".mcap":
            return None
        from .mcaplog import McapLog

        try:
            storage = McapLog(files[0], self.time)
        except (UnreadableLog, OSError):
            return None
        return storage if storage.recovered is None else None

    def _read_fast_mcap(self, storage: Any, collector: Collector) -> set[str]:
        """MCAP storage through the MCAP fast path (rosbags decodes it message by message),
        on the bag's clock; the topics left over, for rosbags."""
        left = storage._decode_fast(collector, origin=self.origin)
        if storage.bad_chunks:
            self.warnings.append(f"{len(storage.bad_chunks)} damaged chunks were skipped: "
                                 + "; ".join(storage.bad_chunks[:3]))
        return left

    def _read_fast(self, collector: Collector) -> set[str]:
        """Bulk-decode the fixed-layout topics (SQLite3 storage, or a ROS 1 bag through its
        index records); return the topics left over for rosbags."""
        if self.format == LogFormat.ROS1_BAG:
            return self._read_fast_ros1(collector)
        from .layouts import supports

        wanted = collector.wanted
        if (storage := self._mcap_storage) is not None:
            return self._read_fast_mcap(storage, collector)
        files = self._sqlite_files()
        types = {t: ty for t, ty, _ in self._connections}
        fast = {topic for topic, items in wanted.items()
                if all(supports(types.get(topic, ""), "cdr", f, r) for r, f, _ in items)}
        if not files or self.time == "header" or not fast:
            return set(wanted)
        done: set[str] = set()
        damage: list[str] = []
        for topic in sorted(fast):
            columns = [c for _, fields, _ in wanted[topic] for c in expand(fields)] + stamp_columns(types[topic])
            blocks = []
            try:
                for f in files:
                    for b in _sqlite_rows(f, topic, types[topic], columns):  # kept as they come: damage may follow
                        blocks.append(b)
            except DamagedPage as exc:  # what came before the damaged page is kept, and said below
                damage.append(str(exc))
            except rosbags_errors():  # any other surprise in the file: rosbags reads this topic instead
                continue
            if blocks:  # in time order, as rosbags gives them (a stable sort: ties stay in table order)
                t = np.concatenate([b[0] for b in blocks])
                values = {n: np.concatenate([b[1][n] for b in blocks]) for n in blocks[0][1]}
                blocks.clear()  # one copy at a time: memory
                if np.any(np.diff(t) < 0):
                    order = np.argsort(t, kind="stable")
                    t, values = t[order], {n: v[order] for n, v in values.items()}
                add_columns(collector, wanted[topic], t - self.origin, values, topic, self.origin)
            done.add(topic)
        if damage:
            self._stopped(f"a damaged page ({'; '.join(damage)})")
        return set(wanted) - done

    def _stopped(self, where: str) -> None:
        """Reading stopped at damage: said once a cause, and kept in `recovered`."""
        self.warnings.append(f"reading stopped at damage in the bag: {where}")
        before = (self.recovered or {}).get("stopped_at")
        self.recovered = {**(self.recovered or {}), "stopped_at": f"{before}; then {where}" if before else where}

    def _read_fast_ros1(self, collector: Collector) -> set[str]:
        from . import ros1bag
        from .layouts import supports

        wanted = collector.wanted
        if self.time == "header":
            return set(wanted)
        try:
            with self.path.open("rb") as fh:
                index = self._ros1_index or ros1bag.read_index(fh)
                conns = {cid: c for cid, c in index.connections.items() if c.topic in wanted and
                         all(supports(c.type, "ros1", f, r) for r, f, _ in wanted[c.topic])}
                topics = {c.topic for c in conns.values()}
                # a topic is read fast only if every one of its connections can be
                topics -= {c.topic for cid, c in index.connections.items() if cid not in conns}
                cols = {cid: [n for _, f, _ in wanted[c.topic] for n in expand(f)] + stamp_columns(c.type)
                        for cid, c in conns.items() if c.topic in topics}
                decoded = ros1bag.read_connections(fh, index, cols)
        except rosbags_errors():  # any surprise in the file: rosbags reads it instead
            return set(wanted)
        for cid in cols:
            if cid in decoded:
                t, values = decoded[cid]
                topic = index.connections[cid].topic
                add_columns(collector, wanted[topic], t - self.origin, values, topic, self.origin)
        return set(wanted) - topics

    def topics(self) -> list[TopicInfo]:
        span = (self._end - self._start) * 1e-9
        by_topic: dict[str, tuple[str, int]] = {}
        for topic, msgtype, count in self._connections:
            prev = by_topic.get(topic, (msgtype, 0))
            by_topic[topic] = (msgtype, prev[1] + count)
        return [TopicInfo(t, ty, n, self._start, self._end, (n - 1) / span if n > 1 and span > 1e-3 else None)
                for t, (ty, n) in sorted(by_topic.items())]

    def candidates(self, role: str) -> list[Choice]:
        return candidates({(t, ty) for t, ty, _ in self._connections}, role)

    def read(self, choices: dict[str, Choice]) -> Flight:

        topics = {t for t, _, _ in self._connections}
        collector = Collector.for_choices(choices, topics, str(self.path), self.time)
        velocity_topic = collector.topic_of("velocity")
        frame: str | None = None
        undecodable = 0
        left = self._read_fast(collector)
        self.decoded_fast = set(collector.wanted) - left
        if velocity_topic is not None and velocity_topic not in left:
            frame = self._fast_frame(velocity_topic)
        if self._damaged and left:
            self.warnings.append("not read from the damaged bag (their types need rosbags): " + ", ".join(sorted(left)))
        elif not self._damaged and (left or (velocity_topic is not None and frame is None)):
            frame, undecodable = self._read_library(collector, left, velocity_topic, frame)
        if self.recovered is not None:
            self.recovered["messages_read"] = collector.count()
        if undecodable:
            self.warnings.append(f"{undecodable} messages could not be decoded and were skipped")
        signals = collector.signals(self.warnings, (frame, velocity_topic) if velocity_topic is not None else None)
        source = SourceInfo(str(self.path), self.format, self.origin, (self._end - self._start) * 1e-9,
                            self.topics(), self.recovered, list(self.warnings), collector.clock_offsets,
                            collector.stamp_aligned, collector.own_clock)
        return Flight(source, signals)


    def _read_library(self, collector: Collector, left: set[str], velocity_topic: str | None,
                      frame: str | None) -> tuple[str | None, int]:
        """The topics the fast paths left, message by message through rosbags (and the
        velocity's first message, for its frame, if not known yet). Returns (frame,
        messages that could not be decoded); damage stops it and is said."""
        from rosbags.highlevel import AnyReader

        undecodable = 0
        try:
            with AnyReader([self.path], default_typestore=typestore()) as reader:
                conns = [c for c in reader.connections if c.topic in left or
                         (c.topic == velocity_topic and frame is None)]
                for conn, timestamp, raw in reader.messages(connections=conns):
                    if conn.topic not in left:  # read fast: its first message only, for the frame
                        if frame is None:
                            frame = frame_of(reader.deserialize(raw, conn.msgtype)) or ""
                        if not any(c.topic in left for c in conns):
                            break
                        continue
                    try:
                        msg = reader.deserialize(raw, conn.msgtype)
                    except rosbags_errors():  # one bad message is skipped, and counted
                        undecodable += 1
                        continue
                    header = header_stamp(msg)
                    collector.note_offset(conn.topic, timestamp, header)
                    stamp = (header or timestamp) if self.time == "header" else timestamp
                    if frame is None and conn.topic == velocity_topic:
                        frame = frame_of(msg) or ""
                    collector.add(conn.topic, msg, stamp - self.origin, header - self.origin if header else None)
        except rosbags_errors() as exc:  # damage: keep what was read, and say so
            self._stopped(f"{type(exc).__name__}: {exc}".splitlines()[0][:200])
        return frame, undecodable


SQL_BATCH = 100_000  # rows decoded at a time: memory stays bounded on long bags


class DamagedPage(Exception):
    """SQLite found a damaged page part-way: the rows before it were read."""


def _sqlite_rows(db: Path, topic: str, msgtype: str, columns: list[str]):
    """(log times, columns) of one topic's rows, a batch at a time, read-only. At a
    damaged page the batch it falls in is read again row by row up to it, those rows
    yielded, and DamagedPage raised."""
    import sqlite3

    from . import layouts

    def block(rows: list) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        times = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
        return times, layouts.decode_payloads(msgtype, [r[1] for r in rows], columns)

    query = "SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY id"  # table order: no sort in SQL
    con = sqlite3.connect(f"file:{db}?mode=ro&immutable=1", uri=True)
    try:
        ids = [r[0] for r in con.execute("SELECT id FROM topics WHERE name = ? AND serialization_format = 'cdr'",
                                         (topic,))]
        for topic_id in ids:
            read = 0
            try:
                cur = con.execute(query, (topic_id,))
                while rows := cur.fetchmany(SQL_BATCH):
                    yield block(rows)
                    read += len(rows)
            except sqlite3.DatabaseError as exc:
                rows = []
                try:
                    for i, row in enumerate(con.execute(query, (topic_id,))):
                        if i >= read:
                            rows.append(row)
                except sqlite3.DatabaseError:
                    pass
                if rows:
                    yield block(rows)
                raise DamagedPage(f"{db.name}: {exc}, after {read + len(rows)} rows of {topic}") from None
    finally:
        con.close()


def storage_files(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.suffix in (".mcap", ".db3") and p.is_file())


def open_bag(path: Path, time: str = "log") -> Any:
    """A bag reader; a ROS 2 directory rosbags cannot open falls back to its storage
    files, a ROS 1 bag without a usable index to the scan of its chunks."""
    try:
        return BagLog(path, time)
    except UnreadableLog as first:
        if path.is_file():
            from .ros1bag import BagFormatError, ScannedBag

            try:
                return ScannedBag(path, time, first.reason)
            except (BagFormatError, OSError):
                raise first from None
        if not path.is_dir():
            raise
        files = storage_files(path)
        if not files:
            raise UnreadableLog(f"{path}: a directory without a readable bag ({first})") from None
        from .mcaplog import McapLog

        parts = [McapLog(p, time) if p.suffix == ".mcap" else BagLog(p, time) for p in files]
        if len(parts) > 1:
            return SplitLog(path, parts, f"rosbags could not open it: {first}")
        parts[0].warnings.append(f"{path}: read from its storage file {files[0].name} ({first})")
        return parts[0]


class SplitLog:
    """A bag split over several storage files, read file by file and joined on one clock."""

    format = LogFormat.ROS2_BAG_FILES

    def __init__(self, path: Path, parts: list, why: str) -> None:
        self.path = path
        self.parts = parts
        self.warnings = [f"{path}: read from its {len(parts)} storage files ({why})"]
        self.origin = min(p.origin for p in parts)

    def topics(self) -> list[TopicInfo]:
        merged: dict[str, list[TopicInfo]] = {}
        for part in self.parts:
            for t in part.topics():
                merged.setdefault(t.name, []).append(t)
        out = []
        for name, infos in sorted(merged.items()):
            count = sum(i.count for i in infos)
            first = min(i.first_ns for i in infos if i.first_ns is not None)
            last = max(i.last_ns for i in infos if i.last_ns is not None)
            rate = (count - 1) / ((last - first) * 1e-9) if count > 1 and last - first > 1_000_000 else None
            out.append(TopicInfo(name, infos[0].type, count, first, last, rate))
        return out

    def candidates(self, role: str) -> list[Choice]:
        seen: dict[str, Choice] = {}
        for part in self.parts:
            for c in part.candidates(role):
                seen.setdefault(str(c.selector), c)
        return sorted(seen.values(), key=lambda c: c.selector.path)

    def read(self, choices: dict[str, Choice]) -> Flight:
        from ..flight import Signal

        pieces: dict[str, list[Signal]] = {}
        warnings = list(self.warnings)
        offsets: dict[str, float] = {}
        aligned: list[str] = []
        own: set[str] = set()
        for part in self.parts:
            have = {t.name for t in part.topics()}
            mine = {r: c for r, c in choices.items() if any(c.selector.path.startswith(h) for h in have)}
            if not mine:
                continue
            flight = part.read(mine)
            shift = part.origin - self.origin
            for role, sig in flight.signals.items():
                pieces.setdefault(role, []).append(Signal(sig.t_ns + shift, sig.values, sig.unit, sig.selector))
            warnings += flight.source.warnings
            offsets.update(flight.source.clock_offsets)
            aligned += [t for t in flight.source.stamp_aligned if t not in aligned]
            own.update(flight.source.own_clock)
        signals = {}
        for role, sigs in pieces.items():
            t = np.concatenate([s.t_ns for s in sigs])
            v = np.concatenate([s.values for s in sigs])
            order = np.argsort(t, kind="stable")
            signals[role] = Signal(t[order], v[order], sigs[0].unit, sigs[0].selector)
        end = max(t.last_ns for t in self.topics() if t.last_ns is not None)
        source = SourceInfo(str(self.path), self.format, self.origin, (end - self.origin) * 1e-9, self.topics(),
                            None, warnings, offsets, aligned, sorted(own))
        return Flight(source, signals)
