"""`inspectfly info`: what a log holds and which signals the analysis would use."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..config.vehicle import find_vehicle_file, load_vehicle
from ..errors import MissingSignal
from ..flight import ROLES, LogFormat
from ..io import choose_signals, open_log


def describe(log: Path, selectors: dict[str, str | None], vehicle_file: Path | None,
             time: str = "log") -> dict[str, Any]:
    """A plain summary of the log (exit 0 for any readable log)."""
    reader = open_log(log, time)
    topics = reader.topics()
    reports = choose_signals(reader, selectors)
    firsts = [t.first_ns for t in topics if t.first_ns is not None]
    lasts = [t.last_ns for t in topics if t.last_ns is not None]
    origin = min(firsts) if firsts else None
    signals: dict[str, Any] = {}
    lags: dict[str, float] = {}
    for role in ROLES:
        rep = reports[role]
        signals[role] = {
            "selector": str(rep.choice.selector) if rep.choice else None,
            "reason": rep.choice.reason if rep.choice else
            ("several candidates: choose one with --" + role if rep.candidates else "none found"),
            "candidates": [{"selector": str(c.selector), "reason": c.reason} for c in rep.candidates],
        }
    warnings = list(reader.warnings)
    force_choice = reports["force"].choice
    if force_choice is None:
        warnings.append("no force signal: analyze needs one (name it with --force)")
    else:
        try:
            flight = reader.read({"force": force_choice})
            force_sig = flight.signals["force"]
            if len(force_sig) == 0:
                warnings.append("the force signal has no valid samples")
            resolved = force_sig.selector
            axis = resolved[-1] if "{axis}" in signals["force"]["selector"] else None
            signals["force"]["selector"] = resolved
            if axis:  # the interaction axis, as the force shows it
                for role in ROLES:
                    sel = signals[role]["selector"]
                    if sel and "{axis}" in sel:
                        signals[role]["selector"] = sel.replace("{axis}", axis)
                signals["force"]["reason"] += f"; axis {axis}: the force's largest excursion"
            warnings += [w for w in flight.source.warnings if w not in warnings]
            lags = flight.source.clock_offsets
        except MissingSignal as exc:
            warnings.append(str(exc))
            signals["force"]["selector"] = None
            signals["force"]["reason"] = "selector names nothing in the log"
    if reader.format == LogFormat.MCAP and signals["position"]["selector"]:
        for role in ("x", "z"):
            signals[role]["reason"] = "the position's pose: its other two axes"
    path = vehicle_file or find_vehicle_file(log)
    vehicle = None
    if path is not None:
        v = load_vehicle(path)
        vehicle = {"path": str(path), "found": vehicle_file is None,
                   "mass_kg": v.vehicle.mass_kg, "tool_stiffness_n_per_m": v.vehicle.tool_stiffness_n_per_m}
    return {
        "path": str(log),
        "format": str(reader.format) if not getattr(reader, "is_sim", False) else str(LogFormat.CSV_SIM),
        "start_time_ns": None if reader.format.is_csv else origin,
        "duration_s": (max(lasts) - origin) * 1e-9 if origin is not None and lasts else 0.0,
        "topics": [{"name": t.name, "type": t.type, "count": t.count, "rate_hz": t.rate_hz,
                    "t_first": (t.first_ns - origin) * 1e-9 if t.first_ns is not None and origin is not None else None,
                    "t_last": (t.last_ns - origin) * 1e-9 if t.last_ns is not None and origin is not None else None}
                   for t in topics],
        "signals": signals,
        "header_lag_s": lags,
        "vehicle": vehicle,
        "warnings": warnings,
    }


def render_text(summary: dict[str, Any]) -> str:
    lines = [summary["path"], f"  format    {summary['format']}",
             f"  duration  {summary['duration_s']:.3f} s"]
    if summary["start_time_ns"] is not None:
        lines.append(f"  start     {summary['start_time_ns']} ns since the epoch")
    lines.append("")
    width = max([len(t["name"]) for t in summary["topics"]] + [6])
    lines.append(f"  {'signal':<{width}}  {'type':<20} {'count':>8} {'rate':>11} {'first s':>9} {'last s':>9}")
    for t in summary["topics"]:
        rate = f"{t['rate_hz']:.1f} Hz" if t["rate_hz"] else "-"
        first = f"{t['t_first']:.3f}" if t["t_first"] is not None else "-"
        last = f"{t['t_last']:.3f}" if t["t_last"] is not None else "-"
        lines.append(f"  {t['name']:<{width}}  {t['type']:<20} {t['count']:>8} {rate:>11} {first:>9} {last:>9}")
    lines += ["", "  used for"]
    for role, s in summary["signals"].items():
        chosen = s["selector"] or "-"
        lines.append(f"    {role:<11} {chosen:<{width}}  ({s['reason']})")
        if s["selector"] is None and s["candidates"]:
            lines.append("              candidates: " + ", ".join(c["selector"] for c in s["candidates"]))
    for topic, lag in summary.get("header_lag_s", {}).items():
        lines.append(f"    clock     {topic}: log time − header stamp {lag * 1e3:+.3f} ms (median)")
    v = summary["vehicle"]
    lines.append("")
    if v:
        how = "found beside the log" if v["found"] else "given"
        mass = f"{v['mass_kg']:g} kg" if v["mass_kg"] is not None else "no mass"
        lines.append(f"  vehicle   {v['path']} ({how}): {mass}, K_u {v['tool_stiffness_n_per_m']:g} N/m")
    else:
        lines.append("  vehicle   no vehicle file (analyze will need --mass or --vehicle)")
    for w in summary["warnings"]:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
