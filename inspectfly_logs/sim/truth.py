"""Ground truth of a simulated flight: every pulse, impact and contact, exactly.

A *pulse* is one physical contact, touch to separation (the force's return to
zero). Pulses no more than `bounce_gap_s` apart form one *impact* (its first pulse
and its bounces), as contract.md defines it. A *contact* is force above
`force_off_n` sustained for at least `CONTACT_MIN_S`, far longer than any impact
lasts (5–200 ms); drops below `force_off_n` shorter than `loss_time_s` count as
losses of contact. The apparent CoR of a pulse is `−v⁺/v⁻` at its exact touch and
separation; it is `None` for a held pulse (one lasting `CONTACT_MIN_S` or more),
whose separation is the retreat's, not a rebound.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.contact import free_collision
from ..core.dynamics import JF, JO, A, Event, Trajectory, V
from ..defaults import BOUNCE_GAP_S
from ..flight import STATE_NAMES

CONTACT_MIN_S = 0.5


def _pulses(events: list[Event], trajectory: Trajectory, commands: list[tuple[float, float, int]],
            t_end: float) -> list[dict]:
    states = np.array([c[2] for c in commands])
    ticks = np.array([c[0] for c in commands])
    pulses: list[dict] = []
    touch: Event | None = None
    for ev in events + [None]:  # type: ignore[operator]
        if ev is not None and ev.kind == "touch":
            touch = ev
            continue
        if touch is None:
            continue
        sep = ev
        t1 = sep.t if sep is not None else t_end
        span = max(t1 - touch.t, 1e-9)
        step = max(1e-5, span / 20000)
        grid = np.concatenate([np.arange(touch.t, t1, step), [t1]])
        force = trajectory.force_at(grid)
        peak = int(np.argmax(force))
        held = t1 - touch.t >= CONTACT_MIN_S
        v_in = float(touch.z[V])
        v_out = float(sep.z[V]) if sep is not None else None
        pulse = {
            "t_onset": touch.t,
            "t_separation": sep.t if sep is not None else None,
            "duration_s": (sep.t - touch.t) if sep is not None else None,
            "approach_velocity_mps": v_in,
            "rebound_velocity_mps": v_out,
            "cor": (-v_out / v_in) if (v_out is not None and not held and v_in > 0) else None,
            "peak_force_n": float(force[peak]),
            "t_peak": float(grid[peak]),
            "impulse_n_s": float(sep.z[JF] - touch.z[JF]) if sep is not None else None,
            "other_impulse_n_s": float(sep.z[JO] - touch.z[JO]) if sep is not None else None,
            "thrust_at_onset_n": float(touch.z[A]),
            "thrust_at_separation_n": float(sep.z[A]) if sep is not None else None,
            "held": held,
            "state_at_onset": STATE_NAMES[int(states[ticks <= touch.t][-1])] if np.any(ticks <= touch.t) else None,
        }
        pulses.append(pulse)
        touch = None
    return pulses


def _impacts(pulses: list[dict], gap: float) -> list[dict]:
    impacts: list[dict] = []
    for pulse in pulses:
        last = impacts[-1]["bounces"][-1] if impacts and impacts[-1]["bounces"] else (impacts[-1] if impacts else None)
        if (last is not None and last["t_separation"] is not None
                and pulse["t_onset"] - last["t_separation"] <= gap):
            impacts[-1]["bounces"].append(dict(pulse))
        else:
            impacts.append({**pulse, "bounces": []})
    return impacts


def _contacts(trajectory: Trajectory, pulses: list[dict], f_off: float, loss_time: float,
              min_duration: float, desired: float, t_end: float) -> list[dict]:
    if not pulses:
        return []
    # Runs of force above F_off on a fine grid, merged across short drops.
    step = 5e-4
    grid = np.arange(pulses[0]["t_onset"], t_end, step)
    force = trajectory.force_at(grid)
    above = force > f_off
    edges = np.diff(np.concatenate([[0], above.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    runs: list[list[int]] = []
    for s, e in zip(starts.tolist(), ends.tolist()):
        if runs and (s - runs[-1][1]) * step <= loss_time:
            runs[-1][1] = e
            runs[-1][2] += 1
        else:
            runs.append([s, e, 0])
    contacts = []
    onsets = np.array([p["t_onset"] for p in pulses])
    for s, e, losses in runs:
        t0, t1 = grid[s], grid[min(e, len(grid) - 1)]
        if t1 - t0 < min_duration:
            continue
        f = force[s:e]
        onset = float(onsets[onsets <= t0 + step][-1]) if np.any(onsets <= t0 + step) else float(t0)
        ok = np.abs(f - desired) <= 0.05 * desired
        need = int(round(0.2 / step))
        steady = first = None
        run = 0
        for i, flag in enumerate(ok):
            run = run + 1 if flag else 0
            if run >= need:
                first = i - need + 1
                steady = float(grid[s + first] - onset)
                break
        # The steady part only (physics.md §3): from the steady run's start to where the
        # force leaves the band for the last time (the retreat's unloading).
        part = f[first : int(np.nonzero(ok)[0][-1]) + 1] if first is not None else None
        contacts.append({
            "t_start": float(t0), "t_end": float(t1), "duration_s": float(t1 - t0),
            "mean_force_n": float(np.mean(part)) if part is not None else None,
            "force_error_rms_n": float(np.sqrt(np.mean((part - desired) ** 2))) if part is not None else None,
            "time_to_steady_s": steady, "losses_of_contact": int(losses),
        })
    return contacts


def _phases(commands: list[tuple[float, float, int]], t_end: float) -> list[dict]:
    phases: list[dict] = []
    for t, _, state in commands:
        name = STATE_NAMES[state]
        if phases and phases[-1]["state"] == name:
            continue
        if phases:
            phases[-1]["t_end"] = t
        phases.append({"state": name, "t_start": t, "t_end": t_end})
    return phases


def ground_truth(scenario, surface, *, lam: float, k_contact: float, zeta: float, c_contact: float,
                 trajectory: Trajectory, events: list[Event], commands: list[tuple[float, float, int]],
                 t_end: float, truncated: bool) -> dict:
    veh, ctl = scenario.vehicle.vehicle, scenario.vehicle.controller
    pulses = _pulses(events, trajectory, commands, t_end)
    v_ref = ctl.approach_velocity_mps
    free = free_collision(k_contact, zeta, lam, v_ref)
    contacts = _contacts(trajectory, pulses, ctl.force_off_n, ctl.loss_time_s,
                         CONTACT_MIN_S, ctl.desired_force_n, t_end)
    return {
        "schema_version": "1",
        "units": "SI; times in s from the flight's start (the log's origin)",
        "seed": scenario.flight.seed,
        "duration_s": t_end,
        "truncated": truncated,
        "surface": {
            "material": surface.material,
            "surface_stiffness_n_per_m": surface.stiffness_n_per_m,
            "cor_surface": surface.cor_surface,
            "tool_stiffness_n_per_m": veh.tool_stiffness_n_per_m,
            "contact_stiffness_n_per_m": k_contact,
            "damping_ratio": zeta,
            "contact_damping_n_s_per_m": c_contact,
            "position_m": scenario.surface.distance_m,
            "free_collision_duration_s": free.duration_s if math.isfinite(free.duration_s) else None,
        },
        "vehicle": {"mass_kg": veh.mass_kg, "operational_inertia_kg": lam},
        "bounce_gap_s": BOUNCE_GAP_S,
        "pulses": pulses,
        "impacts": _impacts(pulses, BOUNCE_GAP_S),
        "contacts": contacts,
        "phases": _phases(commands, t_end),
        "scenario": scenario.to_dict(),
    }
