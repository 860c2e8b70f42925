"""The material library: ranges of `K_e` and `e_s` per material (physics.md §6)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..errors import UsageError


@dataclass(frozen=True)
class Material:
    name: str
    stiffness_range: tuple[float, float]  # K_e, N/m
    cor_range: tuple[float, float]  # e_s
    source: str = ""

    @property
    def nominal_stiffness(self) -> float:
        """The geometric middle of the `K_e` range."""
        return math.sqrt(self.stiffness_range[0] * self.stiffness_range[1])

    @property
    def nominal_cor(self) -> float:
        return 0.5 * (self.cor_range[0] + self.cor_range[1])


def _range(name: str, key: str, value: object) -> tuple[float, float]:
    ok = (isinstance(value, list) and len(value) == 2
          and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value))
    if not ok or not 0 < value[0] <= value[1]:  # type: ignore[index]
        raise UsageError(f"material '{name}': {key} must be [low, high] with 0 < low <= high")
    return float(value[0]), float(value[1])  # type: ignore[index]


def parse_library(text: str, where: str) -> dict[str, Material]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"bad material library {where}: {exc}") from None
    table = data.get("materials")
    if not isinstance(table, dict) or not table:
        raise UsageError(f"material library {where} has no [materials.NAME] tables")
    library = {}
    for name, entry in table.items():
        if not isinstance(entry, dict):
            raise UsageError(f"material '{name}' in {where} must be a table")
        unknown = set(entry) - {"surface_stiffness_n_per_m", "cor_surface", "source"}
        if unknown:
            raise UsageError(f"unknown key '{sorted(unknown)[0]}' for material '{name}' in {where}")
        cor = _range(name, "cor_surface", entry.get("cor_surface"))
        if cor[1] > 1.0:
            raise UsageError(f"material '{name}': cor_surface must not exceed 1")
        library[name] = Material(name, _range(name, "surface_stiffness_n_per_m",
                                               entry.get("surface_stiffness_n_per_m")),
                                 cor, str(entry.get("source", "")))
    return library


def load_library(path: Path | None = None) -> dict[str, Material]:
    """The user's library, or the default one shipped in the package."""
    if path is None:
        text = resources.files("inspectfly_logs.config").joinpath("materials.toml").read_text("utf-8")
        return parse_library(text, "(default library)")
    if not path.is_file():
        raise UsageError(f"material library not found: {path}")
    return parse_library(path.read_text(encoding="utf-8"), str(path))
