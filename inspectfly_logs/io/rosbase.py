"""What the ROS log readers (MCAP, bags) share: finding candidates by message type,
splitting message paths, and turning decoded fields into signals."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import MissingSignal
from ..flight import STATE_CODES, STATE_NAMES, Signal
from .base import Choice, Selector
from .rosmsg import COMMAND_WORDS, ROLE_TYPES, SENSOR_WORDS, STATE_WORDS, short_type

UNITS = {"force": "N", "velocity": "m/s", "position": "m", "x": "m", "z": "m", "state": "", "command": "N"}
AXES = ("x", "y", "z")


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
        found.append(Choice(role, Selector(f"{topic}.{types[short]}"), f"{short} on {topic}"))
    if len(found) > 1:
        words = {"force": SENSOR_WORDS, "command": COMMAND_WORDS, "state": STATE_WORDS}.get(role, ())
        named = [c for c in found if any(w in c.selector.path.split(".")[0].lower() for w in words)]
        if len(named) == 1:
            found = [Choice(role, named[0].selector, named[0].reason + " (the topic's name breaks the tie)")]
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

    def __init__(self, wanted: dict[str, list[tuple[str, list[str | int], Selector]]], where: str) -> None:
        self.wanted = wanted
        self.where = where
        # role → (times, values (a list, or a dict by axis), selector, bulk blocks of (times, values))
        self.acc: dict[str, tuple[list[int], Any, Selector]] = {}
        self.blocks: dict[str, list[tuple[np.ndarray, Any]]] = {}
        for items in wanted.values():
            for role, fields, selector in items:
                self.acc[role] = ([], {a: [] for a in AXES} if "{axis}" in fields else [], selector)
                self.blocks[role] = []

    def add(self, topic: str, msg: Any, stamp: int) -> None:
        for role, fields, _ in self.wanted[topic]:
            times, values, _ = self.acc[role]
            try:
                if isinstance(values, dict):
                    for a in AXES:
                        values[a].append(float(walk(msg, [a if f == "{axis}" else f for f in fields])))
                else:
                    values.append(walk(msg, fields))
            except (AttributeError, KeyError, IndexError, TypeError) as exc:
                raise MissingSignal(f"{self.where}: no field '{'.'.join(map(str, fields))}' in {topic} ({exc})") \
                    from None
            times.append(stamp)

    def add_bulk(self, role: str, times: np.ndarray, values: np.ndarray | dict[str, np.ndarray]) -> None:
        """Many samples at once (the fast decoder), in time order within the block."""
        self.blocks[role].append((times, values))

    def count(self) -> int:
        return sum(len(a[0]) for a in self.acc.values()) + sum(len(t) for b in self.blocks.values() for t, _ in b)

    def _arrays(self, role: str) -> tuple[np.ndarray, Any]:
        times, values, _ = self.acc[role]
        blocks = self.blocks[role]
        t = np.concatenate([np.asarray(times, dtype=np.int64)] + [b[0] for b in blocks])
        if isinstance(values, dict):
            v: Any = {a: np.concatenate([np.asarray(values[a], dtype=np.float64)] + [b[1][a] for b in blocks])
                      for a in AXES}
        elif blocks:
            v = np.concatenate([np.asarray(values, dtype=np.float64)] + [b[1] for b in blocks])
        else:
            v = values
        return t, v

    def signals(self, warnings: list[str]) -> dict[str, Signal]:
        """Signals (the force's axis chosen by its largest excursion), sorted, deduplicated."""
        out: dict[str, Signal] = {}
        axis = None
        arrays = {role: self._arrays(role) for role in self.acc}
        force = arrays.get("force")
        if force is not None and isinstance(force[1], dict):
            excursion = {a: float(np.max(np.abs(v - np.median(v)))) if v.size else 0.0 for a, v in force[1].items()}
            axis = max(excursion, key=excursion.get)
        for role, (_, _, selector) in self.acc.items():
            t, values = arrays[role]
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
            finite = np.isfinite(vals)
            if not finite.all():
                warnings.append(f"{int((~finite).sum())} non-finite {role} samples were dropped")
            out[role] = Signal(t[finite], vals[finite], UNITS.get(role, ""), sel)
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


def state_codes(values: list) -> np.ndarray:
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


def frame_warning(frame: str | None, topic: str) -> str | None:
    """contract.md's frame rules, as far as this version goes: say what was assumed."""
    name = (frame or "").strip("/").lower()
    if any(name == b or name.endswith("/" + b) for b in BODY_FRAMES):
        return None
    if any(name == w or name.endswith("/" + w) for w in WORLD_FRAMES):
        return (f"the velocity on {topic} is in the world frame '{frame}': it is not yet rotated into the body "
                "frame, so it is used as if the world axis were the surface normal")
    return f"the velocity on {topic} names no known frame ('{frame or ''}'): taken as the body frame"
