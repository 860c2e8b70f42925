"""The parameter schema of the vehicle file (contract.md): its sections as dataclasses,
each field with its default, bounds and doc, and the validation of a parsed table.
Pure (no files): the controller and the simulator build on it; `vehicle.py` reads and
writes the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from ..errors import UsageError


def param(default: Any, minimum: float | None = 0.0, strict: bool = True, doc: str = "") -> Any:
    """A field with a lower bound (strict: value must exceed it)."""
    return field(default=default, metadata={"min": minimum, "strict": strict, "doc": doc})


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float | None = param(None, doc="no default: the analysis needs it")
    tool_stiffness_n_per_m: float = param(5.0e4, doc="K_u")
    inertia_kg_m2: tuple[float, float, float] = param((0.03, 0.03, 0.05))
    arm_offset_m: tuple[float, float, float] = param((0.0, 0.45, 0.0), minimum=None)
    actuator_lag_s: float = param(0.010, strict=False)
    drag_n_s_per_m: float = param(0.3, strict=False)


@dataclass(frozen=True)
class ControllerParams:
    rate_hz: float = param(500.0)
    max_force_n: float = param(15.0)
    hold_kp: float = param(6.0, strict=False)
    hold_kd: float = param(5.0, strict=False)
    approach_velocity_mps: float = param(0.20)
    retreat_velocity_mps: float = param(-0.20, minimum=None)
    kp_velocity: float = param(8.0, strict=False)
    kd_velocity: float = param(0.2, strict=False)
    derivative_filter_s: float = param(0.020, strict=False)
    force_on_n: float = param(0.8)
    force_off_n: float = param(0.4)
    impact_gain: float = param(0.2, strict=False)
    expected_cor: float = param(0.6, strict=False)
    impact_window_s: float = param(0.03)
    desired_force_n: float = param(2.0)
    kp_force: float = param(0.1, strict=False)
    ki_force: float = param(3.0, strict=False)
    contact_time_s: float = param(3.0, strict=False)
    loss_time_s: float = param(0.05, strict=False)
    clearance_m: float = param(0.2)
    hits_per_approach: int = param(1)
    # Additions to the contract's keys: the mission the controller flies.
    hover_time_s: float = param(1.5, strict=False, doc="hover before the first approach")
    hover_between_s: float = param(1.0, strict=False, doc="hover between approaches")
    approaches: int = param(1, doc="approaches per flight")


@dataclass(frozen=True)
class AllocationParams:
    cant_angle_deg: float = param(25.0, minimum=None)
    thrust_constant: float = param(1.0e-5)
    torque_constant: float = param(1.6e-7)
    arm_radius_m: float = param(0.30)
    max_rotor_speed_rad_s: float = param(1000.0)


@dataclass(frozen=True)
class Vehicle:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    allocation: AllocationParams = field(default_factory=AllocationParams)
    source: str = "defaults"  # "flags", a file path, or "defaults"
    given: frozenset[str] = frozenset()  # the keys a file, the flags or a scenario set, as "section.key"

    def gives(self, key: str) -> bool:
        """Whether `key` ("section.key") was set: the rest are the defaults'."""
        return key in self.given

    @property
    def sections(self) -> frozenset[str]:
        """The sections that set a key."""
        return frozenset(key.partition(".")[0] for key in self.given)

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
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise UsageError(f"{where} must be true or false, not {value!r}")
        return value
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
    keys = frozenset(f"{section}.{key}" for section, content in data.items() for key in content)
    vehicle = replace(base, **parts, source=source, given=base.given | keys)
    c = vehicle.controller
    if c.force_off_n >= c.force_on_n:
        raise UsageError("controller.force_off_n must be below controller.force_on_n")
    return vehicle


