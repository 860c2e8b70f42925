"""Offline replay of the hybrid controller, rotor allocation, and what-if flights.

The replay feeds the logged measurements to the controller of control.py — the same
one the simulator flies — on its own clock: `rate_hz` from the first logged tick (the
first command or state sample; a log may record them slower than the controller runs),
and at each tick the controller reads the newest sample of each sensor whose log time
is not after it. When to leave hover for an approach, and how many approaches to fly,
is the operator's plan, not a reaction to the signals: where the log has the state,
those transitions are taken from it, and every other one is the controller's own and
checked. The replay is compared with the log at the logged samples' own times (each
logged state or command against the newest replayed tick not after it); disagreement
is the finding, not an error.

A what-if flies the flight again in the simulator (sim/) against the surface
identified from the log, or one named, from the same start, with the same controller
and the overrides given, and compares the two flights through the same analysis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..analysis.actuator import clock_offset
from ..analysis.analyze import Analysis, analyze_flight
from ..analysis.estimate import NUMERIC_ERRORS
from ..analysis.segment import noise_sigma, orient
from ..config.materials import Material
from ..config.params import ControllerParams, Vehicle
from ..core.contact import surface_stiffness
from ..core.control import (
    APPROACH,
    HOVER,
    IMPACT,
    RETREAT,
    TARE_WINDOW_S,
    HybridController,
    allocation_matrix,
    operational_inertia,
    rotor_speeds,
)
from ..errors import UsageError
from ..flight import STATE_NAMES, ControllerState, Flight, Signal

GRAVITY = 9.81
NS = 1_000_000_000


@dataclass
class Replay:
    t: np.ndarray  # tick times, s
    state: np.ndarray  # replayed state codes
    command: np.ndarray  # replayed force command, N
    ticks_from: str
    agreement: dict[str, Any] | None
    saturation: dict[str, Any]
    warnings: list[str] = field(default_factory=list)


def _held(times: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Index of the newest sample not after each tick (−1: none yet)."""
    return np.searchsorted(times, ticks, side="right") - 1


#: how far past the force's span the controller is replayed: its measured input ends there
TICKS_PAST_FORCE_NS = 60 * NS


def _ticks(flight: Flight, rate_hz: float) -> tuple[np.ndarray, str]:
    """The controller's own clock (ns): `rate_hz` from the first logged tick (the first
    command or state sample), to the log's end; within a minute of the force's span (a
    signal whose clock jumps hours part-way would have it tick through them)."""
    dt_ns = int(round(NS / rate_hz))
    firsts = [(int(sig.t_ns[0]), name) for name in ("command", "state")
              if (sig := flight.get(name)) is not None and len(sig)]
    end_ns = max([int(sig.t_ns[-1]) for sig in flight.signals.values() if len(sig)] or [0])
    if firsts:
        t0, name = min(firsts)
        how = f"the controller's own {rate_hz:g} Hz clock from the first logged {name} sample"
    else:
        t0, how = 0, f"the controller's own {rate_hz:g} Hz clock from the log's origin"
    force = flight.get("force")
    if force is not None and len(force):
        lo, hi = int(force.t_ns[0]) - TICKS_PAST_FORCE_NS, int(force.t_ns[-1]) + TICKS_PAST_FORCE_NS
        if t0 < lo or end_ns > hi:
            t0, end_ns = max(t0, lo), min(end_ns, hi)
            how += ", within a minute of the force's span"
    return np.arange(t0, max(end_ns, t0) + 1, dt_ns, dtype=np.int64), how


def plan_from_state(state: Signal | None) -> list[float] | None:
    """When the operator's plan left hover for an approach: the last logged `hover`
    sample before each `approach` (the controller left at the first tick after it)."""
    if state is None or len(state) < 1:
        return None
    v = state.values
    idx = np.nonzero((v[:-1] == HOVER) & (v[1:] == APPROACH))[0]
    times = [float(state.t_ns[i]) / NS for i in idx]
    if v[0] == APPROACH:
        times.insert(0, -math.inf)  # the log starts in an approach: leave hover at once
    return times


STATE_CROSSING_S = 0.02  # how far from a logged `impact` its force crossing is sought


def logged_every_tick(state: Signal | None, rate_hz: float) -> bool:
    """The state logged at the controller's rate (within 10%): each sample is a tick's."""
    return state is not None and len(state) > 1 and abs(float(np.median(np.diff(state.t))) * rate_hz - 1.0) <= 0.1


def state_on_force_clock(flight: Flight, vehicle: Vehicle, force_sign: float | None = None
                         ) -> tuple[Flight, str | None]:
    """The flight with a state on a clock of its own (no stamps: its receive times, io's
    `own_clock`) moved onto the force's, by its offset: the controller enters `impact`
    at its first tick after a force sample above F_on, so each logged entry trails its
    crossing by the offset plus 0 to one tick (analysis/actuator.py's `clock_offset`).
    Else as it was. Replayed from the first state sample, the controller's ticks were
    that offset (2–8 ms of receive lag, less the force's) off its own, and its impact
    steps up to a tick off the force. Only a state logged every tick tells it (one at
    50 Hz shows an entry up to 20 ms late). The note says what was done."""
    state = flight.get("state")
    c = vehicle.controller
    if state is None or "state" not in flight.source.own_clock or not logged_every_tick(state, c.rate_hz):
        return flight, None  # (logged slower than the controller ticks: an entry shows up to a sample late)
    force = flight.signals["force"]
    sign = force_sign if force_sign is not None else orient(force.values)
    f, tf = sign * force.values.astype(np.float64), force.t
    early = tf < TARE_WINDOW_S
    f = f - (float(f[early].mean()) if early.any() else 0.0)
    up = np.nonzero((f[1:] > c.force_on_n) & (f[:-1] <= c.force_on_n))[0] + 1  # the first samples above F_on
    v = state.values
    entries = state.t[1:][(v[1:] == IMPACT) & (v[:-1] != IMPACT)]
    delays = []
    for t in entries:
        near = up[np.abs(tf[up] - t) <= STATE_CROSSING_S]
        if near.size:
            delays.append(float(t - tf[near[np.argmin(np.abs(tf[near] - t))]]))
    sample = float(np.median(np.diff(tf))) if tf.size > 1 else 0.0
    offset = clock_offset(delays, 1.0 / c.rate_hz, sample)
    if offset is None or offset.offset_s == 0.0:
        return flight, None
    moved = Signal(state.t_ns - round(offset.offset_s * NS), state.values, state.unit, state.selector)
    return replace(flight, signals={**flight.signals, "state": moved}), (
        f"{state.selector}: no stamps on the force's clock; its times were {offset.offset_s * 1e3:+.1f} ± "
        f"{offset.sigma_s * 1e3:.1f} ms off the force's (its 'impact' entries at {offset.impacts} impact(s), a "
        "controller tick after the force passed F_on), and were moved onto it")


def cleared_from_state(state: Signal | None) -> list[float] | None:
    """When the vehicle was back clear of the surface: the last logged `retreat` sample
    before each `hover`. Without a position the replay cannot tell it (physics.md §4:
    `d_clear` back from the touch), and stayed in `retreat` to the log's end."""
    if state is None or len(state) < 2:
        return None
    v = state.values
    return [float(state.t_ns[i]) / NS for i in np.nonzero((v[:-1] == RETREAT) & (v[1:] == HOVER))[0]]


def replay(flight: Flight, vehicle: Vehicle, force_sign: float | None = None, follow_state: bool = False) -> Replay:
    """The controller flown tick by tick on the logged force, velocity and position.
    `follow_state`: where the logged state (logged every tick) differs from the
    replay's at a tick, the log's is taken: the laws as the controller ran them, for a
    thrust; a decision at a threshold (the force at F_off as the impact window ends)
    may fall the other way on a sample's noise or the tick's place."""
    c = vehicle.controller
    v = vehicle.vehicle
    force, vel, pos = flight.signals["force"], flight.get("velocity"), flight.get("position")
    warnings: list[str] = []
    if vel is None:
        raise UsageError("replay needs a velocity signal (the controller's approach law runs on it)")
    if v.mass_kg is None:
        raise UsageError("replay needs the vehicle's mass")
    command, state = flight.get("command"), flight.get("state")
    ticks_ns, how = _ticks(flight, c.rate_hz)
    ticks = ticks_ns / NS
    for name, sig in (("command", command), ("state", state)):
        if sig is not None and len(sig) > 1:
            logged = 1.0 / float(np.median(np.diff(sig.t)))
            if logged > 1.02 * c.rate_hz:
                warnings.append(f"the logged {name} runs at {logged:.1f} Hz, faster than the vehicle file's "
                                f"controller ({c.rate_hz:g} Hz): check rate_hz")
    plan = plan_from_state(state)
    cleared = cleared_from_state(state) if pos is None else None
    lam = operational_inertia(float(v.mass_kg), v.inertia_kg_m2, v.arm_offset_m)
    ctrl = HybridController(c, lam, plan, cleared)
    sign = force_sign if force_sign is not None else orient(force.values)
    f_vals = sign * force.values
    for t_i, f_i in zip(force.t[force.t < 0.1], f_vals[force.t < 0.1]):
        ctrl.add_force_sample(float(t_i), float(f_i))
    i_f, i_v = _held(force.t_ns, ticks_ns), _held(vel.t_ns, ticks_ns)
    i_p = _held(pos.t_ns, ticks_ns) if pos is not None else np.full(ticks.size, -1)
    shown: list[int | None] = [None] * ticks.size
    if follow_state and state is not None and len(state):
        # each tick's own logged sample: the newest within half a tick after it
        i_s = _held(state.t_ns, ticks_ns + int(NS / c.rate_hz) // 2)
        shown = [int(state.values[i]) if i >= 0 else None for i in i_s.tolist()]
    states = np.empty(ticks.size, dtype=np.uint8)
    commands = np.empty(ticks.size)
    for k, t in enumerate(ticks.tolist()):
        fk = float(f_vals[i_f[k]]) if i_f[k] >= 0 else None
        vk = float(vel.values[i_v[k]]) if i_v[k] >= 0 else None
        pk = float(pos.values[i_p[k]]) if pos is not None and i_p[k] >= 0 else None
        states[k], commands[k] = ctrl.tick(t, fk, vk, pk, shown[k])
    agreement = _agreement(ticks_ns, states, commands, state, command)
    if agreement is not None and state is not None:
        agreement["transitions"] = _transitions(ticks_ns, states, state, plan, cleared)
    return Replay(ticks, states, commands, how, agreement, saturation(commands, ticks, vehicle), warnings)


REPLAYED_MIN_STATE_AGREEMENT = 0.98  # with a logged state, the replay that stands in for a command
REPLAYED_MAX_S = 600.0  # the replay runs tick by tick (about 4 µs a tick): a longer log keeps the fitted thrust
# The controller's keys its command depends on: all but the mission's plan (when to
# leave hover, how often), which a logged state gives the replay.
PLAN_KEYS = frozenset({"hover_time_s", "hover_between_s", "approaches"})
LAW_KEYS = tuple(f"controller.{f.name}" for f in fields(ControllerParams) if f.name not in PLAN_KEYS)


def replayed_command(flight: Flight, vehicle: Vehicle, force_sign: float | None = None
                     ) -> tuple[Signal | None, str | None]:
    """No command logged, but the vehicle file gives the controller: its command,
    replayed from the logged force and velocity (the controller's own inputs), for the
    pulse fits' thrust. Without it each impact's thrust is a fitted step, held through
    the impact window, which misses the contact and approach laws after it (cardboard
    and foam `K_t` 50–90% off in our sweep). Where the log has the state, the replay
    must agree with it; else it is not used. A file that leaves some of the law's keys
    to the defaults is replayed only where a logged state can check it: unchecked, the
    defaults' law would stand in for the vehicle's as if it were known.
    (The signal, or None; a note for the report.)"""
    if (flight.get("command") is not None or flight.get("velocity") is None or vehicle.mass_kg is None
            or "controller" not in vehicle.sections):
        return None, None
    unset = [key.partition(".")[2] for key in LAW_KEYS if not vehicle.gives(key)]
    if unset and flight.get("state") is None:
        shown = ", ".join(unset[:4]) + (f" and {len(unset) - 4} more" if len(unset) > 4 else "")
        return None, (f"no command logged; the vehicle file's controller was not replayed for the thrust: it leaves "
                      f"{shown} to the defaults, and no state is logged to check a replay against, so the thrust "
                      "was fitted")
    force = flight.signals["force"]
    span = float(force.t[-1] - force.t[0]) if len(force) > 1 else 0.0
    if span > REPLAYED_MAX_S:
        return None, (f"no command logged; the vehicle file's controller was not replayed for the thrust: the log "
                      f"is {span / 60:.0f} min long (the replay stands in for a command up to "
                      f"{REPLAYED_MAX_S / 60:.0f} min), so the thrust was fitted")
    try:
        rp = replay(flight, vehicle, force_sign)
    except (UsageError, *NUMERIC_ERRORS) as exc:
        return None, (f"no command logged; the vehicle file's controller could not be replayed ({exc}): "
                      "the thrust was fitted")
    agreement = (rp.agreement or {}).get("state_agreement")
    if flight.get("state") is not None and (agreement is None or agreement < REPLAYED_MIN_STATE_AGREEMENT):
        shown = "none" if agreement is None else f"{100 * agreement:.1f}%"
        return None, (f"no command logged; the vehicle file's controller, replayed, agrees with the logged state "
                      f"on {shown} of its samples (< {100 * REPLAYED_MIN_STATE_AGREEMENT:.0f}%): the thrust "
                      "was fitted instead")
    followed = ""
    if logged_every_tick(flight.get("state"), vehicle.controller.rate_hz):
        # the laws in the states the log shows (a threshold's decision on a sample's
        # noise is the controller's, not the replay's)
        rp = replay(flight, vehicle, force_sign, follow_state=True)
        followed = ", run in the states the log shows"
    signal = Signal((rp.t * NS).round().astype(np.int64), rp.command.astype(np.float64), "N",
                    "replayed from the vehicle file's controller")
    check = "" if agreement is None else f" (it agrees with the logged state on {100 * agreement:.1f}%)"
    return signal, ("no command logged: the thrust is the vehicle file's controller replayed on the logged force "
                    f"and velocity{check}{followed}")


def _transitions(ticks_ns: np.ndarray, states: np.ndarray, state: Signal,
                 plan: list[float] | None, cleared: list[float] | None = None) -> dict[str, Any]:
    """Which transitions were taken from the log (the plan's, and without a position
    the returns to hover) and which were checked (every reactive one). A logged change
    `a → b` is matched when the replay was in `a` at the logged sample before it and
    is in `b` at the sample that shows it (a state
    logged slower than the controller may skip a short one: the replay may pass
    through it on the way)."""
    v, t_ns = state.values, state.t_ns
    changed = np.nonzero(v[1:] != v[:-1])[0] + 1
    replayed = states[np.maximum(_held(ticks_ns, t_ns), 0)]
    started = _held(ticks_ns, t_ns) >= 0
    checked, unmatched = 0, []
    for i in changed:
        a, b = int(v[i - 1]), int(v[i])
        if (a, b) == (HOVER, APPROACH) or ((a, b) == (RETREAT, HOVER) and cleared is not None):
            continue
        checked += 1
        if not (started[i - 1] and replayed[i - 1] == a and replayed[i] == b):
            unmatched.append({"t": float(t_ns[i]) / NS, "transition": f"{STATE_NAMES[a]} → {STATE_NAMES[b]}"})
    taken = sorted([(t, "hover → approach") for t in (plan or []) if math.isfinite(t)]
                   + [(t, "retreat → hover") for t in (cleared or [])])
    return {"taken_from_log": [{"t": t, "transition": name} for t, name in taken],
            "checked": checked, "matched": checked - len(unmatched), "unmatched": unmatched[:20]}


def _agreement(ticks_ns, states, commands, state, command) -> dict[str, Any] | None:
    """The replay against the log at the logged samples' own times: each logged state
    and command sample against the replayed tick it was the newest after."""
    if state is None and command is None:
        return None
    out: dict[str, Any] = {}
    if state is not None and len(state):
        j = _held(ticks_ns, state.t_ns)
        ok = j >= 0
        replayed = states[np.maximum(j, 0)]
        same = (replayed == state.values) & ok
        out["state_agreement"] = float(same[ok].mean()) if ok.any() else None
        out["state_samples_compared"] = int(ok.sum())
        bad = np.nonzero(ok & ~same)[0]
        out["first_state_divergence"] = None if bad.size == 0 else {
            "t": float(state.t_ns[bad[0]]) / NS, "replayed": STATE_NAMES[int(replayed[bad[0]])],
            "logged": STATE_NAMES[int(state.values[bad[0]])]}
    if command is not None and len(command):
        j = _held(ticks_ns, command.t_ns)
        ok = j >= 0
        replayed_u = commands[np.maximum(j, 0)]
        logged_u = command.values
        diff = (replayed_u - logged_u)[ok]
        span = float(np.ptp(logged_u)) if len(command) > 1 else 0.0
        out["command_rms_difference_n"] = float(np.sqrt(np.mean(diff**2))) if diff.size else None
        out["command_max_difference_n"] = float(np.max(np.abs(diff))) if diff.size else None
        out["command_range_n"] = span
        out["command_rms_fraction_of_range"] = (out["command_rms_difference_n"] / span) if span > 0 else None
        out["command_samples_compared"] = int(ok.sum())
        tol = max(0.02 * span, 1e-9)
        off = np.nonzero(ok & (np.abs(replayed_u - logged_u) > tol))[0]
        out["first_command_divergence"] = None if off.size == 0 else {
            "t": float(command.t_ns[off[0]]) / NS, "state": STATE_NAMES[int(states[j[off[0]]])],
            "replayed_n": float(replayed_u[off[0]]), "logged_n": float(logged_u[off[0]])}
    return out


def saturation(commands: np.ndarray, ticks: np.ndarray, vehicle: Vehicle) -> dict[str, Any]:
    """The replayed wrench (normal force along body y, weight along z) through `M_α`."""
    a = vehicle.allocation
    m_alpha = allocation_matrix(a.cant_angle_deg, a.thrust_constant, a.torque_constant, a.arm_radius_m)
    wrench = np.zeros((commands.size, 6))
    wrench[:, 1] = commands
    wrench[:, 2] = float(vehicle.vehicle.mass_kg or 0.0) * GRAVITY
    omega2, speeds = rotor_speeds(wrench, m_alpha)
    infeasible = ~np.all(omega2 >= 0, axis=1)
    fraction = np.nanmax(speeds, axis=1) / a.max_rotor_speed_rad_s if speeds.size else np.empty(0)
    k = int(np.nanargmax(fraction)) if fraction.size and np.isfinite(fraction).any() else None
    worst = float(fraction[k]) if k is not None else None
    return {
        "max_rotor_speed_fraction": worst,
        "t_max": float(ticks[k]) if k is not None else None,
        "saturated": bool(worst is not None and worst > 1.0),
        "infeasible_ticks": int(infeasible.sum()),
        "note": "the normal force command along body y with the weight along z; the off-axis hold and torques "
                "are not logged and taken as zero",
    }


# -- what-if ----------------------------------------------------------------------
def _surface_from(analysis: Analysis) -> dict[str, Any]:
    s = analysis.surface
    if s.cor_surface.value is None or s.k_contact.value is None:
        raise UsageError("what-if needs a surface identified from the log (no impact could be fitted): "
                         "name one with --set surface.material=NAME")
    k_u = analysis.model.tool_stiffness
    k_e = s.k_surface.value
    if k_e is None:
        k_t = min(s.k_contact.value, 0.999 * k_u)
        k_e = surface_stiffness(k_u, k_t) if k_t < k_u else 1e9
    return {"material": "custom", "surface_stiffness_n_per_m": float(k_e),
            "cor_surface": float(min(max(s.cor_surface.value, 0.01), 0.99))}


def scenario_like(flight: Flight, analysis: Analysis, overrides: dict[str, dict[str, Any]]) -> dict:
    """A simulator scenario that flies the logged flight again (module doc)."""
    from ..config.params import SECTIONS

    veh = analysis.vehicle
    data: dict[str, dict[str, Any]] = {}
    for name in SECTIONS:
        params = getattr(veh, name)
        data[name] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(params).items() if v is not None}
    seg = analysis.segmentation
    force, vel, pos = flight.signals["force"], flight.get("velocity"), flight.get("position")
    sensors: dict[str, Any] = {"force_rate_hz": force.rate_hz, "force_noise_n": seg.noise_n,
                               "force_bias_n": float(np.median(seg.baseline)) * seg.sign,
                               "force_sign": seg.sign}
    if vel is not None:
        sensors["velocity_rate_hz"] = vel.rate_hz
        sensors["velocity_noise_mps"] = noise_sigma(vel.values)
        lags = [lag for p in analysis.pulses if (lag := p.checks.get("velocity_lag_s")) is not None]
        if lags:  # a velocity that leads the force's clock (its stamps against the force's
            # receive times) is flown without a lag: the simulator's sensors only lag
            sensors["velocity_lag_s"] = max(float(np.median(lags)), 0.0)
    surface = _surface_from(analysis) if "material" not in overrides.get("surface", {}) else {}
    if pos is not None and len(pos) and analysis.pulses:
        sensors["position_rate_hz"] = pos.rate_hz
        first = analysis.pulses[0].t_onset
        y0 = float(np.median(pos.values[pos.t < min(0.5, first)])) if np.any(pos.t < min(0.5, first)) else 0.0
        at_touch = float(np.interp(first, pos.t, pos.values))
        surface["distance_m"] = max(at_touch - y0, 0.01)
    state = flight.get("state")
    if state is not None and len(state) > 1:
        entries = state.t[1:][(state.values[1:] == ControllerState.APPROACH)
                              & (state.values[:-1] == ControllerState.HOVER)]
        if entries.size:
            data["controller"]["hover_time_s"] = float(entries[0])
            data["controller"]["approaches"] = int(entries.size)
    sc = {**data, "sensors": sensors, "surface": surface,
          "flight": {"seed": 0, "max_duration_s": flight.source.duration_s + 2.0},
          "disturbance": {"sigma_n": 0.0}}
    for section, content in overrides.items():
        sc.setdefault(section, {}).update(content)
    if "surface" in overrides and "material" in overrides["surface"]:
        sc["surface"].pop("surface_stiffness_n_per_m", None)
        sc["surface"].pop("cor_surface", None)
    return sc


def flight_metrics(an: Analysis) -> dict[str, Any]:
    first = an.impacts[0] if an.impacts else []
    contact = an.contacts[0] if an.contacts else None
    return {
        "impacts": len(an.impacts),
        "pulses_in_first_impact": len(first),
        "bounces": sum(1 for p in first if not p.pulse.held),  # pulses the vehicle left the surface after
        "peak_force_n": max((p.peak_force_n for p in first), default=None),
        "t_first_touch": first[0].t_onset if first else None,
        "contact": contact is not None,
        "time_to_steady_s": contact.time_to_steady_s if contact else None,
        "force_error_rms_n": contact.force_error_rms_n if contact else None,
        "losses_of_contact": contact.span.losses if contact else None,
    }


def _trace_comparison(log_an: Analysis, sim_an: Analysis) -> dict[str, Any] | None:
    if not log_an.impacts or not sim_an.impacts:
        return None
    a, b = log_an.segmentation, sim_an.segmentation
    t0a, t0b = log_an.impacts[0][0].t_onset, sim_an.impacts[0][0].t_onset
    sel = (a.t >= t0a - 0.05) & (a.t <= t0a + 0.5)
    fa = a.corrected[sel]
    fb = np.interp(a.t[sel] - t0a + t0b, b.t, b.corrected)
    peak_a, peak_b = float(fa.max()), float(fb.max())
    return {"force_rms_difference_n": float(np.sqrt(np.mean((fa - fb) ** 2))),
            "peak_force_log_n": peak_a, "peak_force_sim_n": peak_b,
            "peak_force_relative_difference": (peak_b - peak_a) / peak_a if peak_a > 0 else None,
            "first_touch_time_difference_s": t0b - t0a,
            "window_s": [t0a - 0.05, t0a + 0.5]}


@dataclass
class WhatIf:
    """The flight flown again: its report section (JSON-ready) and its own analysis."""

    report: dict[str, Any]
    simulated: Analysis


def what_if(flight: Flight, analysis: Analysis, overrides: dict[str, dict[str, Any]],
            library: dict[str, Material]) -> WhatIf:
    from ..sim import scenario_from_dict, simulate

    spec = scenario_like(flight, analysis, overrides)
    result = simulate(scenario_from_dict(spec))
    sim_an = analyze_flight(result.flight, result.scenario.vehicle, library)
    logged, simulated = flight_metrics(analysis), flight_metrics(sim_an)
    out: dict[str, Any] = {"overrides": overrides, "surface": {
        "material": result.surface.material, "surface_stiffness_n_per_m": result.surface.stiffness_n_per_m,
        "cor_surface": result.surface.cor_surface, "from": "named" if "surface" in overrides else "identified"},
        "logged": logged, "simulated": simulated}
    if not overrides:
        out["validation"] = _trace_comparison(analysis, sim_an)
    return WhatIf(out, sim_an)
