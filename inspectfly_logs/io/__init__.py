"""Reading and writing logs: format sniffing, one reader per format, signal choice.

Formats are recognised by their content (magic bytes), not only the extension.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import MissingSignal, UnreadableLog, UsageError
from ..flight import ROLES, Flight
from .base import Choice, LogReader, Selector
from .csvlog import CsvLog, looks_like_csv, write_csv

MAGIC = {
    b"#ROSBAG V2.0": "ROS 1 bag",
    b"SQLite format 3\x00": "SQLite3 (ROS 2 bag storage)",
}


def open_log(path: Path, time: str = "log") -> LogReader:
    """A reader for the log at `path`, chosen by its content."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"no such file or directory: {path}")
    if path.is_dir():
        raise UnreadableLog(f"{path}: a directory is not a log this version reads")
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
    for magic, name in MAGIC.items():
        if head.startswith(magic):
            raise UnreadableLog(f"{path}: {name} files are not read by this version yet")
    if looks_like_csv(head):
        return CsvLog(path)
    raise UnreadableLog(f"{path}: not a log (no known format: MCAP, ROS bag or CSV)")


def write_flight(flight: Flight, path: Path) -> None:
    """Write a flight in the format its name asks for."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        write_csv(flight, path)
        return
    if suffix == ".mcap":
        from .mcaplog import write_mcap

        write_mcap(flight, Path(path))
        return
    raise UsageError(f"cannot write '{suffix or path}': the simulator writes .csv and .mcap (ROS bags to come)")


@dataclass
class RoleReport:
    """For one role: the choice (or none) and every candidate considered."""

    role: str
    choice: Choice | None
    candidates: list[Choice] = field(default_factory=list)


def choose_signals(reader: LogReader, selectors: dict[str, str | None]) -> dict[str, RoleReport]:
    """Signals for each role: the user's selector, else the reader's single candidate."""
    reports: dict[str, RoleReport] = {}
    for role in ROLES:
        given = selectors.get(role)
        if given:
            choice = Choice(role, Selector.parse(given), "given by --" + role)
            reports[role] = RoleReport(role, choice, [choice])
            continue
        candidates = reader.candidates(role)
        reports[role] = RoleReport(role, candidates[0] if len(candidates) == 1 else None, candidates)
    return reports


def read_flight(reader: LogReader, reports: dict[str, RoleReport]) -> Flight:
    """Read the chosen signals; without a usable force signal, exit 4 naming candidates."""
    force = reports["force"]
    if force.choice is None:
        if force.candidates:
            names = ", ".join(str(c.selector) for c in force.candidates)
            raise MissingSignal(f"{reader.path}: several force candidates ({names}); choose one with --force")
        topics = ", ".join(t.name for t in reader.topics()) or "nothing"
        raise MissingSignal(f"{reader.path}: no force signal (found: {topics}); name one with --force")
    flight = reader.read({r: rep.choice for r, rep in reports.items() if rep.choice is not None})
    if len(flight.signals["force"]) == 0:
        raise MissingSignal(f"{reader.path}: the force signal {force.choice.selector} has no valid samples")
    return flight


__all__ = ["Choice", "LogReader", "RoleReport", "Selector", "choose_signals", "open_log",
           "read_flight", "write_flight"]
