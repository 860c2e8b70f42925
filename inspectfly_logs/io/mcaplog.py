"""MCAP logs: ROS 2 (`ros2msg`/`cdr`), ROS 1 (`ros1msg`/`ros1`) and JSON channels,
through the `mcap` library.

Topics come from the file's summary; without one (a truncated or damaged file) the
file is scanned in order up to the damage, and what was recovered is said. Messages
are decoded with the library's ROS decoders (mcap-ros2-support, mcap-ros1-support).
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UnreadableLog
from ..flight import STATE_NAMES, Flight, LogFormat, SourceInfo, TopicInfo
from .base import Choice
from .families import mcap_errors
from .rosbase import (
    Collector,
    add_columns,
    candidates,
    expand,
    frame_of,
    header_stamp,
    stamp_columns,
)
from .rosmsg import DEFINITIONS


class McapLog:
    """An MCAP file behind the reader interface."""

    format = LogFormat.MCAP

    def __init__(self, path: Path, time: str = "log") -> None:
        self.path = path
        self.time = time
        self.warnings: list[str] = []
        self.recovered: dict[str, Any] | None = None
        self.channels: dict[int, tuple[str, str, str]] = {}  # id → (topic, schema name, encoding)
        self.counts: dict[int, int] = {}
        self.first: dict[int, int] = {}
        self.last: dict[int, int] = {}
        self._records = 1
        self._summary: Any = None
        self.bad_chunks: list[str] = []  # chunks skipped: a failed CRC or decompression
        self.decoded_fast: set[str] = set()  # the topics the fast path decoded
        if not self._from_summary():
            self._scan()
        if self._records == 0:
            raise UnreadableLog(f"{path}: not one valid MCAP record could be read")
        if not self.channels:  # a valid MCAP with nothing in it: info lists nothing, analyze finds no force
            where = f" (damaged: {self.recovered['stopped_at']})" if self.recovered else ""
            self.warnings.append(f"an MCAP file without any channel or message{where}")

    # -- what is in the file ----------------------------------------------------
    def _from_summary(self) -> bool:
        from mcap.reader import make_reader

        try:
            with self.path.open("rb") as fh:
                summary = make_reader(fh).get_summary()
        except mcap_errors():
            return False
        if summary is None or summary.statistics is None:
            return False
        self._summary = summary
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            self.channels[cid] = (ch.topic, schema.name if schema else "", ch.message_encoding)
            self.counts[cid] = summary.statistics.channel_message_counts.get(cid, 0)
        # Per-channel first and last times, to the chunk: from the chunk indexes.
        for chunk in summary.chunk_indexes:
            for cid in chunk.message_index_offsets:
                self.first[cid] = min(self.first.get(cid, chunk.message_start_time), chunk.message_start_time)
                self.last[cid] = max(self.last.get(cid, chunk.message_end_time), chunk.message_end_time)
        self._span = (summary.statistics.message_start_time, summary.statistics.message_end_time)
        return True

    def _in_order(self) -> Iterator[tuple[Any, Any, Any]]:
        """(schema, channel, message) in file order, up to the damage (which raises). A
        chunk that fails its CRC or decompression is skipped (said in `bad_chunks`) and
        the walk goes on: its length still leads to the next record."""
        from mcap.records import Channel, Chunk, Message, Schema
        from mcap.stream_reader import StreamReader, breakup_chunk

        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        self.bad_chunks = []
        with self.path.open("rb") as fh:
            for outer in StreamReader(fh, skip_magic=False, emit_chunks=True, validate_crcs=False).records:
                self._records += 1
                if isinstance(outer, Chunk):
                    try:
                        inner = breakup_chunk(outer, validate_crc=True)
                    except mcap_errors() as exc:  # the codecs' and the CRC's errors alike
                        self.bad_chunks.append(f"a chunk of {outer.message_start_time}–{outer.message_end_time} ns "
                                               f"({type(exc).__name__})")
                        continue
                else:
                    inner = [outer]
                for record in inner:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                        yield schemas.get(record.schema_id), record, None
                    elif isinstance(record, Message) and record.channel_id in channels:
                        ch = channels[record.channel_id]
                        yield schemas.get(ch.schema_id), ch, record

    def _scan(self) -> None:
        """Read the file in order up to the damage: channels, counts, first and last times."""
        n = 0
        stop = None
        self._records = 0
        try:
            for schema, channel, message in self._in_order():
                cid = channel.id
                self.channels.setdefault(cid, (channel.topic, schema.name if schema else "", channel.message_encoding))
                if message is None:
                    continue
                self.counts[cid] = self.counts.get(cid, 0) + 1
                self.first.setdefault(cid, message.log_time)
                self.last[cid] = message.log_time
                n += 1
        except mcap_errors() as exc:
            stop = _stopped_at(exc)
        times = list(self.first.values()) + list(self.last.values())
        self._span = (min(times), max(times)) if times else (0, 0)
        if stop is not None or n == 0:
            self.recovered = {"messages": n, "t_first_ns": self._span[0] if n else None,
                              "t_last_ns": self._span[1] if n else None,
                              "stopped_at": stop or "no summary: the file was read in order"}
            if stop is not None and n:
                self.warnings.append(f"damaged MCAP: read {n} messages "
                                     f"({(self._span[1] - self._span[0]) * 1e-9:.2f} s) up to the damage ({stop})")

    @property
    def origin(self) -> int:
        return int(self._span[0])

    def topics(self) -> list[TopicInfo]:
        by_topic: dict[str, list[int]] = {}
        for cid, (topic, _, _) in self.channels.items():
            by_topic.setdefault(topic, []).append(cid)
        out = []
        for topic, cids in sorted(by_topic.items()):
            count = sum(self.counts.get(c, 0) for c in cids)
            firsts = [self.first[c] for c in cids if c in self.first]
            lasts = [self.last[c] for c in cids if c in self.last]
            first = min(firsts) if firsts else self._span[0]
            last = max(lasts) if lasts else self._span[1]
            rate = (count - 1) / ((last - first) * 1e-9) if count > 1 and last - first > 1_000_000 else None
            out.append(TopicInfo(topic, self.channels[cids[0]][1] or self.channels[cids[0]][2], count,
                                 int(first), int(last), rate))
        return out

    def candidates(self, role: str) -> list[Choice]:
        return candidates({(v[0], v[1]) for v in self.channels.values()}, role)

    # -- reading ----------------------------------------------------------------
    def read(self, choices: dict[str, Choice]) -> Flight:
        topics = {v[0] for v in self.channels.values()}
        collector = Collector.for_choices(choices, topics, str(self.path), self.time)
        slow = self._decode_fast(collector)
        if slow:
            self._decode(collector, slow)
        if self.bad_chunks:
            self.warnings.append(f"{len(self.bad_chunks)} damaged chunks (a failed CRC or decompression) were "
                                 f"skipped and the records after them read: {'; '.join(self.bad_chunks[:3])}")
            self.recovered = {**(self.recovered or {}), "chunks_skipped": len(self.bad_chunks),
                              "skipped": self.bad_chunks[:20]}
        frame = None
        if (topic := collector.topic_of("velocity")) is not None:
            frame = (self._first_frame(topic), topic)
        signals = collector.signals(self.warnings, frame)
        span = self._span
        source = SourceInfo(str(self.path), LogFormat.MCAP, self.origin, (span[1] - span[0]) * 1e-9, self.topics(),
                            self.recovered, list(self.warnings), collector.clock_offsets,
                            collector.stamp_aligned, collector.own_clock)
        return Flight(source, signals)

    def _decode_fast(self, collector: Collector, origin: int | None = None) -> set[str]:
        """Bulk-decode the fixed-layout topics (mcapfast.py); return the topics left over.
        `origin`: the clock's zero the times are taken from (a bag's, for its storage file)."""
        from . import mcapfast
        from .layouts import supports

        origin = self.origin if origin is None else origin

        wanted = collector.wanted
        if self._summary is None or not self._summary.chunk_indexes or self.time == "header":
            return set(wanted)
        fast = {}
        for topic, items in wanted.items():
            ids = [cid for cid, ch in self.channels.items() if ch[0] == topic]
            if len(ids) == 1 and all(supports(self.channels[ids[0]][1], self.channels[ids[0]][2], f, r)
                                     for r, f, _ in items):
                fast[ids[0]] = topic
        if not fast:
            return set(wanted)
        columns = {cid: [c for _, fields, _ in wanted[topic] for c in expand(fields)]
                   + stamp_columns(self.channels[cid][1]) for cid, topic in fast.items()}
        bad: list[str] = []
        try:
            with self.path.open("rb") as fh:
                decoded = mcapfast.read_channels(fh, self._summary, {c: self.channels[c][1:] for c in fast}, columns,
                                                 bad)
        except mcap_errors():  # any surprise in the file: the library reads it instead
            return set(wanted)
        self.bad_chunks += [b for b in bad if b not in self.bad_chunks]
        for cid, topic in fast.items():
            if cid in decoded:
                times, values = decoded.pop(cid)  # one channel's columns at a time: memory
                add_columns(collector, wanted[topic], times - origin, values, topic, origin)
        self.decoded_fast = set(fast.values())
        return set(wanted) - set(fast.values())

    def _decode(self, collector: Collector, topics: set[str] | None = None) -> None:
        """Decode message by message with the library (for the topics given, or all)."""
        from mcap.reader import make_reader

        wanted = {t: v for t, v in collector.wanted.items() if topics is None or t in topics}
        factory = RosDecoders()
        decoders: dict[int, Any] = {}
        counted = {"undecodable": 0}

        def take(iterator) -> None:
            for schema, channel, message in iterator:
                if message is None or channel.topic not in wanted:
                    continue
                msg = self._decoded(factory, decoders, schema, channel, message)
                if msg is None:
                    counted["undecodable"] += 1
                    continue
                stamp, header = message.log_time, header_stamp(msg)
                collector.note_offset(channel.topic, stamp, header)
                if self.time == "header":
                    stamp = header or stamp
                collector.add(channel.topic, msg, stamp - self.origin, header - self.origin if header else None)

        try:
            indexed = self.recovered is None and not self.bad_chunks
            if indexed:  # the library's indexed reader, in log-time order ...
                try:
                    with self.path.open("rb") as fh:
                        take(make_reader(fh).iter_messages(topics=list(wanted)))
                except mcap_errors():  # ... and on a damaged chunk, the walk below from the start
                    collector.reset(set(wanted))
                    counted["undecodable"] = 0
                    indexed = False
            if not indexed:  # the same in-order walk as the scan: past bad chunks, up to the damage
                take(self._in_order())
        except mcap_errors() as exc:
            stop = _stopped_at(exc)
            self.warnings.append(f"reading stopped at damage in the file ({stop})")
            got = [times[-1] for times, _, _ in collector.acc.values() if times]
            self.recovered = {**(self.recovered or {}),
                              "messages_read": collector.count(),
                              "t_last_s": max(got) * 1e-9 if got else None, "stopped_at": stop}
        if counted["undecodable"]:
            self.warnings.append(f"{counted['undecodable']} messages could not be decoded and were skipped")

    def _first_frame(self, topic: str) -> str | None:
        """The frame of a velocity topic's first message: read off its payload where it
        is ROS (the chunk and message indexes lead to it), else decoded by the library
        (whose reader parses the whole chunk it is in, in Python: 0.1 s a log, measured)."""
        from . import mcapfast
        from .layouts import ENCODINGS, velocity_frame

        cids = sorted(cid for cid, (name, _, _) in self.channels.items() if name == topic)
        if self._summary is not None and cids and all(self.channels[c][2] in ENCODINGS for c in cids):
            try:
                with self.path.open("rb") as fh:
                    found = mcapfast.first_payload(fh, self._summary, cids)
                if found is not None:
                    payload, cid = found
                    return velocity_frame(payload, self.channels[cid][1], self.channels[cid][2])
            except mcap_errors():  # damage, or big-endian CDR: the library's reader says what it can
                pass
        from mcap.reader import make_reader

        try:
            with self.path.open("rb") as fh:
                factory = RosDecoders()
                for schema, channel, message in make_reader(fh).iter_messages(topics=[topic]):
                    msg = self._decoded(factory, {}, schema, channel, message)
                    return frame_of(msg) if msg is not None else None
        except mcap_errors():  # damage: no frame to report
            return None
        return None

    @staticmethod
    def _decoded(factory, decoders, schema, channel, message):
        if channel.message_encoding == "json":
            try:
                return json.loads(message.data)
            except ValueError:
                return None
        if channel.id not in decoders:
            try:  # (the ROS 2 parser prints its complaint to stderr: the report's warning says it)
                with contextlib.redirect_stderr(io.StringIO()):
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            except mcap_errors():  # a schema the library cannot parse: skip its messages
                decoders[channel.id] = None
        decoder = decoders[channel.id]
        if decoder is None:
            return None
        try:
            return decoder(message.data)
        except mcap_errors():  # one bad message is skipped, and counted
            return None


class RosDecoders:
    """The ROS support packages' decoder factories in one: ROS 2's for `cdr`, ROS 1's for
    `ros1`, each imported when its encoding first comes (mcap_ros1's import alone cost
    60 ms of a ROS 2 log's run, measured)."""

    ENCODINGS = ("cdr", "ros1")

    def __init__(self) -> None:
        self.factories: dict[str, Any] = {}

    def decoder_for(self, message_encoding: str, schema: Any) -> Any:
        if message_encoding not in self.ENCODINGS:
            return None
        factory = self.factories.get(message_encoding)
        if factory is None:
            if message_encoding == "cdr":
                from mcap_ros2.decoder import DecoderFactory as Ros2Factory

                factory = Ros2Factory()
            else:
                from mcap_ros1.decoder import DecoderFactory as Ros1Factory

                factory = Ros1Factory()
            self.factories[message_encoding] = factory
        return factory.decoder_for(message_encoding, schema)


# -- writing ----------------------------------------------------------------------
TOPICS = {  # role → (topic, type)
    "force": ("/ft_sensor/wrench", "geometry_msgs/msg/WrenchStamped"),
    "velocity": ("/state_estimator/twist", "geometry_msgs/msg/TwistStamped"),
    "position": ("/state_estimator/pose", "geometry_msgs/msg/PoseStamped"),
    "state": ("/controller/state", "std_msgs/msg/String"),
    "command": ("/controller/force_cmd", "std_msgs/msg/Float64"),
    "imu": ("/imu/data", "sensor_msgs/msg/Imu"),
    "velocity_world": ("/state_estimator/twist_world", "geometry_msgs/msg/TwistStamped"),  # the same, in `map`
}
SIM_EPOCH_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z: the simulator's log origin


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


#: the other message types `write_mcap` can give a role, as real rigs log them
WRITE_TYPES = {"force": ("WrenchStamped", "Vector3Stamped", "Float64"), "velocity": ("TwistStamped", "Odometry"),
               "command": ("Float64", "WrenchStamped")}
_FULL = {"WrenchStamped": "geometry_msgs/msg/WrenchStamped", "Vector3Stamped": "geometry_msgs/msg/Vector3Stamped",
         "Float64": "std_msgs/msg/Float64", "TwistStamped": "geometry_msgs/msg/TwistStamped",
         "Odometry": "nav_msgs/msg/Odometry"}
_COMMAND_WRENCH_TOPIC = "/controller/wrench_cmd"


def _vector(y: float) -> dict[str, float]:
    return {"x": 0.0, "y": y, "z": 0.0}


def _message(kind: str, t: int, v: float, frame: str, at: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict:
    """One sample as a `kind` message (the normal along y); `at`: an Odometry's position."""
    header = {"stamp": _stamp(t), "frame_id": frame}
    if kind == "Float64":
        return {"data": v}
    if kind == "Vector3Stamped":
        return {"header": header, "vector": _vector(v)}
    if kind == "WrenchStamped":
        return {"header": header, "wrench": {"force": _vector(v), "torque": _vector(0.0)}}
    if kind == "Odometry":
        zero = [0.0] * 36
        return {"header": {"stamp": _stamp(t), "frame_id": "map"}, "child_frame_id": frame,
                "pose": {"pose": {"position": dict(zip("xyz", at)),
                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, "covariance": zero},
                "twist": {"twist": {"linear": _vector(v), "angular": _vector(0.0)}, "covariance": zero}}
    return {"header": header, "twist": {"linear": _vector(v), "angular": _vector(0.0)}}  # TwistStamped


def _imu_message(t: int, accel: float) -> dict:
    """An `Imu` sample: the acceleration along the normal (y), level, no rotation."""
    nine = [0.0] * 9
    return {"header": {"stamp": _stamp(t), "frame_id": "imu_link"},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}, "orientation_covariance": nine,
            "angular_velocity": _vector(0.0), "angular_velocity_covariance": nine,
            "linear_acceleration": _vector(accel), "linear_acceleration_covariance": nine}


def _odometry_positions(s: dict, t_ns: np.ndarray) -> list[tuple[float, float, float]]:
    """The position (x, y, z) an Odometry at each of `t_ns` carries: the newest sample
    of the position's (the estimator's own pose), or the origin before the first."""
    if "position" not in s or not len(s["position"]):
        return [(0.0, 0.0, 0.0)] * len(t_ns)
    pos = s["position"]
    j = np.searchsorted(pos.t_ns, t_ns, side="right") - 1
    axes = [s[a].values if a in s and len(s[a]) == len(pos) else np.zeros(len(pos)) for a in ("x", "position", "z")]
    held = np.stack([np.where(j >= 0, a[np.maximum(j, 0)], 0.0) for a in axes], axis=1)
    return [tuple(row) for row in held.tolist()]


def log_messages(flight: Flight, origin_ns: int = SIM_EPOCH_NS,
                 receive_lag_s: dict[str, tuple[float, float]] | None = None, seed: int = 0,
                 types: dict[str, str] | None = None) -> tuple[dict[str, tuple[str, str]], list[tuple[int, str, dict]]]:
    """What a rig's recorder logs of a flight: the topics (role → (topic, type)) and the
    messages as (log time, role, message as a dict), in log-time order (normal along y).

    The samples' times are their header stamps. `receive_lag_s` (role → lag, jitter σ)
    makes a recorder's receive times: each topic's messages logged that much after
    their stamps, plus |N(0, σ)|, never out of order within the topic. `types` (role →
    a type of WRITE_TYPES) logs the force, velocity or command as another message: a
    `Float64` has no stamp, so only its receive time; a `WrenchStamped` command sits
    beside the sensor's, on its own topic. Log times are from `origin_ns`."""
    s = flight.signals
    rng = np.random.default_rng(seed)
    received: dict[str, np.ndarray] = {}
    for role, (lag, jitter) in (receive_lag_s or {}).items():
        if role in s:
            late = lag + np.abs(rng.normal(0.0, jitter, len(s[role]))) if jitter > 0 else np.full(len(s[role]), lag)
            at = s[role].t_ns + np.rint(late * 1e9).astype(np.int64)
            # In order within the topic, and never two at one time (a reader keeps one of those).
            ramp = np.arange(at.size, dtype=np.int64)
            received[role] = np.maximum.accumulate(at - ramp) + ramp
    kinds = {"force": "WrenchStamped", "velocity": "TwistStamped", "command": "Float64", **(types or {})}
    for role, kind in kinds.items():
        if kind not in WRITE_TYPES.get(role, ()):
            raise ValueError(f"cannot log the {role} as {kind}")
    topics = dict(TOPICS)
    for role in ("force", "velocity", "command"):
        topics[role] = (_COMMAND_WRENCH_TOPIC if role == "command" and kinds[role] == "WrenchStamped"
                        else TOPICS[role][0], _FULL[kinds[role]])
    topics = {role: topic for role, topic in topics.items() if role in s}
    rows: list[tuple[int, str, dict]] = []
    for role, frame, kind in (("force", "tool", kinds["force"]), ("velocity", "base_link", kinds["velocity"]),
                              ("velocity_world", "map", "TwistStamped")):
        if role in s:
            at = (_odometry_positions(s, s[role].t_ns) if kind == "Odometry" else itertools.repeat((0.0, 0.0, 0.0)))
            rows += [(int(t), role, _message(kind, origin_ns + int(t), float(v), frame, a))
                     for t, v, a in zip(s[role].t_ns, s[role].values, at)]
    if "position" in s:
        pos = s["position"]
        xs = s["x"].values if "x" in s and len(s["x"]) == len(pos) else np.zeros(len(pos))
        zs = s["z"].values if "z" in s and len(s["z"]) == len(pos) else np.zeros(len(pos))
        rows += [(int(t), "position", {"header": {"stamp": _stamp(origin_ns + int(t)), "frame_id": "map"},
                                       "pose": {"position": {"x": float(x), "y": float(y), "z": float(z)},
                                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})
                 for t, y, x, z in zip(pos.t_ns, pos.values, xs, zs)]
    if "state" in s:
        rows += [(int(t), "state", {"data": STATE_NAMES[int(v)]}) for t, v in zip(s["state"].t_ns, s["state"].values)]
    if "command" in s:
        rows += [(int(t), "command", _message(kinds["command"], origin_ns + int(t), float(v), "base_link"))
                 for t, v in zip(s["command"].t_ns, s["command"].values)]
    if "imu" in s:
        rows += [(int(t), "imu", _imu_message(origin_ns + int(t), float(v)))
                 for t, v in zip(s["imu"].t_ns, s["imu"].values)]
    if received:  # (time, role, message) → (receive time, role, message), per topic in its order
        count: dict[str, int] = {}
        late_rows = []
        for t, role, msg in rows:
            k = count[role] = count.get(role, -1) + 1
            late_rows.append((int(received[role][k]) if role in received else t, role, msg))
        rows = late_rows
    rows.sort(key=lambda r: r[0])
    return topics, [(origin_ns + t, role, msg) for t, role, msg in rows]


def write_mcap(flight: Flight, path: Path, origin_ns: int = SIM_EPOCH_NS,
               receive_lag_s: dict[str, tuple[float, float]] | None = None, seed: int = 0,
               types: dict[str, str] | None = None) -> None:
    """A ROS 2 MCAP with standard types on realistic topics, atomically: `log_messages`."""
    from mcap_ros2.writer import Writer

    from .atomic import atomic_write

    topics, rows = log_messages(flight, origin_ns, receive_lag_s, seed, types)

    def write(fh: Any) -> None:
        writer = Writer(fh, chunk_size=128 * 1024)  # small chunks: a cut file loses only its tail
        schemas = {role: writer.register_msgdef(type_name, DEFINITIONS[type_name])
                   for role, (_, type_name) in topics.items()}
        for t, role, msg in rows:
            writer.write_message(topics[role][0], schemas[role], msg, log_time=t, publish_time=t)
        writer.finish()

    atomic_write(path, write, binary=True)


def _stopped_at(exc: Exception) -> str:
    """Where reading stopped, in one line (an error without a message: a record cut short)."""
    said = str(exc).splitlines()[0][:200] if str(exc).strip() else "the file ends mid-record"
    return f"{type(exc).__name__}: {said}"
