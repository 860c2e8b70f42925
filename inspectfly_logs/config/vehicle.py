"""The vehicle file (contract.md): read, validated against its schema (params.py) and
written here, and found beside a log by the contract's rule. Unknown keys and bad
values are usage errors (exit 2) that name the key.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

from ..errors import UsageError
from .params import SECTIONS, Vehicle, vehicle_from_dict


def load_vehicle(path: Path) -> Vehicle:
    if not path.is_file():
        raise UsageError(f"vehicle file not found: {path}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"bad vehicle file {path}: {exc}") from None
    return vehicle_from_dict(data, source=str(path))


def find_vehicle_file(log: Path) -> Path | None:
    """The contract's discovery order for a vehicle file beside a log."""
    log = log.resolve()
    candidates = []
    if log.is_dir():
        candidates.append(log.parent / f"{log.name}.vehicle.toml")
        candidates.append(log / "vehicle.toml")
    else:
        candidates.append(log.with_name(f"{log.stem}.vehicle.toml"))
    candidates.append(log.parent / "vehicle.toml")
    return next((c for c in candidates if c.is_file()), None)


def resolve_vehicle(
    log: Path,
    vehicle_file: Path | None,
    mass_kg: float | None = None,
    tool_stiffness: float | None = None,
) -> Vehicle:
    """Vehicle parameters by the contract's order: flags win over the file."""
    path = vehicle_file or find_vehicle_file(log)
    vehicle = load_vehicle(path) if path else Vehicle()
    return with_flags(vehicle, mass_kg, tool_stiffness, "flags" if path is None else f"flags + {path}")


def with_flags(vehicle: Vehicle, mass_kg: float | None, tool_stiffness: float | None,
               source: str = "flags") -> Vehicle:
    """`vehicle` with `--mass` and `--tool-stiffness` where given (on the defaults: what
    a user without a vehicle file runs, as `score.py` runs the validation flights)."""
    flags: dict[str, Any] = {}
    if mass_kg is not None:
        flags["mass_kg"] = mass_kg
    if tool_stiffness is not None:
        flags["tool_stiffness_n_per_m"] = tool_stiffness
    return vehicle_from_dict({"vehicle": flags}, source=source, base=vehicle) if flags else vehicle


def vehicle_to_toml(vehicle: Vehicle) -> str:
    """The vehicle file, in the contract's layout."""
    lines: list[str] = []
    for section in SECTIONS:
        if lines:
            lines.append("")
        lines.append(f"[{section}]")
        params = getattr(vehicle, section)
        for f in fields(params):
            value = getattr(params, f.name)
            if value is None:
                continue
            lines.append(f"{f.name} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))
