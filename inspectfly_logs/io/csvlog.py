"""CSV logs: the simulator's (contract.md) and any CSV with column selectors.

The simulator's CSV has one row per sample time on a common clock and empty cells
where a signal has no sample. Its time `t` is seconds from the flight's start,
written with nine decimals so that ns timestamps survive a round trip exactly.
Any other CSV needs selectors naming its columns; its time is the first column
named `t`, `time`, `timestamp`, `time_s` or `stamp`, else the first column.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO

import numpy as np

from ..errors import MissingSignal, UnreadableLog
from ..flight import STATE_CODES, STATE_NAMES, Flight, LogFormat, Signal, SourceInfo, TopicInfo, median_rate_hz
from .atomic import atomic_write
from .base import FAR_S, Choice, Selector, usable

SIM_COLUMNS = {  # role -> column of the simulator's CSV
    "force": "force_n", "velocity": "velocity_mps", "position": "position_m",
    "x": "x_m", "z": "z_m", "state": "state", "command": "force_cmd_n", "imu": "imu_mps2",
    "velocity_world": "velocity_world_mps",
}
UNITS = {"force": "N", "velocity": "m/s", "position": "m", "x": "m", "z": "m", "state": "",
         "command": "N", "imu": "m/s^2", "velocity_world": "m/s"}
TIME_NAMES = ("t", "time", "timestamp", "time_s", "stamp")
TEXT_COLUMNS = {"state"}


def looks_like_csv(head: bytes) -> bool:
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    first = text.splitlines()[0] if text.strip() else ""
    return "," in first and "\x00" not in text


def _format_ns(t_ns: int) -> str:
    sign = "-" if t_ns < 0 else ""
    whole, frac = divmod(abs(int(t_ns)), 1_000_000_000)
    return f"{sign}{whole}.{frac:09d}"


# The time column's unit, from its magnitude: seconds, or ms, µs or ns since the epoch
# (PlotJuggler's and `rostopic echo -p`'s `%time` is ns). Relative times in seconds stay
# far below 1e11 (3000 years); seconds since the epoch are about 1.7e9.
EPOCH_UNITS = ((1e16, "ns", 1), (1e13, "µs", 1_000), (1e11, "ms", 1_000_000))


def times_ns(values: np.ndarray) -> tuple[np.ndarray, str]:
    """Integer ns from a time column, and the unit it was read in. Integer columns stay
    integers (ns since the epoch do not fit a float's 53 bits)."""
    biggest = float(np.max(np.abs(values.astype(np.float64)))) if values.size else 0.0
    unit, scale = next(((u, k) for limit, u, k in EPOCH_UNITS if biggest >= limit), ("s", None))
    if scale is None:
        return np.rint(values.astype(np.float64) * 1e9).astype(np.int64), unit
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64) * scale, unit
    v = values.astype(np.float64)
    whole = np.floor(v)  # whole units and the fraction apart: a float of ~1e18 ns cannot hold its last digits
    return whole.astype(np.int64) * scale + np.rint((v - whole) * scale).astype(np.int64), unit


def far_cells(t: np.ndarray) -> np.ndarray:
    """The finite times more than FAR_S from the median, in the unit the median's
    magnitude says (`EPOCH_UNITS`); before they are made ns, which a damaged cell
    (1e300 in a column of seconds) overflowed, the whole column read as ns since the
    epoch by its magnitude."""
    finite = np.isfinite(t)
    med = float(np.median(t[finite]))
    per_s = next((1e9 / k for limit, _, k in EPOCH_UNITS if abs(med) >= limit), 1.0)
    return finite & (np.abs(np.where(finite, t, med) - med) > FAR_S * per_s)


class CsvLog:
    """A CSV log behind the reader interface."""

    format = LogFormat.CSV

    def __init__(self, path: Path) -> None:
        import pandas as pd

        self.path = path
        self.warnings: list[str] = []
        try:
            # Only an empty cell is a row without that signal (a table of topics at other
            # rates); a written `nan`, `NA` or `null` is a damaged sample, dropped with a warning.
            frame = pd.read_csv(path, dtype={c: str for c in TEXT_COLUMNS}, skipinitialspace=True,
                                keep_default_na=False, na_values=[""])
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
            raise UnreadableLog(f"{path}: not a readable CSV log ({str(exc).splitlines()[0]})") from None
        columns = [str(c).strip() for c in frame.columns]
        frame.columns = columns
        if len(columns) < 2:
            raise UnreadableLog(f"{path}: a CSV log needs a time column and at least one signal")
        self.is_sim = columns[:2] == ["t", "force_n"]
        self.time_column = next((c for c in columns if c.lower() in TIME_NAMES), columns[0])
        raw = pd.to_numeric(frame[self.time_column], errors="coerce")
        t = raw.to_numpy(dtype=np.float64)
        good = np.isfinite(t)
        if not good.any():
            raise UnreadableLog(f"{path}: column '{self.time_column}' holds no times")
        if not good.all():
            self.warnings.append(f"{int((~good).sum())} rows without a valid time were dropped")
        far = good & far_cells(t)
        if far.any():
            good &= ~far
            self.warnings.append(f"{int(far.sum())} rows with a time more than a day from the log's others "
                                 "were dropped")
        frame = frame.loc[good]
        t_ns, unit = times_ns(raw[good].to_numpy())
        if unit != "s":
            self.warnings.append(f"column '{self.time_column}' read as {unit} since the epoch (its magnitude)")
        if np.any(np.diff(t_ns) < 0):
            order = np.argsort(t_ns, kind="stable")
            t_ns, frame = t_ns[order], frame.iloc[order]
            self.warnings.append("times went backwards; rows were sorted by time")
        # Times from the origin: the smallest time in the log (contract.md).
        self._t_ns = t_ns - t_ns[0]
        self._frame = frame
        self._columns = [c for c in columns if c != self.time_column]

    # -- the reader interface -------------------------------------------------
    def topics(self) -> list[TopicInfo]:
        out = []
        for name in self._columns:
            present = self._present(name)
            t = self._t_ns[present]
            kind = "text" if self._frame[name].dtype == object or str(self._frame[name].dtype) == "str" else "float"
            out.append(TopicInfo(name, f"csv column ({kind})", int(present.sum()),
                                 int(t[0]) if t.size else None, int(t[-1]) if t.size else None,
                                 median_rate_hz(np.unique(t))))
        return out

    def candidates(self, role: str) -> list[Choice]:
        if self.is_sim and role in SIM_COLUMNS and SIM_COLUMNS[role] in self._columns:
            column = SIM_COLUMNS[role]
            return [Choice(role, Selector(column), "the simulator's CSV column")]
        return []

    def read(self, choices: dict[str, Choice]) -> Flight:
        signals = {role: self._signal(role, choice.selector) for role, choice in choices.items()}
        t_all = self._t_ns
        source = SourceInfo(
            path=str(self.path), format=LogFormat.CSV_SIM if self.is_sim else LogFormat.CSV,
            start_time_ns=None, duration_s=float(t_all[-1] - t_all[0]) * 1e-9 if t_all.size else 0.0,
            topics=self.topics(), warnings=list(self.warnings))
        return Flight(source, signals)

    # -- helpers --------------------------------------------------------------
    def _present(self, column: str) -> np.ndarray:
        return self._frame[column].notna().to_numpy()

    def _signal(self, role: str, selector: Selector) -> Signal:
        import pandas as pd

        if selector.path not in self._columns:
            raise MissingSignal(f"{self.path}: no column '{selector.path}' for {role} "
                                f"(columns: {', '.join(self._columns)})")
        column = self._frame[selector.path]
        present = column.notna().to_numpy()
        t_ns = self._t_ns[present]
        if role == "state":
            codes, bad = _state_codes(column[present].to_numpy())
            if bad:
                self.warnings.append(f"{bad} {role} samples with unknown state names were dropped")
            keep = codes >= 0
            return Signal(t_ns[keep], codes[keep].astype(np.uint8), "", str(selector))
        values = pd.to_numeric(column[present], errors="coerce").to_numpy(dtype=np.float64)
        finite = usable(values)
        if not finite.all():
            self.warnings.append(f"{int((~finite).sum())} non-finite, absurd or non-numeric {role} samples "
                                 f"in '{selector.path}' were dropped")
        t_ns, values = t_ns[finite], values[finite]
        if selector.negate:
            values = -values
        t_ns, values = _drop_duplicates(t_ns, values, role, self.warnings)
        return Signal(t_ns, values, UNITS.get(role, ""), str(selector))


def _drop_duplicates(t_ns: np.ndarray, values: np.ndarray, role: str,
                     warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    dup = np.concatenate([[False], np.diff(t_ns) == 0])
    if dup.any():
        warnings.append(f"{int(dup.sum())} {role} samples with a duplicated time were dropped")
        return t_ns[~dup], values[~dup]
    return t_ns, values


def _state_codes(raw: np.ndarray) -> tuple[np.ndarray, int]:
    codes = np.full(raw.shape[0], -1, dtype=np.int16)
    for i, value in enumerate(raw):
        text = str(value).strip().lower()
        if text in STATE_CODES:
            codes[i] = STATE_CODES[text]
        elif text.isdigit() and int(text) < len(STATE_NAMES):
            codes[i] = int(text)
    return codes, int((codes < 0).sum())


def write_csv(flight: Flight, path: Path) -> None:
    """The simulator's CSV (contract.md), atomically; extra signals follow as columns."""
    roles = [r for r in SIM_COLUMNS if r in flight.signals]
    roles += [r for r in flight.signals if r not in SIM_COLUMNS]
    names = [SIM_COLUMNS.get(r, r) for r in roles]
    times = np.unique(np.concatenate([flight.signals[r].t_ns for r in roles]))
    cells = np.full((times.size, len(roles)), "", dtype=object)
    for j, role in enumerate(roles):
        sig = flight.signals[role]
        rows = np.searchsorted(times, sig.t_ns)
        if role == "state":
            cells[rows, j] = [STATE_NAMES[int(c)] for c in sig.values]
        else:
            cells[rows, j] = [repr(float(v)) for v in sig.values]

    def write(handle: IO[str]) -> None:
        handle.write("t," + ",".join(names) + "\n")
        for t_ns, row in zip(times, cells):
            handle.write(_format_ns(int(t_ns)) + "," + ",".join(row) + "\n")

    atomic_write(path, write)
