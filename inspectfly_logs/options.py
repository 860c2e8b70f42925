"""What every command that reads a log is given (the CLI builds it before anything
heavy is imported, a batch per log), and the checks made before a log is read."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .defaults import BOUNCE_GAP_S, TimeBase
from .errors import UsageError


@dataclass
class AnalyzeOptions:
    selectors: dict[str, str | None]
    vehicle_file: Path | None = None
    mass_kg: float | None = None
    tool_stiffness: float | None = None
    materials: Path | None = None
    bounce_gap_s: float = BOUNCE_GAP_S
    time: str = TimeBase.log


def check_options(opts: AnalyzeOptions) -> None:
    """The arguments' own checks, before any log is read (a batch checks them once)."""
    if opts.bounce_gap_s <= 0:
        raise UsageError("--bounce-gap must be positive")
    if opts.time not in tuple(TimeBase):
        raise UsageError("--time takes 'log', 'receive' or 'header'")  # (the CLI's choices; this for other callers)
    for name, value in (("--mass", opts.mass_kg), ("--tool-stiffness", opts.tool_stiffness)):
        if value is not None and not value > 0:
            raise UsageError(f"{name} must be positive")
