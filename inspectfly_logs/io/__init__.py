"""Reading and writing logs: format sniffing, one reader per format, signal choice.

Formats are recognised by their content (magic bytes), not only the extension.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from ..errors import MissingSignal, UnreadableLog, UsageError
from ..flight import ROLES, Flight
from .base import FAR_S, Choice, LogReader, Selector, far_times
from .csvlog import CsvLog, looks_like_csv, write_csv

MAGIC = {  # read through rosbags
    b"#ROSBAG V2.0": "ROS 1 bag",
    b"SQLite format 3\x00": "SQLite3 (ROS 2 bag storage)",
}


def open_log(path: Path, time: str = "log") -> LogReader:
    """A reader for the log at `path`, chosen by its content."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"no such file or directory: {path}")
    if path.is_dir():
        from .baglog import open_bag

        return open_bag(path, time)
    try:
        with path.open("rb") as handle:
            head = handle.read(4096)
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror}") from None
    if not head:
        raise UnreadableLog(f"{path}: the file is empty")
    if head.startswith(b"\x89MCAP0\r\n"):
        from .mcaplog import McapLog

        return McapLog(path, time)
    if any(head.startswith(magic) for magic in MAGIC):
        from .baglog import open_bag

        return open_bag(path, time)
    if looks_like_csv(head):
        return CsvLog(path)
    raise UnreadableLog(f"{path}: not a log (no known format: MCAP, ROS bag or CSV)")


def write_flight(flight: Flight, path: Path, storage: str = "sqlite3") -> None:
    """Write a flight in the format its name asks for: `.csv`, `.mcap`, `.bag` (ROS 1), or
    a ROS 2 bag directory (a name without a suffix, or ending in `/`; `storage`)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".bag" or (not suffix and not Path(path).is_file()):
        if storage not in ("sqlite3", "mcap"):
            raise UsageError(f"--storage takes sqlite3 or mcap, not {storage!r}")
        from .bagwrite import write_bag

        write_bag(flight, Path(path), storage)
        return
    if suffix == ".csv":
        write_csv(flight, path)
        return
    if suffix == ".mcap":
        from .mcaplog import write_mcap

        write_mcap(flight, Path(path))
        return
    raise UsageError(f"cannot write '{suffix or path}': the simulator writes .csv, .mcap, .bag or a bag directory")


@dataclass
class RoleReport:
    """For one role: the choice (or none) and every candidate considered."""

    role: str
    choice: Choice | None
    candidates: list[Choice] = field(default_factory=list)


def _pose_selectors(reader: LogReader, pose: str) -> dict[str, str]:
    """`--pose TOPIC`: the position and the orientation of that whole message."""
    from .rosmsg import POSE_ROLES, ROLE_TYPES, short_type

    types = {t.name: t.type for t in reader.topics()}
    topic = pose.rstrip(".")
    if topic not in types:
        raise UsageError(f"--pose names no topic of the log: '{pose}' (topics: {', '.join(sorted(types))})")
    short = short_type(types[topic])
    if short not in ROLE_TYPES["orientation"]:
        raise UsageError(f"--pose takes a PoseStamped or Odometry topic; {topic} is a {types[topic]}")
    return {role: f"{topic}.{ROLE_TYPES[role][short]}" for role in POSE_ROLES}


def choose_signals(reader: LogReader, selectors: dict[str, str | None]) -> dict[str, RoleReport]:
    """Signals for each role: the user's selector, else the reader's single candidate
    (the orientation from the position's topic when there are several)."""
    selectors = dict(selectors)
    given_by = {role: "given by --" + role for role, sel in selectors.items() if sel}
    pose = selectors.get("pose")
    if pose:
        for role, path in _pose_selectors(reader, pose).items():
            if not selectors.get(role):
                selectors[role], given_by[role] = path, "given by --pose"
    reports: dict[str, RoleReport] = {}
    for role in ROLES:
        given = selectors.get(role)
        if given:
            choice = Choice(role, Selector.parse(given), given_by[role])
            reports[role] = RoleReport(role, choice, [choice])
            continue
        candidates = reader.candidates(role)
        reports[role] = RoleReport(role, candidates[0] if len(candidates) == 1 else None, candidates)
    orient, position, velocity = reports["orientation"], reports["position"], reports["velocity"]
    if position.choice is None and len(position.candidates) > 1 and velocity.choice is not None:
        # The velocity's estimator gives the position too: its topic (an Odometry), else
        # the pose in its namespace (mavros' local_position/pose beside its odom)
        topic = velocity.choice.selector.path.split(".")[0]
        space = [c for c in position.candidates
                 if c.selector.path.split(".")[0].rpartition("/")[0] == topic.rpartition("/")[0]]
        for same in ([c for c in position.candidates if c.selector.path.split(".")[0] == topic],
                     [c for c in space if c.reason.startswith("PoseStamped ")], space):
            if len(same) == 1:
                position.choice = Choice("position", same[0].selector, same[0].reason + " (the velocity's estimator)")
                break
    if orient.choice is None and orient.candidates and position.choice is not None:
        topic = position.choice.selector.path.split(".")[0]
        same = [c for c in orient.candidates if c.selector.path.split(".")[0] == topic]
        if len(same) == 1:
            orient.choice = Choice("orientation", same[0].selector, same[0].reason + " (the position's topic)")
    return reports


SELECTOR_FLAGS = {"velocity": "velocity", "position": "position", "orientation": "pose", "state": "state",
                  "command": "command", "imu": "imu"}  # the roles a warning names a flag for


def read_flight(reader: LogReader, reports: dict[str, RoleReport]) -> Flight:
    """Read the chosen signals; without a usable force signal, exit 4 naming candidates."""
    force = reports["force"]
    if force.choice is None:
        if force.candidates:
            names = ", ".join(str(c.selector) for c in force.candidates)
            raise MissingSignal(f"{reader.path}: several force candidates ({names}); choose one with --force")
        topics = ", ".join(t.name for t in reader.topics())
        if not topics:  # what reading got past says why: a file cut short before its first message
            topics = "; ".join(["nothing", *reader.warnings[:1]])
        raise MissingSignal(f"{reader.path}: no force signal (found: {topics}); name one with --force")
    flight = reader.read({r: rep.choice for r, rep in reports.items() if rep.choice is not None})
    for role, rep in reports.items():
        if rep.choice is None and len(rep.candidates) > 1 and role in SELECTOR_FLAGS:
            names = ", ".join(str(c.selector) for c in rep.candidates)
            flight.source.warnings.append(f"several {role} candidates ({names}): none used; choose one with "
                                          f"--{SELECTOR_FLAGS[role]}")
    _drop_far_times(flight)
    if len(flight.signals["force"]) == 0:
        raise MissingSignal(f"{reader.path}: the force signal {force.choice.selector} has no valid samples")
    for role, sig in list(flight.signals.items()):
        if len(sig) == 0:  # none decodable (a schema its library cannot parse) or none valid: as if not logged
            del flight.signals[role]
            flight.source.warnings.append(f"the {role} signal {sig.selector} has no valid samples: left out")
    return flight


#: a signal with no sample within this of the force's span is on another clock than the force's
NEAR_FORCE_S = 60.0


def _duration_text(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def _drop_far_times(flight: Flight) -> None:
    """Samples stamped more than a day from their signal's median are damage (a damaged
    bag's stamps): dropped, said, and the origin moved to the first sample left where
    it was one of them. So is a whole signal more than a day from the force's span (most
    of a fuzzed bag's velocity stamped 11.6 days late: the replay's controller ticks
    from the first to the last of them asked for 3.7 GiB), or none of whose samples lies
    within a minute of it: a topic stamped on another clock (a node on local time, 5 h
    off UTC, made `replay` tick over those hours: 270 s and 2.3 GB for a 4 s log), of
    which nothing lines up with the force's pulses."""
    import numpy as np

    dropped = False
    for role, sig in list(flight.signals.items()):
        far = far_times(sig.t_ns)
        if far.any():
            flight.signals[role] = replace(sig, t_ns=sig.t_ns[~far], values=sig.values[~far])
            flight.source.warnings.append(f"{int(far.sum())} {role} samples stamped more than a day from the "
                                          "others were dropped")
            dropped = True
    force = flight.signals["force"]
    if len(force):
        f0, f1 = int(force.t_ns[0]), int(force.t_ns[-1])
        lo, hi = f0 - FAR_S * 10**9, f1 + FAR_S * 10**9
        near = int(NEAR_FORCE_S * 10**9)
        for role, sig in list(flight.signals.items()):
            if role == "force" or not len(sig):
                continue
            mid = int(np.median(sig.t_ns))
            if not lo <= mid <= hi:
                away = f"{_duration_text(min(abs(mid - f0), abs(mid - f1)) * 1e-9)} from the force's"
            elif int(sig.t_ns[0]) > f1 + near:
                away = f"{_duration_text((int(sig.t_ns[0]) - f1) * 1e-9)} after the force's last sample"
            elif int(sig.t_ns[-1]) < f0 - near:
                away = f"{_duration_text((f0 - int(sig.t_ns[-1])) * 1e-9)} before the force's first sample"
            else:
                continue
            del flight.signals[role]
            flight.source.warnings.append(f"the {role} signal {sig.selector} lies {away}: not on this flight's "
                                          "clock, left out")
            dropped = True
    kept = [s.t_ns for s in flight.signals.values() if len(s)]
    if not dropped or not kept:
        return
    first, last = min(int(t[0]) for t in kept), max(int(t[-1]) for t in kept)
    if abs(first) > FAR_S * 1e9:  # the origin was a damaged stamp
        flight.signals = {r: replace(s, t_ns=s.t_ns - np.int64(first)) for r, s in flight.signals.items()}
        if flight.source.start_time_ns is not None:
            flight.source.start_time_ns += first
        last -= first
    if flight.source.duration_s > max(last, 0) * 1e-9 + NEAR_FORCE_S:  # ... or its end was, or a signal left out
        flight.source.duration_s = max(last, 0) * 1e-9


__all__ = ["Choice", "LogReader", "RoleReport", "Selector", "choose_signals", "open_log",
           "read_flight", "write_flight"]
