"""The in-memory flight every reader produces and everything downstream takes.

Each signal keeps its own timestamps (int64 ns from the log's origin) and values in
SI units; nothing here knows which file format a flight came from.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum, StrEnum

import numpy as np


class ControllerState(IntEnum):
    """The hybrid controller's states (physics.md §4); a state signal holds these codes."""

    HOVER = 0
    APPROACH = 1
    IMPACT = 2
    CONTACT = 3
    RETREAT = 4


class LogFormat(StrEnum):
    """What a flight was read from (`source.format` in the report: these strings)."""

    MCAP = "mcap"
    CSV = "csv"
    CSV_SIM = "csv (inspectfly sim)"
    ROS1_BAG = "ROS 1 bag"
    ROS1_BAG_SCANNED = "ROS 1 bag (no index: its chunks scanned)"
    ROS2_BAG = "ROS 2 bag"
    ROS2_BAG_DIR = "ROS 2 bag directory"
    ROS2_BAG_FILES = "ROS 2 bag directory (its storage files)"
    SIM = "sim"  # in memory, from the simulator

    @property
    def is_csv(self) -> bool:
        return self in (LogFormat.CSV, LogFormat.CSV_SIM)


STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in ControllerState)
STATE_CODES: dict[str, int] = {s.name.lower(): int(s) for s in ControllerState}

#: The roles a signal can play in the analysis. `orientation` (a quaternion x, y, z, w
#: a sample) rotates a world-frame velocity into the body frame; `imu` is the
#: acceleration along the normal.
ROLES: tuple[str, ...] = ("force", "velocity", "position", "x", "z", "state", "command", "orientation", "imu")


@dataclass(frozen=True)
class Signal:
    """One signal: sample times (ns from the origin) and values (SI, or state codes)."""

    t_ns: np.ndarray
    values: np.ndarray
    unit: str
    selector: str

    def __post_init__(self) -> None:
        if self.t_ns.shape != self.values.shape[:1]:
            raise ValueError("a signal needs one timestamp per value")

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Sample times in seconds from the origin."""
        return self.t_ns.astype(np.float64) * 1e-9

    @property
    def rate_hz(self) -> float | None:
        """Median sample rate; None with fewer than two samples."""
        return median_rate_hz(self.t_ns)


def median_rate_hz(t_ns: np.ndarray) -> float | None:
    if t_ns.shape[0] < 2:
        return None
    dt = np.diff(t_ns)
    dt = dt[dt > 0]
    if dt.size == 0:
        return None
    return float(1e9 / np.median(dt))


@dataclass(frozen=True)
class TopicInfo:
    """What a log holds under one name (a topic, or a CSV column)."""

    name: str
    type: str
    count: int
    first_ns: int | None
    last_ns: int | None
    rate_hz: float | None


@dataclass
class SourceInfo:
    """Where a flight came from: format, origin and what was recovered."""

    path: str
    format: LogFormat
    start_time_ns: int | None  # the origin in ns since the epoch; None for CSV
    duration_s: float
    topics: list[TopicInfo] = field(default_factory=list)
    recovered: dict | None = None
    warnings: list[str] = field(default_factory=list)
    clock_offsets: dict[str, float] = field(default_factory=dict)  # topic → median log − header stamp, s
    stamp_aligned: list[str] = field(default_factory=list)  # topics placed at their header stamps (`--time log`)
    own_clock: list[str] = field(default_factory=list)  # roles whose times are not on the force's clock


@dataclass
class Flight:
    """Named signals on their own clocks, plus where they came from."""

    source: SourceInfo
    signals: dict[str, Signal] = field(default_factory=dict)

    def get(self, role: str) -> Signal | None:
        return self.signals.get(role)

    def checked(self) -> Flight:
        """The flight as a reader would give it: a flight built in memory skips the
        readers' cleaning. Non-finite samples are dropped, with a warning, as the readers
        drop them; times that go backwards or unknown state codes raise ValueError (the
        analysis would otherwise fail deep inside)."""
        signals, warnings, changed = {}, list(self.source.warnings), False
        for role, s in self.signals.items():
            if s.t_ns.size > 1 and np.any(np.diff(s.t_ns) < 0):
                raise ValueError(f"{role} ({s.selector}): its times go backwards")
            finite = np.isfinite(s.values).reshape(len(s), -1).all(axis=1)
            if not finite.all():
                warnings.append(f"{int((~finite).sum())} non-finite {role} samples were dropped")
                s, changed = Signal(s.t_ns[finite], s.values[finite], s.unit, s.selector), True
            if role == "state":
                codes = s.values
                if np.any((codes < 0) | (codes >= len(STATE_NAMES)) | (codes != np.floor(codes))):
                    raise ValueError(f"state ({s.selector}): codes outside 0–{len(STATE_NAMES) - 1} "
                                     f"({', '.join(STATE_NAMES)})")
            if len(s) or role == "force":  # a signal with no samples left is none (the force: no flight)
                signals[role] = s
            else:
                changed = True
        if not changed:
            return self
        return Flight(replace(self.source, warnings=warnings), signals)

    def thrust_command(self) -> Signal | None:
        """The controller's force command: the logged one, else the one replayed from the
        vehicle file's controller (role `replayed_command`, replay/replay.py)."""
        return self.signals.get("command") or self.signals.get("replayed_command")
