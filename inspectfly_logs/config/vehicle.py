"""The vehicle file (contract.md): vehicle, controller and allocation parameters.

Read, validated and written here, and found beside a log by the contract's rule.
Unknown keys and bad values are usage errors (exit 2) that name the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ..errors import UsageError


def _p(default: Any, minimum: float | None = 0.0, strict: bool = True, doc: str = "") -> Any:
    """A field with a lower bound (strict: value must exceed it)."""
    return field(default=default, metadata={"min": minimum, "strict": strict, "doc": doc})


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float | None = _p(None, doc="no default: the analysis needs it")
    tool_stiffness_n_per_m: float = _p(5.0e4, doc="K_u")
    inertia_kg_m2: tuple[float, float, float] = _p((0.03, 0.03, 0.05))
    arm_offset_m: tuple[float, float, float] = _p((0.0, 0.45, 0.0), minimum=None)
    actuator_lag_s: float = _p(0.010, strict=False)
    drag_n_s_per_m: float = _p(0.3, strict=False)


@dataclass(frozen=True)
class ControllerParams:
    rate_hz: float = _p(500.0)
    max_force_n: float = _p(15.0)
    hold_kp: float = _p(6.0, strict=False)
    hold_kd: float = _p(5.0, strict=False)
    approach_velocity_mps: float = _p(0.20)
    retreat_velocity_mps: float = _p(-0.20, minimum=None)
    kp_velocity: float = _p(8.0, strict=False)
    kd_velocity: float = _p(0.2, strict=False)
    derivative_filter_s: float = _p(0.020, strict=False)
    force_on_n: float = _p(0.8)
    force_off_n: float = _p(0.4)
    impact_gain: float = _p(0.2, strict=False)
    expected_cor: float = _p(0.6, strict=False)
    impact_window_s: float = _p(0.03)
    desired_force_n: float = _p(2.0)
    kp_force: float = _p(0.1, strict=False)
    ki_force: float = _p(3.0, strict=False)
    contact_time_s: float = _p(3.0, strict=False)
    loss_time_s: float = _p(0.05, strict=False)
    clearance_m: float = _p(0.2)
    hits_per_approach: int = _p(1)
    # Additions to the contract's keys: the mission the controller flies.
    hover_time_s: float = _p(1.5, strict=False, doc="hover before the first approach")
    hover_between_s: float = _p(1.0, strict=False, doc="hover between approaches")
    approaches: int = _p(1, doc="approaches per flight")


@dataclass(frozen=True)
class AllocationParams:
    cant_angle_deg: float = _p(25.0, minimum=None)
    thrust_constant: float = _p(1.0e-5)
    torque_constant: float = _p(1.6e-7)
    arm_radius_m: float = _p(0.30)
    max_rotor_speed_rad_s: float = _p(1000.0)


@dataclass(frozen=True)
class Vehicle:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    allocation: AllocationParams = field(default_factory=AllocationParams)
    source: str = "defaults"  # "flags", a file path, or "defaults"

    @property
    def mass_kg(self) -> float | None:
        return self.vehicle.mass_kg


SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams,
    "controller": ControllerParams,
    "allocation": AllocationParams,
}


def _coerce(section: str, name: str, value: Any, default: Any, meta: dict) -> Any:
    where = f"{section}.{name}"
    if isinstance(default, str):
        choices = meta.get("choices")
        if not isinstance(value, str) or (choices and value not in choices):
            allowed = f" (one of {', '.join(choices)})" if choices else ""
            raise UsageError(f"{where} must be a string{allowed}, not {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(default):
            raise UsageError(f"{where} must be a list of {len(default)} numbers")
        return tuple(_coerce(section, name, v, 0.0, {**meta}) for v in value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"{where} must be a number, not {value!r}")
    if isinstance(default, int) and not isinstance(default, bool):
        if float(value) != int(value):
            raise UsageError(f"{where} must be a whole number, not {value!r}")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value):
        raise UsageError(f"{where} must be finite, not {value!r}")
    low = meta.get("min")
    if low is not None:
        if meta.get("strict", True) and value <= low:
            raise UsageError(f"{where} must be greater than {low:g}, not {value!r}")
        if not meta.get("strict", True) and value < low:
            raise UsageError(f"{where} must be at least {low:g}, not {value!r}")
    return value


def update_params(base: Any, section: str, data: dict[str, Any], what: str = "the vehicle file") -> Any:
    """A copy of the parameter dataclass `base` with `data` validated into it."""
    known = {f.name: f for f in fields(base)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise UsageError(f"unknown key '{section}.{key}' in {what}")
        f = known[key]
        default = f.default if f.default is not None else 0.0
        changes[key] = _coerce(section, key, value, default, dict(f.metadata))
    return replace(base, **changes)


def vehicle_from_dict(data: dict[str, Any], source: str, base: Vehicle | None = None) -> Vehicle:
    """Build a validated Vehicle from parsed TOML (unknown keys are errors)."""
    base = base or Vehicle()
    parts: dict[str, Any] = {}
    for section, content in data.items():
        if section not in SECTIONS:
            raise UsageError(f"unknown section '[{section}]' in the vehicle file")
        if not isinstance(content, dict):
            raise UsageError(f"'{section}' must be a table in the vehicle file")
        parts[section] = update_params(getattr(base, section), section, content)
    vehicle = replace(base, **parts, source=source)
    c = vehicle.controller
    if c.force_off_n >= c.force_on_n:
        raise UsageError("controller.force_off_n must be below controller.force_on_n")
    return vehicle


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
    flags: dict[str, Any] = {}
    if mass_kg is not None:
        flags["mass_kg"] = mass_kg
    if tool_stiffness is not None:
        flags["tool_stiffness_n_per_m"] = tool_stiffness
    if flags:
        source = "flags" if path is None else f"flags + {path}"
        vehicle = vehicle_from_dict({"vehicle": flags}, source=source, base=vehicle)
    return vehicle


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
