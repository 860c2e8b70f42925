"""The report of an analysis: the contract's JSON, a terminal summary, Markdown and a
per-impact CSV. Values in, text out; files are written whole or not at all."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Required, TypedDict

from ..analysis.analyze import Analysis
from ..analysis.estimate import PulseEstimate
from ..analysis.uncertainty import Estimate
from ..io.atomic import atomic_write_text

SCHEMA_VERSION = "1"


def _num(x: float | None, digits: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


def _put(d: dict[str, Any], key: str, est: Estimate) -> None:
    d[key] = _num(est.value)
    if est.ci is not None and est.value is not None:
        d[f"{key}_ci"] = [_num(est.ci[0]), _num(est.ci[1])]
    if est.method:
        d[f"{key}_method"] = est.method
    if est.value is None and est.reason:
        d[f"{key}_reason"] = est.reason


def pulse_dict(p: PulseEstimate) -> dict[str, Any]:
    d: dict[str, Any] = {
        "t_onset": _num(p.t_onset, 9),
        "t_separation": _num(p.t_separation, 9),
        "duration_s": _num(p.duration_s),
    }
    _put(d, "approach_velocity_mps", p.approach_velocity)
    _put(d, "rebound_velocity_mps", p.rebound_velocity)
    _put(d, "cor", p.cor)
    _put(d, "cor_surface", p.cor_surface)
    d["peak_force_n"] = _num(p.peak_force_n)
    _put(d, "contact_stiffness_n_per_m", p.k_contact)
    _put(d, "surface_stiffness_n_per_m", p.k_surface)
    d["surface_stiffness_lower_n_per_m"] = _num(p.k_surface_lower)
    d["paper_energy_index_j"] = _num(p.paper_energy_index_j)
    d["paper_energy_index_note"] = "½·m·(v⁺)², the paper's 'K_t': an energy in J, not a stiffness"
    d["force_samples"] = p.pulse.samples
    d["held"] = p.pulse.held
    d["checks"] = {k: _num(float(v)) for k, v in p.checks.items() if v is not None}
    if p.fit is not None:
        d["fit"] = {"damping_ratio": _num(p.fit.zeta), "rms_residual_n": _num(p.fit.rms_n),
                    "samples": p.fit.n, "impulse_n_s": _num(p.fit.impulse),
                    "actuator_lag_s": _num(p.fit.actuator_lag_s)}
    return d


class SourceSection(TypedDict, total=False):
    path: Required[str]
    format: Required[str]
    start_time_ns: Required[int | None]
    duration_s: Required[float | None]
    recovered: dict[str, Any]
    header_lag_s: dict[str, float | None]
    stamp_aligned_topics: list[str]
    command_offset_s: float | None  # a command on its own clock: its times less the force's, as measured
    command_offset_sigma_s: float | None


class PhaseRow(TypedDict):
    phase: str
    t_start: float  # phases' bounds are always finite (sample times)
    t_end: float


class ForceSection(TypedDict):
    sign: float
    noise_floor_n: float | None


#: The analysis report (contract.md's JSON keys), as `build_report` makes it. An
#: impact (`pulse_dict`) and the surface keep open dicts: each estimate adds its
#: `_ci`, `_method` or `_reason` keys.
class Report(TypedDict):
    schema_version: str
    source: SourceSection
    vehicle: dict[str, Any]
    signals: dict[str, dict[str, Any]]
    phases: list[PhaseRow]
    phase_source: str
    impacts: list[dict[str, Any]]
    surface: dict[str, Any]
    contacts: list[dict[str, Any]]
    contact: dict[str, Any] | None
    force: ForceSection
    warnings: list[str]


def build_report(an: Analysis, signals: dict[str, dict[str, Any]], vehicle_from: str) -> Report:
    src = an.flight.source
    source: SourceSection = {"path": src.path, "format": str(src.format), "start_time_ns": src.start_time_ns,
                             "duration_s": _num(src.duration_s)}
    if src.recovered is not None:
        source["recovered"] = src.recovered
    if src.clock_offsets:  # median log (receive) time − header stamp, per topic
        source["header_lag_s"] = {t: _num(v) for t, v in src.clock_offsets.items()}
    if src.stamp_aligned:
        source["stamp_aligned_topics"] = list(src.stamp_aligned)
    if an.command_offset is not None:  # measured at the impacts' steps (analysis/actuator.py); moved by it
        source["command_offset_s"] = _num(an.command_offset.offset_s)
        source["command_offset_sigma_s"] = _num(an.command_offset.sigma_s)
    impacts = []
    warnings = list(an.warnings)
    for k, imp in enumerate(an.impacts):
        first = pulse_dict(imp[0])
        first["bounces"] = [pulse_dict(b) for b in imp[1:]]
        impacts.append(first)
        missing = [f"{key}: {first[key + '_reason']}" for key in
                   ("cor", "cor_surface", "contact_stiffness_n_per_m", "surface_stiffness_n_per_m",
                    "approach_velocity_mps", "rebound_velocity_mps")
                   if first.get(key) is None and first.get(key + "_reason")]
        if missing:
            warnings.append(f"impact {k + 1} at {imp[0].t_onset:.3f} s: " + "; ".join(missing))
    cls = an.classification
    s = an.surface
    surface: dict[str, Any] = {"material": cls.material, "confidence": _num(cls.confidence, 4)}
    _put(surface, "cor_surface", s.cor_surface)
    _put(surface, "surface_stiffness_n_per_m", s.k_surface)
    surface["surface_stiffness_lower_n_per_m"] = _num(s.k_surface_lower)
    _put(surface, "contact_stiffness_n_per_m", s.k_contact)
    _put(surface, "cor", s.cor)
    surface["pulses_used"] = s.n_pulses
    surface["probabilities"] = {k: _num(v, 4) for k, v in cls.probabilities.items()}
    surface["basis"] = cls.basis
    if cls.material is None and an.impacts:
        warnings.append("no surface estimate: no impact could be fitted")
    elif cls.material == "unknown":
        warnings.append(f"the surface matches no material of the library ({cls.basis})")
    contacts = [{
        "t_start": _num(c.span.t_start, 9), "t_end": _num(c.span.t_end, 9),
        "duration_s": _num(c.span.t_end - c.span.t_start), "mean_force_n": _num(c.mean_force_n),
        "force_error_rms_n": _num(c.force_error_rms_n), "noise_floor_n": _num(c.noise_floor_n),
        "time_to_steady_s": _num(c.time_to_steady_s), "losses_of_contact": c.span.losses,
        "t_steady": _num(c.t_steady, 9), "t_steady_end": _num(c.t_unsteady, 9),
        "steady_duration_s": _num(c.steady_duration_s),
        "desired_force_n": _num(c.desired_force_n), "desired_force_from": c.desired_from,
    } for c in an.contacts]
    return {
        "schema_version": SCHEMA_VERSION,
        "source": source,
        "vehicle": {"mass_kg": an.vehicle.vehicle.mass_kg,
                    "tool_stiffness_n_per_m": an.vehicle.vehicle.tool_stiffness_n_per_m,
                    "from": vehicle_from, "operational_inertia_kg": _num(an.model.mass),
                    "actuator_lag_s": _num(an.model.actuator_lag),
                    "actuator_lag_sigma_ln": _num(an.model.actuator_lag_sigma),
                    "actuator_lag_from": ("the log's command and velocity, with the vehicle's as prior"
                                          if an.actuator_lag is not None else "the vehicle"),
                    "actuator_lag_from_log_s": _num(an.actuator_lag.lag_s) if an.actuator_lag else None},
        "signals": signals,
        "phases": [{"phase": p.phase, "t_start": float(f"{p.t_start:.9g}"), "t_end": float(f"{p.t_end:.9g}")}
                   for p in an.segmentation.phases],
        "phase_source": an.segmentation.phase_source,
        "impacts": impacts,
        "surface": surface,
        "contacts": contacts,
        "contact": summarise_contacts(contacts),
        "force": {"sign": an.segmentation.sign, "noise_floor_n": _num(an.segmentation.noise_n)},
        "warnings": warnings,
    }


def summarise_contacts(contacts: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The contract's `contact`: the contacts summed up. The mean force and the error
    are over the steady parts, so they are weighted by the steady parts' durations."""
    if not contacts:
        return None
    steady = [(c, c["steady_duration_s"]) for c in contacts if c["force_error_rms_n"] is not None]
    weight = sum(d for _, d in steady)
    mean = rms = None
    if steady and weight > 0:
        mean = sum(c["mean_force_n"] * d for c, d in steady) / weight
        rms = math.sqrt(sum(c["force_error_rms_n"] ** 2 * d for c, d in steady) / weight)
    elif steady:
        mean = steady[0][0]["mean_force_n"]
        rms = steady[0][0]["force_error_rms_n"]
    return {
        "t_start": min(c["t_start"] for c in contacts),
        "t_end": max(c["t_end"] for c in contacts),
        "duration_s": _num(sum(c["duration_s"] for c in contacts)),
        "mean_force_n": _num(mean),
        "force_error_rms_n": _num(rms),
        "noise_floor_n": contacts[0]["noise_floor_n"],
        "time_to_steady_s": contacts[0]["time_to_steady_s"],
        "losses_of_contact": sum(c["losses_of_contact"] for c in contacts),
        "steady_duration_s": _num(weight),
    }


# -- text -------------------------------------------------------------------------
def _pm(value: float | None, ci: list[float] | None, fmt: str = ".3f") -> str:
    if value is None:
        return "-"
    if not ci:
        return format(value, fmt)
    half = 0.5 * (ci[1] - ci[0])
    return f"{format(value, fmt)} ±{format(half, fmt)}"


def _stiff(d: dict[str, Any], key: str) -> str:
    v = d.get(key)
    if v is not None:
        ci = d.get(key + "_ci")
        return f"{v:.3g}" + (f" [{ci[0]:.3g}, {ci[1]:.3g}]" if ci else "")
    lower = d.get("surface_stiffness_lower_n_per_m") if key.startswith("surface") else None
    return f"≥ {lower:.3g}" if lower else "-"


def _rows(report: Report) -> list[list[str]]:
    rows = []
    for k, imp in enumerate(report["impacts"], 1):
        for b, p in enumerate([imp] + imp["bounces"]):
            rows.append([
                f"{k}" if b == 0 else f"{k}.{b}",
                f"{p['t_onset']:.4f}",
                f"{p['duration_s'] * 1e3:.1f}" if p["duration_s"] is not None else "held",
                _pm(p["approach_velocity_mps"], None),
                _pm(p["rebound_velocity_mps"], None),
                _pm(p["cor"], p.get("cor_ci")),
                _pm(p["cor_surface"], p.get("cor_surface_ci")),
                _stiff(p, "contact_stiffness_n_per_m"),
                _stiff(p, "surface_stiffness_n_per_m"),
                f"{p['peak_force_n']:.1f}",
                str(p["force_samples"]),
            ])
    return rows


HEAD = ["impact", "onset s", "ms", "v⁻ m/s", "v⁺ m/s", "CoR (95%)", "e_s (95%)", "K_t N/m", "K_e N/m",
        "peak N", "samples"]


def pulse_summary(p: dict[str, Any]) -> str:
    """One line of a pulse's estimates, as the reports print them (a figure's or an event's text)."""
    if p["held"]:
        parts = ["held (no rebound)"]
    else:
        parts = [f"CoR {_pm(p['cor'], p.get('cor_ci'))}", f"e_s {_pm(p['cor_surface'], p.get('cor_surface_ci'))}"]
    parts += [f"K_t {_stiff(p, 'contact_stiffness_n_per_m')} N/m", f"K_e {_stiff(p, 'surface_stiffness_n_per_m')} N/m",
              f"v⁻ {_pm(p['approach_velocity_mps'], None)} m/s", f"peak {p['peak_force_n']:.2f} N"]
    return ", ".join(parts)


def verdict_text(report: Report) -> str:
    s = report["surface"]
    if s["material"] is None:
        return "no surface estimate"
    es = _pm(s["cor_surface"], s.get("cor_surface_ci"))
    conf = f" (confidence {s['confidence']:.2f})" if s["confidence"] is not None else ""
    return (f"{s['material']}{conf}: e_s {es}, K_e {_stiff(s, 'surface_stiffness_n_per_m')} N/m, "
            f"K_t {_stiff(s, 'contact_stiffness_n_per_m')} N/m, apparent CoR {_pm(s['cor'], s.get('cor_ci'))}")


def render_text(report: Report) -> str:
    src, veh = report["source"], report["vehicle"]
    out = [f"{src['path']}  ({src['format']}, {src['duration_s']:.2f} s)",
           f"vehicle  {veh['mass_kg']:g} kg, K_u {veh['tool_stiffness_n_per_m']:g} N/m  (from {veh['from']})", ""]
    out.append(f"phases ({report['phase_source']})")
    out += [f"  {p['phase']:<9} {p['t_start']:8.3f} – {p['t_end']:8.3f} s" for p in report["phases"]]
    out.append("")
    rows = _rows(report)
    if rows:
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(HEAD)]
        out.append("impacts")
        out.append("  " + "  ".join(h.ljust(w) for h, w in zip(HEAD, widths)))
        out += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    else:
        out.append("impacts  none")
    out += ["", "surface  " + verdict_text(report)]
    for c in report["contacts"]:
        steady = f"{c['time_to_steady_s']:.3f} s" if c["time_to_steady_s"] is not None else "never"
        out.append(f"contact  {c['t_start']:.2f}–{c['t_end']:.2f} s: steady mean {_pm(c['mean_force_n'], None)} N, "
                   f"error {_pm(c['force_error_rms_n'], None)} N RMS (noise floor {c['noise_floor_n']:.3f} N), "
                   "steady after "
                   f"{steady}, {c['losses_of_contact']} losses of contact")
    if report["warnings"]:
        out += ["", "warnings"] + [f"  - {w}" for w in report["warnings"]]
    return "\n".join(out)


def render_markdown(report: Report, figures: dict[str, Any] | None = None) -> str:
    """The report as Markdown; `figures` (paths relative to report.md, by kind) are embedded."""
    figures = figures or {}
    src, veh = report["source"], report["vehicle"]
    out = [f"# inspectfly report: `{Path(src['path']).name}`", "",
           f"- log: `{src['path']}` ({src['format']}, {src['duration_s']:.2f} s)",
           f"- vehicle: {veh['mass_kg']:g} kg, tool spring K_u {veh['tool_stiffness_n_per_m']:g} N/m "
           f"(from {veh['from']})",
           f"- surface: **{verdict_text(report)}**", ""]
    if figures.get("flight"):
        out += [f"![position, velocity and force against time, phase boundaries dashed]({figures['flight']})", ""]
    out += ["## Phases", "", "| phase | start s | end s |", "| --- | --- | --- |"]
    out += [f"| {p['phase']} | {p['t_start']:.3f} | {p['t_end']:.3f} |" for p in report["phases"]]
    out += ["", "## Impacts", ""]
    rows = _rows(report)
    if rows:
        out.append("| " + " | ".join(HEAD) + " |")
        out.append("|" + " --- |" * len(HEAD))
        out += ["| " + " | ".join(r) + " |" for r in rows]
        out += ["", "CoR is the apparent `−v⁺/v⁻`; `e_s` the surface's CoR in a free collision; ±: half the "
                "95% interval. The paper's `½·m·v⁺²` is in `report.json` as `paper_energy_index_j` (J)."]
    else:
        out.append("No impact was found.")
    for k, fig in enumerate(figures.get("impacts") or [], 1):
        out += ["", f"### Impact {k}", "", f"![impact {k}: measured force, fitted model and velocity]({fig})"]
    if figures.get("bounces"):
        out += ["", "### Velocity through each impact", "", f"![the velocity of every impact from its onset]"
                f"({figures['bounces']})"]
    if report["contacts"]:
        out += ["", "## Contacts", "", "| start s | end s | steady mean N | steady error RMS N | noise floor N | "
                "time to steady s | losses |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for c in report["contacts"]:
            steady = f"{c['time_to_steady_s']:.3f}" if c["time_to_steady_s"] is not None else "never"
            out.append(f"| {c['t_start']:.3f} | {c['t_end']:.3f} | {_pm(c['mean_force_n'], None)} | "
                       f"{_pm(c['force_error_rms_n'], None)} | {c['noise_floor_n']:.3f} | {steady} | "
                       f"{c['losses_of_contact']} |")
    if report["warnings"]:
        out += ["", "## Warnings", ""] + [f"- {w}" for w in report["warnings"]]
    return "\n".join(out) + "\n"


CSV_FIELDS = ["impact", "bounce", "t_onset", "t_separation", "duration_s", "approach_velocity_mps",
              "rebound_velocity_mps", "cor", "cor_ci_low", "cor_ci_high", "cor_surface", "cor_surface_ci_low",
              "cor_surface_ci_high", "peak_force_n", "contact_stiffness_n_per_m", "contact_stiffness_ci_low",
              "contact_stiffness_ci_high", "surface_stiffness_n_per_m", "surface_stiffness_lower_n_per_m",
              "paper_energy_index_j", "force_samples", "held"]


def impacts_csv(report: Report) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for k, imp in enumerate(report["impacts"], 1):
        for b, p in enumerate([imp] + imp["bounces"]):
            row = {f: p.get(f) for f in CSV_FIELDS}
            row.update(impact=k, bounce=b)
            for key, short in (("cor", "cor"), ("cor_surface", "cor_surface"),
                               ("contact_stiffness_n_per_m", "contact_stiffness")):
                ci = p.get(f"{key}_ci") or [None, None]
                row[f"{short}_ci_low"], row[f"{short}_ci_high"] = ci
            writer.writerow(row)
    return buf.getvalue()


def to_json(report: Mapping[str, Any]) -> str:
    return json.dumps(report, indent=2, ensure_ascii=False) + "\n"


def write_report_dir(report: Report, out: Path, figures: dict[str, Any] | None = None) -> list[Path]:
    """`report.json`, `report.md` and `impacts.csv` in `out`, each whole or not at all;
    `figures` (paths already written, by kind) are linked from report.md."""
    out.mkdir(parents=True, exist_ok=True)
    links = {kind: _relative(value, out) for kind, value in (figures or {}).items() if value}
    files = {"report.json": to_json(report), "report.md": render_markdown(report, links),
             "impacts.csv": impacts_csv(report)}
    paths = []
    for name, text in files.items():
        atomic_write_text(out / name, text)
        paths.append(out / name)
    return paths


def _relative(value: Any, base: Path) -> Any:
    if isinstance(value, list):
        return [_relative(v, base) for v in value]
    return Path(value).resolve().relative_to(base.resolve()).as_posix()
