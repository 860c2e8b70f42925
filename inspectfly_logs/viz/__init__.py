"""Seeing a flight: a Rerun recording (`recording`) and the report's figures (`figures`).

Both take an analysis and its report and draw them; neither computes anything the
report does not already say. rerun and matplotlib are imported by its modules, never by
importing the package (the CLI checks a recording's path with it before any work).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import UsageError


def check_rrd_target(path: Path, option: str = "the recording") -> None:
    """A recording is a .rrd file (so never a log): checked before any work."""
    if path.suffix != ".rrd" or path.is_dir():
        raise UsageError(f"{option} takes a .rrd file, not '{path}'")


def check_display() -> None:
    """The viewer is a desktop window: on Linux without a display, say so before any work."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("no display to open the viewer on: use --save FILE.rrd, "
                         "then open it with 'rerun FILE.rrd' where there is a screen")
