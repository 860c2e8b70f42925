"""What the ROS log readers (MCAP, bags) share: finding candidates by message type,
splitting message paths, and turning decoded fields into signals."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import MissingSignal
from ..flight import STATE_CODES, STATE_NAMES, Signal
from .base import Choice, Selector, usable
from .clock import regular_ticks
from .rosmsg import COMMAND_WORDS, ROLE_TYPES, SENSOR_WORDS, STATE_WORDS, short_type

UNITS = {"force": "N", "velocity": "m/s", "position": "m", "x": "m", "z": "m", "state": "", "command": "N",
         "orientation": "", "imu": "m/s^2"}
AXES = ("x", "y", "z")
OFFSET_SAMPLES = 100_000  # messages a topic whose stamps are compared with the log time
LARGE_OFFSET_S = 0.05  # a header stamp this far from the receive time is said
NO_STAMP = np.iinfo(np.int64).min  # a sample without a header stamp
SAME_CLOCK_S = 0.25  # stamps whose receive lag spreads more than this are on another clock
#: a field path's placeholder → the fields it stands for (a vector, a quaternion)
PLACEHOLDERS = {"{axis}": AXES, "{quat}": ("x", "y", "z", "w")}


def placeholder(fields: list[str | int] | str) -> tuple[str, tuple[str, ...]] | None:
    for token, parts in PLACEHOLDERS.items():
        if token in fields:
            return token, parts
    return None


def expand(fields: list[str | int]) -> list[str]:
    """A field path as the dotted paths it stands for (three for a vector, four for a quaternion)."""
    path = ".".join(str(f) for f in fields)
    ph = placeholder(fields)
    return [path.replace(ph[0], a) for a in ph[1]] if ph else [path]


def stamp_columns(type_name: str) -> list[str]:
    """The header stamp's columns of a fixed layout with a header (none without one)."""
    from .layouts import LAYOUTS

    layout = LAYOUTS.get(short_type(type_name))
    return ["sec", "nanosec"] if layout is not None and layout[0] else []


def add_columns(collector: Collector, items: list, times: np.ndarray, values: dict[str, np.ndarray],
                topic: str | None = None, origin: int = 0) -> None:
    """Bulk-decoded columns (dotted paths → arrays) into the collector, role by role;
    with `topic`, their header stamps against the log times (`times + origin`)."""
    stamps = None
    if topic is not None:
        collector.note_offsets(topic, times + origin, values)
        if "sec" in values and "nanosec" in values:
            header = values["sec"].astype(np.int64) * 1_000_000_000 + values["nanosec"].astype(np.int64)
            stamps = np.where(header > 0, header - origin, NO_STAMP)
    for role, fields, _ in items:
        path = ".".join(str(f) for f in fields)
        ph = placeholder(fields)
        collector.add_bulk(role, times, {a: values[path.replace(ph[0], a)] for a in ph[1]} if ph else values[path],
                           stamps)


BODY_WORDS = ("body",)  # a velocity in the body frame by its topic's name (mavros' velocity_body)
WORLD_WORDS = ("world", "local", "global")  # ... and in a world frame (mavros' velocity_local)
SETPOINT_ROLES = ("velocity", "position", "orientation", "imu")  # never from a command's topic (mavros' setpoints)


def candidates(topic_types: set[tuple[str, str]], role: str) -> list[Choice]:
    """Signals that could play a role, by message type; topic names break ties."""
    types = ROLE_TYPES.get(role)
    if not types:
        return []  # x and z come with the position's pose
    found: list[Choice] = []
    for topic, type_name in topic_types:
        short = short_type(type_name)
        if short not in types:
            continue
        is_cmd = any(w in topic.lower() for w in COMMAND_WORDS)
        if (role == "force" and is_cmd) or (role == "command" and not is_cmd):
            continue
        if role in SETPOINT_ROLES and is_cmd:  # a setpoint is what was asked of the vehicle, not what it did
            continue
        found.append(Choice(role, Selector(f"{topic}.{types[short]}"), f"{short} on {topic}"))
    if len(found) > 1:
        words = {"force": SENSOR_WORDS, "command": COMMAND_WORDS, "state": STATE_WORDS,
                 "velocity": BODY_WORDS}.get(role, ())
        named = [c for c in found if any(w in c.selector.path.split(".")[0].lower() for w in words)]
        if len(named) == 1:
            found = [Choice(role, named[0].selector, named[0].reason + " (the topic's name breaks the tie)")]
        elif role == "velocity" and not named:  # mavros' velocity_local beside its velocity: the other's a world's
            body = [c for c in found if not any(w in c.selector.path.split(".")[0].lower() for w in WORLD_WORDS)]
            if len(body) == 1:
                found = [Choice(role, body[0].selector,
                                body[0].reason + " (the other topics' names say a world frame)")]
    return sorted(found, key=lambda c: c.selector.path)


def field_path(text: str) -> list[str | int]:
    out: list[str | int] = []
    for part in text.split(".") if text else []:
        while "[" in part:
            name, _, rest = part.partition("[")
            if name:
                out.append(name)
            index, _, part = rest.partition("]")
            out.append(int(index))
        if part:
            out.append(part)
    return out


def split_path(path: str, topics: set[str], where: str) -> tuple[str, list[str | int]]:
    """The longest prefix that names a topic, and the field path after it."""
    for topic in sorted(topics, key=len, reverse=True):
        if path == topic or path.startswith(topic + "."):
            return topic, field_path(path[len(topic) + 1:])
    raise MissingSignal(f"{where}: no topic in the log for the message path '{path}' "
                        f"(topics: {', '.join(sorted(topics))})")


def get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def walk(obj: Any, fields: list[str | int]) -> Any:
    for f in fields:
        obj = obj[f] if isinstance(f, int) else get(obj, f)
    return obj


def header_stamp(msg: Any) -> int | None:
    try:
        stamp = get(get(msg, "header"), "stamp")
        sec = get(stamp, "sec") if not hasattr(stamp, "secs") else stamp.secs
        nsec = get(stamp, "nanosec") if not hasattr(stamp, "nsecs") else stamp.nsecs
        return int(sec) * 1_000_000_000 + int(nsec)
    except (AttributeError, KeyError, TypeError):
        return None


class Collector:
    """Fields of the chosen signals, gathered message by message or in bulk."""

    def __init__(self, wanted: dict[str, list[tuple[str, list[str | int], Selector]]], where: str,
                 align_stamps: bool = False, on_headers: bool = False) -> None:
        self.wanted = wanted
        self.where = where
        self.on_headers = on_headers  # `--time header`: the samples are at their raw stamps where they have them
        # Place samples at their header stamps carried onto the log clock (`--time log`):
        # role → header stamps less the origin, alongside the samples (NO_STAMP: none)
        self.align_stamps = align_stamps
        self.stamps: dict[str, list[int]] = {}
        self.stamp_blocks: dict[str, list[np.ndarray]] = {}
        self.stamp_aligned: list[str] = []  # the topics whose samples were placed at their stamps
        self.own_clock: list[str] = []  # the roles whose times are not on the force's clock
        # role → (times, values (a list, or a dict by axis), selector), and bulk blocks of (times, values)
        self.acc: dict[str, tuple[list[int], Any, Selector]] = {}
        self.blocks: dict[str, list[tuple[np.ndarray, Any]]] = {}
        # topic → log − header stamp (ns): message by message, and in bulk; at most OFFSET_SAMPLES a topic
        self._lags: dict[str, list[int]] = {}
        self._lag_blocks: dict[str, list[np.ndarray]] = {}
        self.clock_offsets: dict[str, float] = {}  # topic → median log − header, s (signals() fills it)
        self.reset(set(wanted))

    @classmethod
    def for_choices(cls, choices: dict[str, Choice], topics: set[str], where: str,
                    time: str = "log") -> Collector:
        """A collector for the chosen signals, grouped by the topic each path names."""
        wanted: dict[str, list[tuple[str, list[str | int], Selector]]] = {}
        for role, choice in choices.items():
            topic, fields = split_path(choice.selector.path, topics, where)
            wanted.setdefault(topic, []).append((role, fields, choice.selector))
        return cls(wanted, where, align_stamps=time == "log", on_headers=time == "header")

    def topic_of(self, role: str) -> str | None:
        return next((t for t, items in self.wanted.items() if any(r == role for r, _, _ in items)), None)

    def reset(self, topics: set[str]) -> None:
        """Forget what was gathered for these topics (to read them again another way)."""
        for topic in topics:
            for role, fields, selector in self.wanted[topic]:
                ph = placeholder(fields)
                self.acc[role] = ([], {a: [] for a in ph[1]} if ph else [], selector)
                self.blocks[role] = []
                self.stamps[role], self.stamp_blocks[role] = [], []
            self._lags[topic], self._lag_blocks[topic] = [], []

    def _lag_room(self, topic: str) -> int:
        return OFFSET_SAMPLES - len(self._lags[topic]) - sum(b.size for b in self._lag_blocks[topic])

    def note_offset(self, topic: str, log_ns: int, header_ns: int | None) -> None:
        """One message's receive time against its header stamp (the slow path)."""
        if header_ns and len(self._lags[topic]) < OFFSET_SAMPLES:
            self._lags[topic].append(log_ns - header_ns)

    def note_offsets(self, topic: str, log_ns: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        """Bulk-decoded messages' receive times against their header stamps (`sec`, `nanosec`)."""
        room = self._lag_room(topic)
        if "sec" in columns and "nanosec" in columns and room > 0:
            header = columns["sec"].astype(np.int64) * 1_000_000_000 + columns["nanosec"].astype(np.int64)
            self._lag_blocks[topic].append((log_ns - header)[header > 0][:room])

    def _clock_offsets(self, warnings: list[str]) -> None:
        for topic in self.wanted:
            diffs = np.concatenate([np.asarray(self._lags[topic], dtype=np.int64), *self._lag_blocks[topic]])
            if diffs.size == 0:
                continue
            lag = float(np.median(diffs)) * 1e-9
            self.clock_offsets[topic] = lag
            if abs(lag) > LARGE_OFFSET_S:
                warnings.append(f"{topic}: header stamps differ from the log (receive) time by {lag * 1e3:+.1f} ms "
                                f"(median log − header over {diffs.size} messages); --time header would use the "
                                "stamps")

    def add(self, topic: str, msg: Any, stamp: int, header: int | None = None) -> None:
        """One message's fields; `header`: its header stamp less the origin (None: none)."""
        for role, fields, _ in self.wanted[topic]:
            times, values, _ = self.acc[role]
            try:
                ph = placeholder(fields)
                if isinstance(values, dict) and ph is not None:
                    token = ph[0]
                    for a in values:
                        values[a].append(float(walk(msg, [a if f == token else f for f in fields])))
                else:
                    values.append(walk(msg, fields))
            except (AttributeError, KeyError, IndexError, TypeError) as exc:
                raise MissingSignal(f"{self.where}: no field '{'.'.join(map(str, fields))}' in {topic} ({exc})") \
                    from None
            times.append(stamp)
            self.stamps[role].append(NO_STAMP if header is None else header)

    def add_bulk(self, role: str, times: np.ndarray, values: np.ndarray | dict[str, np.ndarray],
                 stamps: np.ndarray | None = None) -> None:
        """Many samples at once (the fast decoder), in time order within the block, with
        their header stamps less the origin where the layout has them."""
        self.blocks[role].append((times, values))
        self.stamp_blocks[role].append(np.full(times.size, NO_STAMP, dtype=np.int64) if stamps is None else stamps)

    def count(self) -> int:
        return sum(len(a[0]) for a in self.acc.values()) + sum(len(t) for b in self.blocks.values() for t, _ in b)

    def _stamps(self, role: str) -> np.ndarray:
        """The role's header stamps (less the origin), in the order of its samples."""
        parts = [np.asarray(self.stamps[role], dtype=np.int64), *self.stamp_blocks[role]]
        self.stamps[role], self.stamp_blocks[role] = [], []
        return parts[1] if len(parts) == 2 and parts[0].size == 0 else np.concatenate(parts)

    def _on_stamps(self, arrays: dict[str, tuple[np.ndarray, Any]], warnings: list[str]) -> None:
        """`--time log`: each sample at its header stamp carried onto the log clock.

        A recorder's receive times trail the stamps by a lag of its own per topic, and
        jitter by a fraction of a sample: a pulse of 15 samples is distorted in log time,
        and the force and the velocity are offset. Where the force's stamps are
        consistent (every sample has one; their receive lag spreads less than
        SAME_CLOCK_S), every topic with consistent stamps on the same clock is placed at
        `stamp + c`, `c` the force's median receive lag: one clock, the header's, that
        reads as the log's. The other topics stay in receive time, and are noted as on
        clocks of their own (`own_clock`), as are all but the stamps' under `--time header`."""
        stamps = {role: self._stamps(role) for role in arrays}
        topic_of = {role: topic for topic, items in self.wanted.items() for role, _, _ in items}

        def stamped(role: str) -> bool:  # every sample has a header stamp
            s = stamps[role]
            return s.size > 0 and s.size == arrays[role][0].size and not np.any(s == NO_STAMP)

        if not self.align_stamps:  # the stamped topics share the stamps' clock; receive times, none
            self._own_clocks(topic_of, {role: stamped(role) for role in arrays} if self.on_headers else {})
            return
        self._on_regular_clocks(arrays, stamps, topic_of, warnings)
        if "force" not in arrays:
            return

        def lag_of(role: str) -> float | None:
            s, t = stamps[role], arrays[role][0]
            if not stamped(role):
                return None
            lag = t - s
            lo, mid, hi = np.percentile(lag, [0.5, 50.0, 99.5])
            if hi - lo > SAME_CLOCK_S * 1e9 or np.count_nonzero(np.diff(np.sort(s)) == 0) > 0.01 * s.size:
                return None
            return float(mid)

        c = lag_of("force")
        aligned: dict[str, bool] = {}
        for role in list(arrays):
            lag = c if role == "force" else lag_of(role)
            if c is None or lag is None or abs(lag - c) > SAME_CLOCK_S * 1e9:
                continue
            arrays[role] = (stamps[role] + int(round(c)), arrays[role][1])
            aligned[role] = True
            if topic_of[role] not in self.stamp_aligned:
                self.stamp_aligned.append(topic_of[role])
        self.stamp_aligned.sort()
        self._own_clocks(topic_of, aligned)

    def _own_clocks(self, topic_of: dict[str, str], on_stamps: dict[str, bool]) -> None:
        """The roles whose times are not the force's clock: another topic's receive times
        (each topic trails by a lag of its own), or stamps beside a force without them.
        The analysis measures such a command's offset from the force (analysis/actuator.py)."""
        force_topic = topic_of.get("force")
        self.own_clock = sorted(role for role in topic_of if topic_of[role] != force_topic
                                and not (on_stamps.get("force") and on_stamps.get(role)))

    def _on_regular_clocks(self, arrays: dict[str, tuple[np.ndarray, Any]], stamps: dict[str, np.ndarray],
                           topic_of: dict[str, str], warnings: list[str]) -> None:
        """The signals without header stamps, at their own regular clock's ticks where the
        receive times are those of one (io/clock.py): the jitter off, the lag kept."""
        for role in ("force", "command", "velocity", "position"):
            if role not in arrays or not np.all(stamps[role] == NO_STAMP):
                continue
            t, values = arrays[role]
            ticks = regular_ticks(t)
            if ticks is None:
                continue
            jitter = float(np.std((t - ticks) - np.median(t - ticks))) * 1e-6
            arrays[role] = (ticks, values)
            if jitter >= 0.01:
                warnings.append(f"{topic_of[role]}: no header stamps; its receive times were put on the sensor's "
                                f"regular clock ({jitter:.2f} ms RMS of jitter taken off)")

    def _arrays(self, role: str) -> tuple[np.ndarray, Any]:
        """The role's samples in one piece; the collector lets go of its parts (memory)."""
        times, values, _ = self.acc[role]
        blocks = self.blocks[role]
        self.blocks[role] = []
        if len(blocks) == 1 and not times:  # one bulk block: no copy
            return blocks[0]
        t = np.concatenate([np.asarray(times, dtype=np.int64)] + [b[0] for b in blocks])
        if isinstance(values, dict):
            v: Any = {a: np.concatenate([np.asarray(values[a], dtype=np.float64)] + [b[1][a] for b in blocks])
                      for a in values}
        elif blocks:
            v = np.concatenate([np.asarray(values, dtype=np.float64)] + [b[1] for b in blocks])
        else:
            v = values
        return t, v

    def signals(self, warnings: list[str], velocity_frame: tuple[str | None, str] | None = None
                ) -> dict[str, Signal]:
        """Signals (the force's axis chosen by its largest excursion), sorted, deduplicated.
        `velocity_frame` is (the velocity's frame, its topic): a world-frame velocity is
        rotated into the body frame with the logged orientation (contract.md)."""
        out: dict[str, Signal] = {}
        axis = None
        self._clock_offsets(warnings)
        arrays = {role: self._arrays(role) for role in self.acc}
        self._on_stamps(arrays, warnings)
        force = arrays.get("force")
        if force is not None and isinstance(force[1], dict):
            excursion = {a: float(np.max(np.abs(v - np.median(v)))) if v.size else 0.0 for a, v in force[1].items()}
            axis = max(excursion, key=lambda a: excursion[a])
            arrays["force"] = (force[0], {axis: force[1][axis]})  # the other axes freed
            del force
        if velocity_frame is not None and "velocity" in arrays:
            arrays["velocity"] = self._velocity_in_body(arrays, velocity_frame, warnings)
        for role, (_, _, selector) in self.acc.items():
            t, values = arrays.pop(role)
            if role == "orientation" and isinstance(values, dict):
                quat = np.column_stack([values[a] for a in ("x", "y", "z", "w")])
                finite = np.isfinite(quat).all(axis=1)
                out[role] = Signal(t[finite], quat[finite], "", str(selector))
                continue
            if isinstance(values, dict):
                use = axis or "y"
                if role == "position":
                    others = [a for a in AXES if a != use]
                    for extra, a in (("x", others[0]), ("z", others[1])):
                        out[extra] = Signal(t, np.asarray(values[a], dtype=np.float64), "m",
                                            str(selector).replace("{axis}", a))
                vals, sel = np.asarray(values[use], dtype=np.float64), str(selector).replace("{axis}", use)
            elif role == "state":
                codes = state_codes(values)
                out[role] = Signal(t[codes >= 0], codes[codes >= 0].astype(np.uint8), "", str(selector))
                continue
            else:
                try:
                    vals, sel = np.asarray(values, dtype=np.float64), str(selector)
                except (TypeError, ValueError):
                    raise MissingSignal(f"{self.where}: {selector} is not a number") from None
            if selector.negate:
                vals = -vals
            finite = usable(vals)
            if not finite.all():
                warnings.append(f"{int((~finite).sum())} non-finite or absurd {role} samples were dropped")
                t, vals = t[finite], vals[finite]
            out[role] = Signal(t, vals, UNITS.get(role, ""), sel)
        for role, sig in list(out.items()):
            if np.any(np.diff(sig.t_ns) < 0):
                warnings.append(f"{role}: times went backwards; samples were sorted")
                order = np.argsort(sig.t_ns, kind="stable")
                sig = Signal(sig.t_ns[order], sig.values[order], sig.unit, sig.selector)
            dup = np.concatenate([[False], np.diff(sig.t_ns) == 0])
            if dup.any():
                warnings.append(f"{role}: {int(dup.sum())} samples with a duplicated time were dropped")
                sig = Signal(sig.t_ns[~dup], sig.values[~dup], sig.unit, sig.selector)
            out[role] = sig
        return out


    def _velocity_in_body(self, arrays: dict, velocity_frame: tuple[str | None, str], warnings: list[str]):
        frame, topic = velocity_frame
        t, values = arrays["velocity"]
        kind = frame_kind(frame)
        if kind == "body":
            return t, values
        if kind == "unknown":
            warnings.append(f"the velocity on {topic} names no known frame ('{frame or ''}'): taken as the body frame")
            return t, values
        orientation = arrays.get("orientation")
        if not isinstance(values, dict):
            warnings.append(f"the velocity on {topic} is in the world frame '{frame}', but only one of its axes "
                            "was selected: used as logged (select the vector, e.g. twist.linear, to rotate it)")
            return t, values
        if orientation is None or not isinstance(orientation[1], dict) or orientation[0].size == 0:
            warnings.append(f"the velocity on {topic} is in the world frame '{frame}' and no orientation is logged "
                            "(give --pose): used as if the world axes were the body's")
            return t, values
        q_t, q = orientation[0], np.column_stack([orientation[1][a] for a in ("x", "y", "z", "w")])
        v = np.column_stack([values[a] for a in AXES])
        body = rotate_into_body(v, quaternion_at(q_t, q, t))
        warnings.append(f"the velocity on {topic} is in the world frame '{frame}': rotated into the body frame "
                        f"with the logged orientation ({self.acc['orientation'][2]})")
        return t, {a: body[:, i] for i, a in enumerate(AXES)}


def quaternion_at(q_t: np.ndarray, q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Orientation (x, y, z, w) at times `t`: normalised linear interpolation between
    the logged samples (the sign kept continuous), held at the ends."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    flips = np.concatenate([[1.0], np.sign(np.sum(q[1:] * q[:-1], axis=1))])
    flips[flips == 0] = 1.0
    q = q * np.cumprod(flips)[:, None]
    if q_t.size == 1:
        return np.repeat(q, t.size, axis=0)
    k = np.clip(np.searchsorted(q_t, t, side="right") - 1, 0, q_t.size - 2)
    f = np.clip((t - q_t[k]) / np.maximum(q_t[k + 1] - q_t[k], 1), 0.0, 1.0)[:, None]
    out = (1.0 - f) * q[k] + f * q[k + 1]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def rotate_into_body(v_world: np.ndarray, q: np.ndarray) -> np.ndarray:
    """`Rᵀ·v` for the body-to-world rotations `q` (x, y, z, w; ROS's convention)."""
    u, w = -q[:, :3], q[:, 3:4]  # the inverse rotation
    t = 2.0 * np.cross(u, v_world)
    return v_world + w * t + np.cross(u, t)


def state_codes(values: list | np.ndarray) -> np.ndarray:
    """Codes (−1: not a state) of state names or numbers; bulk-decoded codes as they are."""
    if isinstance(values, np.ndarray) and values.dtype.kind == "f":
        ok = np.isfinite(values) & (values >= 0) & (values < len(STATE_NAMES)) & (values == np.floor(values))
        return np.where(ok, values, -1).astype(np.int16)
    codes = np.full(len(values), -1, dtype=np.int16)
    for i, v in enumerate(values):
        if isinstance(v, str):
            codes[i] = STATE_CODES.get(v.strip().lower(), -1)
        elif isinstance(v, int | float | np.integer) and 0 <= int(v) < len(STATE_NAMES):
            codes[i] = int(v)
    return codes


BODY_FRAMES = ("base_link", "base", "body", "fcu")
WORLD_FRAMES = ("map", "odom", "world", "local_origin")


def frame_of(msg: Any) -> str | None:
    """The frame a velocity is expressed in: `child_frame_id` (Odometry) or the header's."""
    for getter in (lambda m: get(m, "child_frame_id"), lambda m: get(get(m, "header"), "frame_id")):
        try:
            frame = getter(msg)
        except (AttributeError, KeyError, TypeError):
            continue
        if isinstance(frame, str):
            return frame
    return None


def frame_kind(frame: str | None) -> str:
    """contract.md's frame rules: `body`, `world` or `unknown` (taken as the body)."""
    name = (frame or "").strip("/").lower()
    if any(name == b or name.endswith("/" + b) for b in BODY_FRAMES):
        return "body"
    if any(name == w or name.endswith("/" + w) for w in WORLD_FRAMES):
        return "world"
    return "unknown"
