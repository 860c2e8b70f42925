"""Seeing a flight: a Rerun recording (`recording`) and the report's figures (`figures`).

Both take an analysis and its report and draw them; neither computes anything the
report does not already say. rerun and matplotlib are imported by its modules, never by
importing the package (the CLI checks a recording's path with it before any work).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError


def check_rrd_target(path: Path, option: str = "the recording") -> None:
    """A recording is a .rrd file (so never a log): checked before any work."""
    if path.suffix != ".rrd" or path.is_dir():
        raise UsageError(f"{option} takes a .rrd file, not '{path}'")
