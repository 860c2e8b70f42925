"""A material library from labelled flights (`inspectfly calibrate`).

Each material's region comes from the distribution of its flights' surface estimates,
in `e_s` and in log `K_e`. The library's model of a material is a box (classify.py), a
range of surfaces, so a region is the box those estimates were drawn from: the
unbiased estimate of a uniform's ends, `[min − R/(n−1), max + R/(n−1)]` with `R` the
estimates' range, and never less than `min − 1.96·σ`, `max + 1.96·σ` with `σ` their
own uncertainty (so that one flight gives its own 95% interval). Where
the tool spring hid `K_e` (only a lower bound measured), the region starts below the
lowest bound and is open above. The library is written as TOML in the `--materials`
layout, with what it was made from in comments, for a person to review and edit.
"""

from __future__ import annotations

import math
import random
import statistics
from dataclasses import dataclass
from typing import Any

from ..analysis.classify import COR_SIGMA_FLOOR, LOG_K_SIGMA_FLOOR, classify
from ..analysis.estimate import SurfaceEstimate
from ..analysis.uncertainty import Estimate
from ..config.materials import Material
from . import summary as sm

Z95 = 1.959963984540054
OPEN_DECADES = 3.0  # the upper end of a region known only from below: 10³ above the highest bound


@dataclass(frozen=True)
class Calibrated:
    material: Material
    flights: int
    cor_values: list[float]
    k_values: list[float]
    k_bounds: list[float]
    note: str


def _sigma(row: dict[str, Any], key: str, log: bool) -> float | None:
    lo, hi = row[f"{key}_ci_low"], row[f"{key}_ci_high"]
    if lo is None or hi is None or (log and (lo <= 0 or hi <= 0)):
        return None
    return ((math.log(hi) - math.log(lo)) if log else (hi - lo)) / (2 * Z95)


def _region(values: list[float], sigmas: list[float], floor: float) -> tuple[float, float]:
    """The box the values were drawn from, widened by their own uncertainty."""
    n, lo, hi = len(values), min(values), max(values)
    own = math.sqrt(statistics.fmean([s * s for s in sigmas])) if sigmas else 0.0
    margin = max(Z95 * max(own, floor), (hi - lo) / (n - 1) if n > 1 else 0.0)
    return lo - margin, hi + margin


def calibrate_material(name: str, rows: list[dict[str, Any]], base: Material | None) -> Calibrated | None:
    """One material's region from its labelled rows; None without a single e_s estimate."""
    with_cor = [r for r in rows if r["cor_surface"] is not None]
    if not with_cor:
        return None
    cor = [r["cor_surface"] for r in with_cor]
    lo, hi = _region(cor, [s for r in with_cor if (s := _sigma(r, "cor_surface", False))], COR_SIGMA_FLOOR)
    cor_range = (max(lo, 1e-3), min(hi, 1.0))
    k_rows = [r for r in rows if r["surface_stiffness_n_per_m"] and r["surface_stiffness_n_per_m"] > 0]
    ks = [r["surface_stiffness_n_per_m"] for r in k_rows]
    bounds = [r["surface_stiffness_lower_n_per_m"] for r in rows
              if r["surface_stiffness_n_per_m"] is None and r["surface_stiffness_lower_n_per_m"]]
    if ks:
        lk = [math.log(k) for k in ks]
        klo, khi = _region(lk, [s for r in k_rows if (s := _sigma(r, "surface_stiffness_n_per_m", True))],
                           LOG_K_SIGMA_FLOOR)
        if bounds:  # a flight that saw only a bound still says how stiff the surface is at least
            khi = max(khi, math.log(max(bounds)))
        k_range, k_note = (math.exp(klo), math.exp(khi)), f"K_e from {len(ks)} flights"
    elif bounds:
        low = math.log(min(bounds)) - Z95 * LOG_K_SIGMA_FLOOR
        k_range = (math.exp(low), max(bounds) * 10 ** OPEN_DECADES)
        k_note = f"K_e only bounded below ({len(bounds)} flights: K_t near the tool spring), open above"
    elif base is not None:
        k_range, k_note = base.stiffness_range, "K_e not measured: the range of the library used for the analysis"
    else:
        k_range, k_note = (1.0, 1e12), "K_e not measured: any"
    note = (f"calibrated from {len(rows)} flights: e_s median {statistics.median(cor):.3f} "
            f"({min(cor):.3f}–{max(cor):.3f}, {len(cor)} estimates); {k_note}")
    if ks:
        note += f", median {statistics.median(ks):.3g} N/m"
    return Calibrated(Material(name, k_range, cor_range, note), len(rows), cor, ks, bounds, note)


def calibrate(rows: list[dict[str, Any]], base: dict[str, Material]) -> tuple[dict[str, Calibrated], list[str]]:
    """The library from labelled, analysed rows, and what could not be calibrated."""
    labelled = [r for r in rows if r["label"] and r["status"] == "ok"]
    names = [n for n in base if any(r["label"] == n for r in labelled)]
    names += sorted({r["label"] for r in labelled} - set(names))
    out, notes = {}, []
    for name in names:
        cal = calibrate_material(name, [r for r in labelled if r["label"] == name], base.get(name))
        if cal is None:
            notes.append(f"{name}: no flight gave a surface CoR estimate, so it is not in the library")
        else:
            out[name] = cal
    return out, notes


def split(rows: list[dict[str, Any]], test_fraction: float, seed: int) -> tuple[list[dict], list[dict]]:
    """Held-out flights, drawn per material so that every material keeps a flight to learn from."""
    rng = random.Random(seed)
    train, test = [], []
    by_label: dict[str, list[dict]] = {}
    for r in rows:
        by_label.setdefault(r["label"] or "", []).append(r)
    for label, group in sorted(by_label.items()):
        group = list(group)
        rng.shuffle(group)
        n_test = min(round(test_fraction * len(group)), len(group) - 1) if label else 0
        test += group[:n_test]
        train += group[n_test:]
    return train, test


def surface_of(row: dict[str, Any]) -> SurfaceEstimate:
    """A row's surface estimate, as the classifier takes it."""

    def est(key: str) -> Estimate:
        lo, hi = row[f"{key}_ci_low"], row[f"{key}_ci_high"]
        ci = (lo, hi) if lo is not None and hi is not None else None
        return Estimate(row[key], ci)

    return SurfaceEstimate(est("cor"), est("cor_surface"), est("contact_stiffness_n_per_m"),
                           est("surface_stiffness_n_per_m"), row["surface_stiffness_lower_n_per_m"],
                           row["pulses_used"] or 0)


def reclassify(rows: list[dict[str, Any]], library: dict[str, Material]) -> list[dict[str, Any]]:
    """The rows with their verdicts against another library."""
    out = []
    for r in rows:
        if r["status"] != "ok":
            out.append(r)
            continue
        c = classify(surface_of(r), library)
        out.append({**r, "material": c.material, "confidence": c.confidence})
    return out


def library_toml(cal: dict[str, Calibrated], header: list[str]) -> str:
    """The `--materials` layout, with its provenance in comments."""
    lines = [f"# {h}" if h else "#" for h in header] + [""]
    for name, c in cal.items():
        m = c.material
        lines += [f"[materials.{_key(name)}]",
                  f"surface_stiffness_n_per_m = [{m.stiffness_range[0]:.4g}, {m.stiffness_range[1]:.4g}]",
                  f"cor_surface = [{m.cor_range[0]:.4f}, {m.cor_range[1]:.4f}]",
                  f"source = {_string(m.source)}", ""]
    return "\n".join(lines)


def _key(name: str) -> str:
    bare = name.replace("_", "").replace("-", "").isalnum() and name.isascii()
    return name if bare else _string(name)


def _string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def evaluation(test: list[dict[str, Any]], libraries: dict[str, dict[str, Material]]) -> dict[str, Any]:
    """How each library classifies the held-out flights."""
    out = {}
    for what, library in libraries.items():
        rows = reclassify(test, library)
        out[what] = {"confusion": sm.confusion(rows, list(library)).to_dict(),
                     "disagreements": sm.disagreements(rows)}
    return out
