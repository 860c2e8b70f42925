"""Write a simulated flight: the log, `NAME.truth.json` and `NAME.vehicle.toml`."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..config.vehicle import vehicle_to_toml
from ..errors import UsageError
from ..io import write_flight
from ..io.atomic import atomic_write_text
from .flight import SimResult


def companion(out: Path, suffix: str) -> Path:
    """`NAME.truth.json` / `NAME.vehicle.toml` beside `NAME.ext` (or a directory `NAME/`)."""
    out = Path(out)
    name = out.name if out.is_dir() or not out.suffix else out.stem
    return out.parent / f"{name}{suffix}"


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_simulation(result: SimResult, out: Path, storage: str = "sqlite3") -> list[Path]:
    out = Path(out)
    if not out.parent.exists():
        raise UsageError(f"output folder does not exist: {out.parent}")
    truth_path = companion(out, ".truth.json")
    vehicle_path = companion(out, ".vehicle.toml")
    write_flight(result.flight, out, storage)
    atomic_write_text(truth_path, json.dumps(_json_safe(result.truth), indent=1) + "\n")
    header = ("# The vehicle file this flight was flown with (contract.md).\n"
              f"# Written by inspectfly sim, seed {result.scenario.flight.seed}.\n")
    atomic_write_text(vehicle_path, header + vehicle_to_toml(result.scenario.vehicle))
    return [out, truth_path, vehicle_path]
