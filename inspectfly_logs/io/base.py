"""The one reader interface every log format implements."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..flight import Flight, LogFormat, TopicInfo

#: no measurement in SI units is this large: a value beyond it is damage, like a NaN
#: (1e300 m/s in a damaged CSV's velocity overflowed the fits' sums of squares, and
#: LAPACK wrote its complaint into the JSON report on stdout)
MAX_MAGNITUDE = 1e100


#: a time this far from a signal's median is damage, not a sample: one log is one outing
#: (a damaged ROS 2 bag's stamps, ~1e18 ns apart, asked the analysis for 87 GiB of bins)
FAR_S = 86_400.0


def far_times(t_ns: np.ndarray) -> np.ndarray:
    """The samples more than FAR_S from the signal's median time."""
    if t_ns.size == 0:
        return np.zeros(0, dtype=bool)
    return np.abs(t_ns.astype(np.float64) - float(np.median(t_ns))) > FAR_S * 1e9


def usable(values: np.ndarray) -> np.ndarray:
    """The samples a signal keeps: finite, and within MAX_MAGNITUDE."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(values) & (np.abs(values) <= MAX_MAGNITUDE)


@dataclass(frozen=True)
class Selector:
    """A message path (Foxglove's grammar; a CSV column name for CSV), maybe negated."""

    path: str
    negate: bool = False

    @classmethod
    def parse(cls, text: str) -> Selector:
        text = text.strip()
        if text.startswith("-"):
            return cls(text[1:].strip(), True)
        return cls(text)

    def __str__(self) -> str:
        return ("-" if self.negate else "") + self.path


@dataclass(frozen=True)
class Choice:
    """The signal chosen for a role, and why."""

    role: str
    selector: Selector
    reason: str


class LogReader(Protocol):
    """Reads one log: what it holds, and the chosen signals as a Flight."""

    path: Path
    format: LogFormat
    warnings: list[str]  # what reading found wrong and got past

    def topics(self) -> list[TopicInfo]:
        """Every topic (or column), with type, count, first and last time and rate."""
        ...

    def candidates(self, role: str) -> list[Choice]:
        """Signals that could play a role, found without a selector, best first."""
        ...

    def read(self, choices: dict[str, Choice]) -> Flight:
        """The chosen signals (ns from the origin, SI units)."""
        ...
