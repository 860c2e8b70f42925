"""What the simulator flies: the vehicle file's sections plus surface, sensors,
disturbance and flight plan, from a scenario TOML, flags and `--set` overrides."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config.materials import Material, load_library
from ..config.params import SECTIONS as VEHICLE_SECTIONS
from ..config.params import Vehicle, param, update_params, vehicle_from_dict
from ..errors import UsageError

NOMINAL_MASS_KG = 2.5


@dataclass(frozen=True)
class SurfaceSpec:
    material: str = field(default="wood", metadata={"doc": "a library material, or 'custom'"})
    surface_stiffness_n_per_m: float | None = param(None, doc="K_e; drawn from the material if unset")
    cor_surface: float | None = param(None, doc="e_s; drawn from the material if unset")
    draw: str = field(default="nominal", metadata={"choices": ("nominal", "random"),
                                                   "doc": "material middle, or a seeded draw"})
    distance_m: float = param(0.15, doc="from the start position to the surface")


@dataclass(frozen=True)
class SensorSpec:
    force_rate_hz: float = param(1000.0)
    force_noise_n: float = param(0.03, strict=False)
    force_bias_n: float = param(0.2, minimum=None)
    force_drift_n_per_s: float = param(0.0, minimum=None)
    force_lowpass_hz: float = param(0.0, strict=False, doc="0: no low-pass")
    force_lag_s: float = param(0.0, strict=False, doc="log time minus measurement time")
    force_sign: float = field(default=1.0, metadata={"doc": "-1: sensor mounted reversed"})
    force_bias_walk_n: float = param(0.0, strict=False, doc="the bias's random walk, N/√s")
    force_quantum_n: float = param(0.0, strict=False, doc="the sensor's resolution; 0: none")
    force_drop_fraction: float = param(0.0, strict=False, doc="the share of force samples never logged")
    velocity_rate_hz: float = param(200.0)
    velocity_noise_mps: float = param(0.005, strict=False)
    velocity_lag_s: float = param(0.010, strict=False)
    position_rate_hz: float = param(100.0)
    position_noise_m: float = param(0.002, strict=False)
    velocity_world: bool = field(default=False, metadata={
        "doc": "the estimator's velocity logged a second time, in the world frame (the log's own topic)"})
    imu_rate_hz: float = param(0.0, strict=False, doc="the IMU's rate; 0: no IMU logged")
    imu_noise_mps2: float = param(0.05, strict=False, doc="its acceleration noise")


@dataclass(frozen=True)
class DisturbanceSpec:
    sigma_n: float = param(0.05, strict=False, doc="std of the slow force disturbance")
    tau_s: float = param(1.0, doc="its correlation time")


@dataclass(frozen=True)
class FlightSpec:
    mode: str = field(default="exploratory", metadata={"choices": ("exploratory", "contact")})
    altitude_m: float = param(1.5, minimum=None)
    end_hover_s: float = param(0.5, strict=False)
    max_duration_s: float = param(120.0)
    seed: int = param(0, minimum=None)


#: Controller defaults per mode, applied under what the user sets.
MODE_PRESETS: dict[str, dict[str, Any]] = {
    # Low impact gain, no force hold: the tool bounces and the vehicle leaves.
    "exploratory": {"impact_gain": 0.2, "contact_time_s": 0.0},
    # Full feed-forward impulse, then a force hold for contact_time_s.
    "contact": {"impact_gain": 1.0, "contact_time_s": 3.0, "hits_per_approach": 3},
}

SCENARIO_SECTIONS: dict[str, type] = {
    "surface": SurfaceSpec, "sensors": SensorSpec, "disturbance": DisturbanceSpec,
    "flight": FlightSpec,
}


@dataclass(frozen=True)
class Scenario:
    vehicle: Vehicle
    surface: SurfaceSpec = field(default_factory=SurfaceSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    disturbance: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    flight: FlightSpec = field(default_factory=FlightSpec)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for name in (*VEHICLE_SECTIONS, *SCENARIO_SECTIONS):
            params = getattr(self.vehicle, name) if name in VEHICLE_SECTIONS else getattr(self, name)
            out[name] = {f.name: _plain(getattr(params, f.name)) for f in fields(params)}
        return out


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def merge(base: dict[str, dict[str, Any]], extra: dict[str, dict[str, Any]]) -> dict:
    out = {k: dict(v) for k, v in base.items()}
    for section, content in extra.items():
        if not isinstance(content, dict):
            raise UsageError(f"'{section}' must be a table of keys")
        out.setdefault(section, {}).update(content)
    return out


def parse_assignment(text: str) -> dict[str, dict[str, Any]]:
    """`section.key=value` (the value in TOML syntax; bare words are strings)."""
    key, sep, raw = text.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not section or not name:
        raise UsageError(f"--set takes section.key=value, not {text!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return {section: {name: value}}


#: `inspectfly sim`'s flags → (section, key) of the scenario they set
FLAG_KEYS: dict[str, tuple[str, str]] = {
    "material": ("surface", "material"), "surface_stiffness": ("surface", "surface_stiffness_n_per_m"),
    "surface_cor": ("surface", "cor_surface"), "mode": ("flight", "mode"), "seed": ("flight", "seed"),
    "approaches": ("controller", "approaches"), "hits_per_approach": ("controller", "hits_per_approach"),
    "approach_speed": ("controller", "approach_velocity_mps"), "mass": ("vehicle", "mass_kg"),
    "tool_stiffness": ("vehicle", "tool_stiffness_n_per_m"), "actuator_lag": ("vehicle", "actuator_lag_s"),
    "force_rate": ("sensors", "force_rate_hz"), "force_noise": ("sensors", "force_noise_n"),
    "force_bias": ("sensors", "force_bias_n"), "force_drift": ("sensors", "force_drift_n_per_s"),
    "force_lowpass": ("sensors", "force_lowpass_hz"), "velocity_rate": ("sensors", "velocity_rate_hz"),
    "velocity_noise": ("sensors", "velocity_noise_mps"), "velocity_lag": ("sensors", "velocity_lag_s"),
    "position_rate": ("sensors", "position_rate_hz"), "position_noise": ("sensors", "position_noise_m"),
    "imu_rate": ("sensors", "imu_rate_hz"),
    "disturbance": ("disturbance", "sigma_n"),
}


def scenario_data(base: dict[str, dict[str, Any]], flags: dict[str, Any],
                  assignments: list[str]) -> dict[str, dict[str, Any]]:
    """A scenario file's tables, then the flags that were given (None: not given; the
    switches `random_surface` and `reversed_force`), then the `--set` assignments."""
    given: dict[str, dict[str, Any]] = {}
    for flag, value in flags.items():
        if flag in ("random_surface", "reversed_force"):
            continue
        if flag not in FLAG_KEYS:
            raise UsageError(f"unknown simulator flag '{flag}'")
        if value is not None:
            section, key = FLAG_KEYS[flag]
            given.setdefault(section, {})[key] = value
    if flags.get("random_surface"):
        given.setdefault("surface", {})["draw"] = "random"
    if flags.get("reversed_force"):
        given.setdefault("sensors", {})["force_sign"] = -1.0
    if (flags.get("surface_stiffness") is not None and flags.get("surface_cor") is not None
            and flags.get("material") is None):
        given.setdefault("surface", {})["material"] = "custom"
    data = merge(base, given)
    for assignment in assignments:
        data = merge(data, parse_assignment(assignment))
    return data


def load_scenario_file(path: Path) -> dict[str, dict[str, Any]]:
    if not path.is_file():
        raise UsageError(f"scenario file not found: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"bad scenario file {path}: {exc}") from None


def scenario_from_dict(data: dict[str, dict[str, Any]]) -> Scenario:
    """Validate a merged scenario; the flight mode's controller presets go under it."""
    unknown = set(data) - set(VEHICLE_SECTIONS) - set(SCENARIO_SECTIONS)
    if unknown:
        raise UsageError(f"unknown section '[{sorted(unknown)[0]}]' in the scenario")
    parts = {name: update_params(cls(), name, data.get(name, {}), "the scenario")
             for name, cls in SCENARIO_SECTIONS.items()}
    preset = MODE_PRESETS[parts["flight"].mode]
    vehicle_data = {name: dict(data.get(name, {})) for name in VEHICLE_SECTIONS}
    vehicle_data["vehicle"].setdefault("mass_kg", NOMINAL_MASS_KG)
    vehicle_data["controller"] = {**preset, **vehicle_data["controller"]}
    vehicle = vehicle_from_dict(vehicle_data, source="scenario")
    # The simulator flies every value, set or default: as a vehicle file `sim` writes, all given
    vehicle = replace(vehicle, given=frozenset(f"{name}.{f.name}" for name, cls in VEHICLE_SECTIONS.items()
                                               for f in fields(cls)))
    if parts["sensors"].force_sign not in (1.0, -1.0):
        raise UsageError("sensors.force_sign must be 1 or -1")
    return Scenario(vehicle=vehicle, **parts)


@dataclass(frozen=True)
class ResolvedSurface:
    material: str
    stiffness_n_per_m: float  # K_e
    cor_surface: float  # e_s


def resolve_surface(spec: SurfaceSpec, rng: np.random.Generator,
                    library: dict[str, Material] | None = None) -> ResolvedSurface:
    """The surface's `K_e` and `e_s`: given, or from the material (middle or a draw)."""
    material: Material | None = None
    if spec.material != "custom":
        library = library or load_library()
        if spec.material not in library:
            raise UsageError(f"unknown material '{spec.material}' (known: {', '.join(library)}, custom)")
        material = library[spec.material]
    k_e, e_s = spec.surface_stiffness_n_per_m, spec.cor_surface
    draw_k: float | None
    draw_e: float | None
    if material is not None and spec.draw == "random":
        lo, hi = np.log(material.stiffness_range)
        draw_k, draw_e = float(np.exp(rng.uniform(lo, hi))), float(rng.uniform(*material.cor_range))
    elif material is not None:
        draw_k, draw_e = material.nominal_stiffness, material.nominal_cor
    else:
        draw_k, draw_e = None, None
    k_e = k_e if k_e is not None else draw_k
    e_s = e_s if e_s is not None else draw_e
    if k_e is None or e_s is None:
        raise UsageError("a custom surface needs surface.surface_stiffness_n_per_m and surface.cor_surface")
    if not 0.0 < e_s < 1.0:
        raise UsageError(f"surface.cor_surface must lie in (0, 1), not {e_s}")
    return ResolvedSurface(spec.material, float(k_e), float(e_s))
