"""The replay's report: JSON, a terminal summary, and the replayed signals as CSV."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any, TypedDict, cast

import numpy as np

from ..analysis.analyze import Analysis
from ..flight import STATE_NAMES
from ..io.atomic import atomic_write_text
from ..replay.replay import Replay
from .analysis import SCHEMA_VERSION, SourceSection, to_json


class StateRun(TypedDict):
    state: str
    t_start: float
    t_end: float | None


TicksSection = TypedDict("TicksSection", {"count": int, "rate_hz": float | None, "from": str})


class CommandSection(TypedDict):
    min_n: float
    max_n: float
    rms_n: float


#: The replay's report (contract.md's `replay --format json`), as `build_replay_report`
#: makes it. `agreement`, `saturation` and `what_if` come from the replay as open dicts.
class ReplayReport(TypedDict):
    schema_version: str
    source: SourceSection
    vehicle: dict[str, Any]
    ticks: TicksSection
    states: list[StateRun]
    command: CommandSection | None
    agreement: dict[str, Any] | None
    saturation: dict[str, Any]
    what_if: dict[str, Any] | None
    warnings: list[str]


def _runs(t: np.ndarray, codes: np.ndarray, t_end: float | None) -> list[StateRun]:
    out: list[StateRun] = []
    if t.size == 0:
        return out
    change = np.nonzero(np.diff(codes.astype(int)) != 0)[0] + 1
    starts = np.concatenate([[0], change])
    for i, s in enumerate(starts):
        end = float(t[starts[i + 1]]) if i + 1 < starts.size else t_end
        out.append({"state": STATE_NAMES[int(codes[s])], "t_start": float(t[s]), "t_end": end})
    return out


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.floating | np.integer):
        return _clean(value.item())
    return value


def build_replay_report(an: Analysis, rp: Replay, what_if: dict[str, Any] | None,
                        vehicle_from: str) -> ReplayReport:
    src = an.flight.source
    rate = 1.0 / float(np.median(np.diff(rp.t))) if rp.t.size > 1 else None
    report: ReplayReport = {
        "schema_version": SCHEMA_VERSION,
        "source": {"path": src.path, "format": str(src.format), "start_time_ns": src.start_time_ns,
                   "duration_s": src.duration_s},
        "vehicle": {"mass_kg": an.vehicle.vehicle.mass_kg, "operational_inertia_kg": an.model.mass,
                    "from": vehicle_from},
        "ticks": {"count": int(rp.t.size), "rate_hz": rate, "from": rp.ticks_from},
        "states": _runs(rp.t, rp.state, src.duration_s),
        "command": {"min_n": float(rp.command.min()), "max_n": float(rp.command.max()),
                    "rms_n": float(np.sqrt(np.mean(rp.command**2)))} if rp.command.size else None,
        "agreement": rp.agreement,
        "saturation": rp.saturation,
        "what_if": what_if,
        "warnings": list(an.warnings) + rp.warnings,
    }
    return cast(ReplayReport, _clean(report))  # the same keys, non-finite numbers as null


def render_replay_text(rep: ReplayReport) -> str:
    out = [f"{rep['source']['path']}: replayed {rep['ticks']['count']} ticks "
           f"({rep['ticks']['rate_hz']:.1f} Hz, {rep['ticks']['from']})", "", "replayed states"]
    out += [f"  {s['state']:<9} {s['t_start']:8.3f} – {s['t_end']:8.3f} s" for s in rep["states"]]
    ag = rep["agreement"]
    out.append("")
    if ag:
        if ag.get("state_agreement") is not None:
            out.append(f"state agreement with the log: {100 * ag['state_agreement']:.2f}% of the "
                       f"{ag['state_samples_compared']} logged state samples")
            tr = ag.get("transitions")
            if tr:
                taken = ", ".join(f"{x['t']:.3f} s" for x in tr["taken_from_log"]) or "none"
                out.append(f"  the plan's hover → approach taken from the log (at {taken}); "
                           f"{tr['matched']} of {tr['checked']} reactive transitions made by the replay too")
            d = ag.get("first_state_divergence")
            out.append("  never diverges" if d is None else
                       f"  first diverges at {d['t']:.3f} s: replayed {d['replayed']}, logged {d['logged']}")
        if ag.get("command_rms_difference_n") is not None:
            frac = ag.get("command_rms_fraction_of_range")
            share = f" ({100 * frac:.2f}% of its {ag['command_range_n']:.2f} N range)" if frac is not None else ""
            out.append(f"command difference: RMS {ag['command_rms_difference_n']:.4f} N{share}"
                       f", max {ag['command_max_difference_n']:.4f} N")
            d = ag.get("first_command_divergence")
            if d is not None:
                out.append(f"  first beyond 2% of the range at {d['t']:.3f} s in {d['state']}: "
                           f"replayed {d['replayed_n']:.3f} N, logged {d['logged_n']:.3f} N")
    else:
        out.append("the log has no controller state or command to compare with")
    sat = rep["saturation"]
    if sat["max_rotor_speed_fraction"] is not None:
        out.append(f"rotors: at most {100 * sat['max_rotor_speed_fraction']:.1f}% of the maximum speed "
                   f"(at {sat['t_max']:.3f} s)" + ("  SATURATED" if sat["saturated"] else ""))
    if sat["infeasible_ticks"]:
        out.append(f"  {sat['infeasible_ticks']} ticks need a rotor to spin backwards: the wrench is not reachable")
    wi = rep.get("what_if")
    if wi:
        what = f"overrides: {wi['overrides']}" if wi["overrides"] else "no overrides: validation"
        out += ["", f"what-if ({what})",
                f"  surface {wi['surface']['from']}: K_e {wi['surface']['surface_stiffness_n_per_m']:.3g} N/m, "
                f"e_s {wi['surface']['cor_surface']:.3f}",
                f"  {'':<24} {'logged':>12} {'simulated':>12}"]
        for key in ("impacts", "bounces", "peak_force_n", "time_to_steady_s", "force_error_rms_n",
                    "losses_of_contact"):
            a, b = wi["logged"].get(key), wi["simulated"].get(key)
            fa = "-" if a is None else (f"{a:.3f}" if isinstance(a, float) else str(a))
            fb = "-" if b is None else (f"{b:.3f}" if isinstance(b, float) else str(b))
            out.append(f"  {key:<24} {fa:>12} {fb:>12}")
        val = wi.get("validation")
        if val:
            out.append(f"  force trace: RMS difference {val['force_rms_difference_n']:.3f} N, peak "
                       f"{val['peak_force_log_n']:.2f} → {val['peak_force_sim_n']:.2f} N, first touch "
                       f"{1e3 * val['first_touch_time_difference_s']:+.1f} ms")
    if rep["warnings"]:
        out += ["", "warnings"] + [f"  - {w}" for w in rep["warnings"]]
    return "\n".join(out)


def replay_csv(an: Analysis, rp: Replay) -> str:
    state, command = an.flight.get("state"), an.flight.get("command")
    buf = io.StringIO()
    buf.write("t,state,force_cmd_n,logged_state,logged_force_cmd_n\n")
    ls = (state.values[np.maximum(np.searchsorted(state.t, rp.t, side="right") - 1, 0)]
          if state is not None and len(state) else None)
    lc = (command.values[np.maximum(np.searchsorted(command.t, rp.t, side="right") - 1, 0)]
          if command is not None and len(command) else None)
    for k in range(rp.t.size):
        logged_state = STATE_NAMES[int(ls[k])] if ls is not None else ""
        logged_command = repr(float(lc[k])) if lc is not None else ""
        buf.write(f"{rp.t[k]:.9f},{STATE_NAMES[int(rp.state[k])]},{float(rp.command[k])!r},"
                  f"{logged_state},{logged_command}\n")
    return buf.getvalue()


def write_replay_dir(rep: ReplayReport, an: Analysis, rp: Replay, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "replay.json", to_json(rep))
    atomic_write_text(out / "replay.csv", replay_csv(an, rp))
