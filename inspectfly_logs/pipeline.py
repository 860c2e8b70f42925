"""From a log path to a report: read, choose signals, resolve the vehicle, analyse.

Checks happen in the contract's order: the arguments, then reading the log (exit 3),
then finding the signals (exit 4), then the vehicle (exit 2). The analysis (scipy's
0.5 s of imports) is imported once the log has been read: a damaged or wrong log is
told at once.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .config.materials import load_library
from .config.vehicle import find_vehicle_file, resolve_vehicle
from .errors import UsageError
from .io import RoleReport, choose_signals, open_log, read_flight
from .options import AnalyzeOptions, check_options

if TYPE_CHECKING:
    from .analysis.analyze import Analysis


def signals_section(reports: dict[str, RoleReport], flight) -> dict[str, dict[str, Any]]:
    out = {}
    for role, rep in reports.items():
        if rep.choice is None or role not in flight.signals:
            continue
        sig = flight.signals[role]
        out[role] = {"selector": str(rep.choice.selector), "rate_hz": sig.rate_hz, "reason": rep.choice.reason,
                     "samples": len(sig)}
    replayed = flight.get("replayed_command")
    if replayed is not None:
        out["command"] = {"selector": None, "rate_hz": replayed.rate_hz, "samples": len(replayed),
                          "reason": "none logged: replayed from the vehicle file's controller"}
    return out


def analyze_log(log: Path, opts: AnalyzeOptions) -> tuple[Analysis, dict[str, dict[str, Any]], str]:
    """The analysis, the report's `signals` section and where the vehicle came from."""
    check_options(opts)
    library = load_library(opts.materials)
    reader = open_log(log, opts.time)
    reports = choose_signals(reader, opts.selectors)
    flight = read_flight(reader, reports)
    if opts.time == "header" and flight.source.format.is_csv:
        flight.source.warnings.append("a CSV has one clock: --time header makes no difference")
    found = None if opts.vehicle_file else find_vehicle_file(log)
    vehicle = resolve_vehicle(log, opts.vehicle_file or found, opts.mass_kg, opts.tool_stiffness)
    if vehicle.mass_kg is None:
        raise UsageError("no vehicle mass: give --mass KG or --vehicle FILE.toml "
                         "(no NAME.vehicle.toml or vehicle.toml was found beside the log)")
    if found is not None:
        flight.source.warnings.append(f"vehicle file found beside the log: {found}")
    from .analysis.analyze import analyze_flight
    from .replay.replay import replayed_command, state_on_force_clock

    # A given selector fixes the sign: the reader has already applied its '-' (negated once, here never again).
    force_choice = reports["force"].choice
    force_sign = 1.0 if force_choice is not None and force_choice.reason.startswith("given") else None
    flight, moved = state_on_force_clock(flight, vehicle, force_sign)
    if moved is not None:
        flight.source.warnings.append(moved)
    replayed, note = replayed_command(flight, vehicle, force_sign)
    if replayed is not None:
        flight.signals["replayed_command"] = replayed
    if note is not None:
        flight.source.warnings.append(note)
    analysis = analyze_flight(flight, vehicle, library, opts.bounce_gap_s, force_sign=force_sign,
                              vehicle_from_file=vehicle.source not in ("defaults", "flags"))
    return analysis, signals_section(reports, flight), vehicle.source
