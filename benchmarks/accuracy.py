"""Accuracy of inspectfly's estimates against the simulator's ground truth.

Sweeps the simulator over every library material (K_e log-uniform and e_s uniform
inside each range), both controller modes, and the vehicle and sensor ranges of
physics.md §5, analyses each flight, and prints, against truth: impact recall and
precision; apparent CoR, surface CoR, K_t and K_e errors; how often the truth lies
inside the reported 95% interval; material accuracy with the confusion matrix. The
same figures are printed for the paper's own method implemented literally
(velocity-ratio CoR from the velocity samples at force onset and separation,
`K_t = ½·m·v_f²`, material by the nearest CoR range) as the baseline to beat.

    python benchmarks/accuracy.py --flights 300 --jobs 2 [--json out.json]
    python benchmarks/accuracy.py --validation ../shared/validation [--flights 300]

`--validation DIR` first scores the independent validation flights in DIR through
the CLI with DIR's own `score.py` (exactly as `python DIR/score.py --cmd inspectfly`
does: the same arguments, rules and gates), then runs the sweep (`--flights 0` skips
it), so both tables come from one command.

Targets (issue 3) apply to pulses with at least 8 force samples.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from inspectfly_logs.parallel import single_threaded_blas  # noqa: E402

single_threaded_blas()  # before numpy: one thread a worker, the workers are the parallelism

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from inspectfly_logs.analysis.analyze import analyze_flight  # noqa: E402
from inspectfly_logs.config.materials import load_library  # noqa: E402
from inspectfly_logs.core.contact import series_stiffness  # noqa: E402
from inspectfly_logs.sim import scenario_from_dict, simulate  # noqa: E402

MATCH_S = 0.005


def draw_scenario(i: int, seed: int, drawn_window: bool = False) -> dict:
    rng = np.random.default_rng([seed, i])
    library = load_library()
    names = list(library)
    material = names[i % len(names)]
    mode = ("exploratory", "contact")[(i // len(names)) % 2]
    mat = library[material]
    k_e = float(np.exp(rng.uniform(*np.log(mat.stiffness_range))))
    e_s = float(rng.uniform(*mat.cor_range))
    f_on = float(rng.uniform(0.6, 1.2))
    spec = {
        "surface": {"material": material, "surface_stiffness_n_per_m": k_e, "cor_surface": e_s},
        "flight": {"mode": mode, "seed": int(rng.integers(1 << 31))},
        "vehicle": {"mass_kg": float(rng.uniform(1.8, 3.5)),
                    "tool_stiffness_n_per_m": float(np.exp(rng.uniform(np.log(2e4), np.log(2e5)))),
                    "actuator_lag_s": float(rng.uniform(0.005, 0.020))},
        "controller": {"approach_velocity_mps": float(rng.uniform(0.1, 0.4)),
                       "force_on_n": f_on, "force_off_n": float(rng.uniform(0.3, min(0.6, 0.8 * f_on))),
                       "desired_force_n": float(rng.uniform(1.0, 4.0)),
                       "hover_time_s": float(rng.uniform(0.5, 2.0)), "hover_between_s": float(rng.uniform(0.5, 2.0)),
                       "approaches": int(rng.integers(1, 3)), "contact_time_s": 1.5 if mode == "contact" else 0.0},
        "sensors": {"force_rate_hz": float(np.exp(rng.uniform(np.log(250), np.log(2000)))),
                    "force_noise_n": float(rng.uniform(0.01, 0.1)), "force_bias_n": float(rng.uniform(-0.5, 0.5)),
                    "force_drift_n_per_s": float(rng.uniform(-0.02, 0.02)),
                    "force_lowpass_hz": float(rng.uniform(100, 500)) if rng.random() < 0.3 else 0.0,
                    "velocity_rate_hz": float(rng.uniform(50, 200)), "velocity_noise_mps": float(rng.uniform(0.002, 0.01)),
                    "velocity_lag_s": float(rng.uniform(0.0, 0.02)), "position_rate_hz": float(rng.uniform(50, 100)),
                    "position_noise_m": float(rng.uniform(0.001, 0.003)),
                    "force_sign": -1.0 if rng.random() < 0.2 else 1.0,
                    "force_quantum_n": float(rng.uniform(0.005, 0.05)) if rng.random() < 0.4 else 0.0,
                    "force_drop_fraction": float(rng.uniform(0.001, 0.01)) if rng.random() < 0.3 else 0.0,
                    "force_bias_walk_n": float(rng.uniform(0.0, 0.02)) if rng.random() < 0.5 else 0.0},
        "disturbance": {"sigma_n": float(rng.uniform(0.0, 0.15)), "tau_s": float(rng.uniform(0.3, 1.5))},
    }
    spec["controller"].update(draw_gains(i, seed))
    spec["sensors"].update(draw_imu(i, seed))
    if drawn_window:
        spec["controller"]["impact_window_s"] = draw_impact_window(spec, i, seed)
    return spec


GAIN_FACTORS = (0.5, 2.0)  # a rig's tuning about the reference controller's
SEED = 2026  # the sweep's, unless --seed


def draw_gains(i: int, seed: int) -> dict:
    """The controller's gains as a rig's tuning sets them: each of the approach law's
    K_pv and the contact law's K_pf, K_if log-uniform within a factor of two of the
    reference's. With the reference's own gains in every flight, a pulse fitted from
    the defaults carried their uncertainty (±100%) where the truth had none: the
    sweep's intervals there could not miss (foam at ±120% in K_t, error 2%). Its own
    random stream: the flights' other draws stay as they were."""
    from inspectfly_logs.config.params import ControllerParams

    rng = np.random.default_rng([seed, i, 13])
    ref = ControllerParams()
    return {name: float(getattr(ref, name) * np.exp(rng.uniform(*np.log(GAIN_FACTORS))))
            for name in ("kp_velocity", "kp_force", "ki_force")}


def draw_imu(i: int, seed: int) -> dict:
    """An IMU in a third of the flights (100–400 Hz, 0.02–0.1 m/s² of noise), as some
    rigs log one beside the force. Its own random stream, and the simulator's IMU its
    own: the flights' other draws stay as they were."""
    rng = np.random.default_rng([seed, i, 19])
    if rng.random() >= 1 / 3:
        return {}
    return {"imu_rate_hz": float(rng.uniform(100, 400)), "imu_noise_mps2": float(rng.uniform(0.02, 0.1))}


def vehicle_file(vehicle, i: int, seed: int):
    """The vehicle file a rig's user writes: the controller's settings as its config
    holds them (F_d and the gains are set, not measured), but the actuator lag as a
    specification gives it, off the flight's by the spread the analysis trusts a file's
    lag to (ln τ_a σ 0.15). Given the flight's own lag, a file's share of an interval
    could not miss (the sweep's rows with one held the CoR 0.975 of the time). Its own
    random stream."""
    import dataclasses

    from inspectfly_logs.analysis.pulse_fit import ACTUATOR_LAG_SIGMA_LN_FILE

    rng = np.random.default_rng([seed, i, 17])
    lag = vehicle.vehicle.actuator_lag_s * math.exp(rng.normal(0.0, ACTUATOR_LAG_SIGMA_LN_FILE))
    return dataclasses.replace(vehicle, vehicle=dataclasses.replace(vehicle.vehicle, actuator_lag_s=lag))


def draw_impact_window(spec: dict, i: int, seed: int) -> float:
    """`--drawn-impact-window`: the controller's impact window T_imp as a designer might
    set it, to cover the impact expected of the surface (physics.md §4: the
    feed-forward is spread over it), from 0.7 to 3 times the free collision's duration
    π·√(m/K_t), never under 20 ms. By default the sweep keeps the controller's 30 ms,
    which every foam and most cardboard pulses outlast; the validation flights'
    controllers set it to about 1–3 times their pulses. Its own random stream: the
    flights' other draws stay as they were."""
    rng = np.random.default_rng([seed, i, 11])
    k_t = series_stiffness(spec["vehicle"]["tool_stiffness_n_per_m"], spec["surface"]["surface_stiffness_n_per_m"])
    t_free = np.pi * np.sqrt(spec["vehicle"]["mass_kg"] / k_t)
    return float(max(0.02, np.exp(rng.uniform(np.log(0.7), np.log(3.0))) * t_free))


def paper_baseline(flight, t_onset: float, t_sep: float | None, mass: float) -> tuple[float | None, float | None]:
    """The paper literally: CoR = −v_f/v_i from the velocity signal alone (v_i the mean
    over the 50 ms before the force onset, v_f the strongest rebound within 100 ms of
    the separation; no lag or thrust correction), and `K_t = ½·m·v_f²`."""
    vel = flight.get("velocity")
    if vel is None or t_sep is None:
        return None, None
    t, v = vel.t, vel.values
    before = v[(t >= t_onset - 0.05) & (t < t_onset)]
    after = v[(t >= t_sep) & (t < t_sep + 0.1)]
    if before.size == 0 or after.size == 0 or before.mean() <= 0:
        return None, None
    v_i, v_f = float(before.mean()), float(after.min())
    return -v_f / v_i, 0.5 * mass * v_f**2


def nearest_material(cor: float | None, library) -> str | None:
    if cor is None:
        return None
    def gap(m):
        lo, hi = m.cor_range
        return 0.0 if lo <= cor <= hi else min(abs(cor - lo), abs(cor - hi))
    return min(library.values(), key=gap).name


def run_one(args: tuple[int, int, bool]) -> dict:
    try:
        return _run_one(args)
    except Exception as exc:  # a crash is a finding: count it, keep the sweep going
        import traceback

        return {"flight": args[0], "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()}


def draw_kind(i: int, seed: int) -> dict:
    """How the flight reaches the analysis, as real logs do (issue 10): most without the
    controller's command; a third through a log file (an MCAP or a bag) whose receive
    times trail the stamps per topic, with jitter, and with the force, velocity and
    command as other message types (a Float64 force has no stamp: only its receive
    time); half with the actuator lag unknown (the defaults' 10 ms, not the flight's).
    Its own random stream: the flights themselves stay as drawn."""
    rng = np.random.default_rng([seed, i, 7])
    kind = {"command": bool(rng.random() < 0.4), "receive_lag": bool(rng.random() < 1 / 3),
            "lag_known": bool(rng.random() < 0.5),
            "lags": {role: (float(rng.uniform(0.002, 0.008)), float(rng.uniform(0.0001, 0.0008)))
                     for role in ("force", "velocity", "position", "state", "command")}}
    # Through the file, the messages real rigs log: a force without a stamp or torque, an
    # Odometry velocity, the command as a wrench beside the sensor's.
    kind["types"] = {"force": str(rng.choice(["WrenchStamped", "WrenchStamped", "Vector3Stamped", "Float64"])),
                     "velocity": "Odometry" if rng.random() < 0.3 else "TwistStamped",
                     "command": "WrenchStamped" if rng.random() < 0.5 else "Float64"}
    # ... and in a third of them the estimator's velocity a second time, in the world
    # frame, on a topic of its own (as mavros logs velocity_local beside velocity_body)
    kind["velocity_world"] = bool(np.random.default_rng([seed, i, 23]).random() < 1 / 3)
    # ... written as an MCAP, a ROS 1 bag or a ROS 2 bag (SQLite3), each through its own
    # reader and fast path (before 2026-12-25 all MCAP, which hid a bag reader's frame bug)
    kind["container"] = str(np.random.default_rng([seed, i, 29]).choice(list(CONTAINERS), p=[0.5, 0.25, 0.25]))
    return kind


#: the containers a flight with receive times is written in, and its file name there
CONTAINERS = {"mcap": "flight.mcap", "ros1": "flight.bag", "sqlite3": "flight"}


def delivered(res, kind: dict, i: int, seed: int = SEED):
    """The flight as the analysis gets it, and the vehicle it is told of."""
    import dataclasses
    import tempfile

    from inspectfly_logs.replay.replay import state_on_force_clock

    flight = res.flight
    if not kind["command"]:
        flight = dataclasses.replace(flight, signals={k: v for k, v in flight.signals.items() if k != "command"})
    if kind["receive_lag"]:
        from inspectfly_logs.io import choose_signals, open_log, read_flight
        from inspectfly_logs.io.bagwrite import write_bag
        from inspectfly_logs.io.mcaplog import write_mcap

        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / CONTAINERS[kind["container"]]
            if kind["container"] == "mcap":
                write_mcap(flight, path, receive_lag_s=kind["lags"], seed=i, types=kind["types"])
            else:
                write_bag(flight, path, receive_lag_s=kind["lags"], seed=i, types=kind["types"])
            reader = open_log(path)
            read = read_flight(reader, choose_signals(reader, {}))
        # Back onto the simulator's clock (the truth's), by the force's own shift: the log's
        # origin and the force's receive lag move every time alike; what is left is real
        # (the topics without stamps keep their own lags)
        n = min(len(read.signals["force"]), len(flight.signals["force"]))
        shift = int(np.median(read.signals["force"].t_ns[:n] - flight.signals["force"].t_ns[:n]))
        flight = dataclasses.replace(read, signals={k: dataclasses.replace(v, t_ns=v.t_ns - shift)
                                                    for k, v in read.signals.items()})
    vehicle = res.scenario.vehicle
    if not kind["lag_known"]:
        # No vehicle file: as a user runs it (score.py too), the mass and the tool spring
        # given, all else the defaults' (τ_a 10 ms, T_imp, F_on, F_off, F_d, the gains).
        # Before 5e7ff22 the flight's own controller stood in, its true T_imp and F_on.
        from inspectfly_logs.config.params import Vehicle
        from inspectfly_logs.config.vehicle import with_flags

        vehicle = with_flags(Vehicle(), vehicle.vehicle.mass_kg, vehicle.vehicle.tool_stiffness_n_per_m)
        return (state_on_force_clock(flight, vehicle)[0] if kind["receive_lag"] else flight), vehicle
    vehicle = vehicle_file(vehicle, i, seed)
    if kind["receive_lag"]:  # a state without stamps onto the force's clock, as the pipeline does
        flight = state_on_force_clock(flight, vehicle)[0]
    if not kind["command"]:  # the vehicle file's controller stands in for the command, as in the pipeline
        from inspectfly_logs.replay.replay import replayed_command

        replayed, _ = replayed_command(flight, vehicle)
        if replayed is not None:
            flight = dataclasses.replace(flight, signals={**flight.signals, "replayed_command": replayed})
    return flight, vehicle


def _run_one(args: tuple[int, int, bool]) -> dict:
    i, seed, drawn_window = args
    spec = draw_scenario(i, seed, drawn_window)
    kind = draw_kind(i, seed)
    t0 = time.perf_counter()
    if kind["receive_lag"] and kind["velocity_world"]:
        spec["sensors"]["velocity_world"] = True
    res = simulate(scenario_from_dict(spec))
    t_sim = time.perf_counter() - t0
    library = load_library()
    truth = res.truth
    t0 = time.perf_counter()
    flight, vehicle = delivered(res, kind, i, seed)
    an = analyze_flight(flight, vehicle, library, vehicle_from_file=kind["lag_known"])
    t_an = time.perf_counter() - t0
    rate = spec["sensors"]["force_rate_hz"]
    k_u = truth["surface"]["tool_stiffness_n_per_m"]
    rows = []
    detected = list(an.pulses)
    first_onsets = {imp["t_onset"] for imp in truth["impacts"]}
    # score.py's "estimable": an impact of one clean pulse that separated, with >= 8
    # force samples and v- > 2 cm/s; a flight with one is the target's "identifiable"
    clean = {imp["t_onset"] for imp in truth["impacts"] if not imp["bounces"]}
    used = set()
    for tp in truth["pulses"]:
        best = None
        for j, p in enumerate(detected):
            if j not in used and abs(p.t_onset - tp["t_onset"]) <= MATCH_S:
                best = j
                break
        dur = tp["duration_s"] or 0.0
        row = {"flight": i, "material": truth["surface"]["material"], "mode": spec["flight"]["mode"],
               "samples": dur * rate, "held": tp["held"], "matched": best is not None,
               "cor_true": tp["cor"], "es_true": truth["surface"]["cor_surface"],
               "kt_true": truth["surface"]["contact_stiffness_n_per_m"],
               "ke_true": truth["surface"]["surface_stiffness_n_per_m"], "kt_ku": truth["surface"]["contact_stiffness_n_per_m"] / k_u,
               "lowpass": spec["sensors"]["force_lowpass_hz"] > 0, "imu": spec["sensors"].get("imu_rate_hz", 0) > 0,
               "command": kind["command"], "receive_lag": kind["receive_lag"], "lag_known": kind["lag_known"],
               "velocity_hz": spec["sensors"]["velocity_rate_hz"],
               "degraded": spec["sensors"]["force_quantum_n"] > 0 or spec["sensors"]["force_drop_fraction"] > 0,
               "reversed": spec["sensors"]["force_sign"] < 0,
               "float64_force": kind["receive_lag"] and kind["types"]["force"] == "Float64",
               "velocity_world": kind["receive_lag"] and kind["velocity_world"],
               "bag": kind["receive_lag"] and kind["container"] != "mcap",
               "outlasts_window": dur > res.scenario.vehicle.controller.impact_window_s,
               "first_of_impact": tp["t_onset"] in first_onsets,
               "estimable": (tp["t_onset"] in clean and not tp["held"] and tp["t_separation"] is not None
                             and dur * rate >= 8 and tp["approach_velocity_mps"] > 0.02)}
        if best is not None:
            used.add(best)
            p = detected[best]
            cor_b, kt_b = paper_baseline(res.flight, p.pulse.t_onset, None if p.pulse.held else p.pulse.t_separation,
                                         an.model.mass)
            row.update(cor=p.cor.value, cor_ci=p.cor.ci, es=p.cor_surface.value, es_ci=p.cor_surface.ci,
                       kt=p.k_contact.value, kt_ci=p.k_contact.ci, ke=p.k_surface.value, ke_ci=p.k_surface.ci,
                       ke_lower=p.k_surface_lower, cor_paper=cor_b, kt_paper=kt_b)
        rows.append(row)
    # Impacts (the contract's grouping) for recall and precision.
    t_imp = [imp["t_onset"] for imp in truth["impacts"]]
    d_imp = [imp[0].t_onset for imp in an.impacts]
    matched_t = sum(any(abs(a - b) <= MATCH_S for b in d_imp) for a in t_imp)
    matched_d = sum(any(abs(a - b) <= MATCH_S for b in t_imp) for a in d_imp)
    # score.py's rule: an impact found at a true bounce is neutral (neither right nor false)
    t_bounce = [b["t_onset"] for imp in truth["impacts"] for b in imp["bounces"]]
    neutral = sum(not any(abs(a - b) <= MATCH_S for b in t_imp) and any(abs(a - b) <= MATCH_S for b in t_bounce)
                  for a in d_imp)
    cor_paper_flight = [r.get("cor_paper") for r in rows if r.get("cor_paper") is not None and not r["held"]]
    # Contacts, each against the truth's that overlaps it; the truth's RMS is of the
    # noise-free force, so beside it the sensor's white noise and quantisation are added.
    sensors = spec["sensors"]
    noise = math.hypot(sensors["force_noise_n"], sensors["force_quantum_n"] / math.sqrt(12.0))
    contacts = []
    for tc in truth["contacts"]:
        ours = next((cm for cm in an.contacts if cm.span.t_start <= tc["t_end"] and cm.span.t_end >= tc["t_start"]),
                    None)
        rms_true = tc["force_error_rms_n"]
        contacts.append({"t_start": tc["t_start"], "t_end": tc["t_end"], "mean_true": tc["mean_force_n"],
                         "rms_true": rms_true, "rms_noisy": None if rms_true is None else math.hypot(rms_true, noise),
                         "found": ours is not None, "mean": None if ours is None else ours.mean_force_n,
                         "rms": None if ours is None else ours.force_error_rms_n, "vehicle_file": kind["lag_known"]})
    return {"flight": i, "spec": spec, "kind": kind, "rows": rows, "contacts": contacts,
            "truth_impacts": len(t_imp), "detected_impacts": len(d_imp),
            "matched_truth": matched_t, "matched_detected": matched_d, "neutral_detected": neutral,
            "truth_pulses": len(truth["pulses"]), "detected_pulses": len(detected),
            "material_true": truth["surface"]["material"], "material": an.classification.material,
            "material_paper": nearest_material(float(np.median(cor_paper_flight)) if cor_paper_flight else None,
                                               library),
            "lag_true": spec["vehicle"]["actuator_lag_s"],
            "lag_measured": None if an.actuator_lag is None else [an.actuator_lag.lag_s, an.actuator_lag.sigma_ln],
            "lag_used": [an.model.actuator_lag, an.model.actuator_lag_sigma],
            "t_sim": t_sim, "t_analysis": t_an}


def _stats(errors: list[float]) -> str:
    if not errors:
        return "n/a"
    a = np.abs(np.asarray(errors))
    return f"{np.median(a):.4f} / {np.percentile(a, 95):.4f}"


#: the issue's band for "truth inside the 95% interval", by kind of flight
COVERAGE_BAND = (0.90, 0.97)


def coverage_mark(inside: int, n: int, band: tuple[float, float] = COVERAGE_BAND) -> str:
    """"↑" or "↓" where `inside` of `n` is out of the band by more than chance (a
    one-sided binomial test at 2.5%, against the band's nearer end), else "". A row of
    60 pulses whose intervals hold the truth 95% of the time reads outside 0.90–0.97
    in one sweep of five; only a mark says its intervals are too wide or too narrow."""
    from scipy.stats import binom

    if n == 0:
        return ""
    if inside / n > band[1] and binom.sf(inside - 1, n, band[1]) < 0.025:
        return " ↑"
    if inside / n < band[0] and binom.cdf(inside, n, band[0]) < 0.025:
        return " ↓"
    return ""


def _coverage(rows: list[dict], est: str, ci: str, true: str) -> str:
    inside = [r[ci][0] <= r[true] <= r[ci][1] for r in rows if r.get(ci) is not None and r.get(true) is not None]
    if not inside:
        return "n/a"
    return f"{np.mean(inside):.3f} (n={len(inside)}){coverage_mark(sum(inside), len(inside))}"


#: the sweep's kinds of flight, each a row of the by-kind table
KINDS = (("all", lambda r: True),
         ("command logged", lambda r: r.get("command", True)), ("no command", lambda r: not r.get("command", True)),
         ("receive lag + jitter (a log file)", lambda r: r.get("receive_lag", False)),
         ("... written as a ROS 1 or ROS 2 bag", lambda r: r.get("bag", False)),
         ("vehicle file (τ_a, controller)", lambda r: r.get("lag_known", True)),
         ("no vehicle file (defaults)", lambda r: not r.get("lag_known", True)),
         ("no command, vehicle file (replayed)", lambda r: not r.get("command", True) and r.get("lag_known", True)),
         ("no command, no vehicle file", lambda r: not r.get("command", True) and not r.get("lag_known", True)),
         ("IMU logged", lambda r: r.get("imu", False)),
         ("IMU, no command, no vehicle file", lambda r: r.get("imu", False) and not r.get("command", True)
          and not r.get("lag_known", True)),
         ("force low-pass", lambda r: r["lowpass"]), ("velocity < 100 Hz", lambda r: r.get("velocity_hz", 200) < 100),
         ("force quantised or samples dropped", lambda r: r.get("degraded", False)),
         ("sensor mounted reversed", lambda r: r.get("reversed", False)),
         ("force as Float64 (no stamp)", lambda r: r.get("float64_force", False)),
         ("a second velocity, world frame", lambda r: r.get("velocity_world", False)),
         ("pulse outlasts the impact window", lambda r: r.get("outlasts_window", False)),
         ("... and no command", lambda r: r.get("outlasts_window", False) and not r.get("command", True)),
         ("pulse ends in contact (held)", lambda r: r.get("held", False)),
         ("held, and no command", lambda r: r.get("held", False) and not r.get("command", True)))


def _median_text(a: list[float]) -> str:
    return f"{np.median(a):.4f}" if a else "n/a"


def _kind_row(label: str, m: list[dict]) -> str:
    cor = [r["cor"] - r["cor_true"] for r in m if r.get("cor") is not None and r["cor_true"] is not None]
    es = [abs(r["es"] - r["es_true"]) for r in m if r.get("es") is not None]
    kt = [abs(r["kt"] / r["kt_true"] - 1) for r in m if r.get("kt") is not None]
    return (f"| {label} | {len(m)} | {_stats(cor)} ({len(cor)}) | {_coverage(m, 'cor', 'cor_ci', 'cor_true')} "
            f"| {_median_text(es)} ({_coverage(m, 'es', 'es_ci', 'es_true')}) "
            f"| {100 * float(np.median(kt)) if kt else float('nan'):.2f}% ({_coverage(m, 'kt', 'kt_ci', 'kt_true')}) |")


def by_kind(rows: list[dict]) -> list[str]:
    """One row a kind of flight, pulses of ≥ 8 samples: where a weakness shows; then
    one a material, with and without a command."""
    head = ["| {} | pulses | CoR median / p95 (n) | CoR in 95% CI | e_s median (in CI) | K_t median (in CI) |",
            "| --- | --- | --- | --- | --- | --- |"]
    used = [r for r in rows if r["samples"] >= 8 and r["matched"]]
    legend = (f"A coverage marked ↑ (↓) is over {COVERAGE_BAND[1]:.2f} (under {COVERAGE_BAND[0]:.2f}) by more "
              "than its row's size explains (binomial, 2.5% one-sided); unmarked ones outside the band may be chance.")
    out = ["### By kind of flight (pulses of ≥ 8 force samples)", "", legend, "", head[0].format("kind"), head[1]]
    out += [_kind_row(label, [r for r in used if sel(r)]) for label, sel in KINDS]
    out += ["", "### By material and command (pulses of ≥ 8 force samples)", "", head[0].format("material, command"),
            head[1]]
    for material in ("concrete", "wood", "drywall", "cardboard", "foam"):
        for command in (True, False):
            label = f"{material}, {'logged' if command else 'none'}"
            out.append(_kind_row(label, [r for r in used if r["material"] == material
                                         and r.get("command", True) == command]))
    return out + [""]


def contact_table(contacts: list[dict]) -> list[str]:
    """score.py's contact figures, by where `F_d` came from: the mean force and the
    steady-part force-error RMS, relative to the truth's (median), over contacts whose
    truth became steady."""
    out = ["### Contacts (the steady part; the truth's RMS noise-free, and with the sensor's noise added)", "",
           "| F_d from | contacts | not found / never steady | mean force rel. error | RMS rel. error (true F) "
           "| RMS rel. error (F + noise) |", "| --- | --- | --- | --- | --- | --- |"]
    for label, sel in (("all", lambda c: True), ("the vehicle file", lambda c: c["vehicle_file"]),
                       ("the log (no vehicle file)", lambda c: not c["vehicle_file"])):
        sub = [c for c in contacts if sel(c) and c["rms_true"] is not None]
        scored = [c for c in sub if c["rms"] is not None]
        mean = [abs(c["mean"] / c["mean_true"] - 1) for c in scored]
        rms = [abs(c["rms"] / c["rms_true"] - 1) for c in scored]
        noisy = [abs(c["rms"] / c["rms_noisy"] - 1) for c in scored]
        out.append(f"| {label} | {len(sub)} | {sum(not c['found'] for c in sub)} / "
                   f"{sum(c['found'] and c['rms'] is None for c in sub)} | {_median_text(mean)} | "
                   f"{_median_text(rms)} | {_median_text(noisy)} |")
    return out


def summarise(results: list[dict]) -> str:
    errors = [r for r in results if "error" in r]
    results = [r for r in results if "error" not in r]
    rows = [r for res in results for r in res["rows"]]
    out = [f"flights that raised: {len(errors)}" + "".join(f"\n- flight {e['flight']}: {e['error']}" for e in errors), ""]
    out += by_kind(rows)
    for label, sel in (("≥ 8 force samples a pulse", lambda r: r["samples"] >= 8),
                       ("< 8 force samples a pulse", lambda r: r["samples"] < 8)):
        sub = [r for r in rows if sel(r)]
        m = [r for r in sub if r["matched"]]
        rec = len(m) / len(sub) if sub else float("nan")
        cor = [r["cor"] - r["cor_true"] for r in m if r.get("cor") is not None and r["cor_true"] is not None]
        cor_p = [r["cor_paper"] - r["cor_true"] for r in m if r.get("cor_paper") is not None and r["cor_true"] is not None]
        first = [r for r in m if r.get("first_of_impact")]
        cor_first = [r["cor"] - r["cor_true"] for r in first if r.get("cor") is not None and r["cor_true"] is not None]
        cor_first_p = [r["cor_paper"] - r["cor_true"] for r in first
                       if r.get("cor_paper") is not None and r["cor_true"] is not None]
        cor_bounce = [r["cor"] - r["cor_true"] for r in m if not r.get("first_of_impact")
                      and r.get("cor") is not None and r["cor_true"] is not None]
        es = [r["es"] - r["es_true"] for r in m if r.get("es") is not None]
        es_p = [r["cor_paper"] - r["es_true"] for r in m if r.get("cor_paper") is not None]
        kt = [r["kt"] / r["kt_true"] - 1 for r in m if r.get("kt") is not None]
        kt_p = [r["kt_paper"] / r["kt_true"] - 1 for r in m if r.get("kt_paper") is not None]
        ke_rows = [r for r in m if r["kt_ku"] < 0.7 and r.get("ke") is not None]
        ke = [r["ke"] / r["ke_true"] - 1 for r in ke_rows]
        ke_missing = sum(1 for r in m if r["kt_ku"] < 0.7 and r.get("ke") is None)
        out += [f"### Pulses with {label}: {len(sub)} true pulses", "",
                "| figure | inspectfly | paper's method |", "| --- | --- | --- |",
                f"| pulse recall | {rec:.4f} | (same detector) |",
                f"| apparent CoR abs. error, median / p95 | {_stats(cor)} (n={len(cor)}) | {_stats(cor_p)} (n={len(cor_p)}) |",
                f"| apparent CoR: truth inside 95% interval | {_coverage(m, 'cor', 'cor_ci', 'cor_true')} | no interval |",
                f"| impacts (first pulse: the report's `cor`): CoR abs. error, median / p95 | {_stats(cor_first)} (n={len(cor_first)}) | {_stats(cor_first_p)} (n={len(cor_first_p)}) |",
                f"| impacts: truth inside 95% interval | {_coverage(first, 'cor', 'cor_ci', 'cor_true')} | no interval |",
                f"| bounces within an impact: CoR abs. error, median / p95 | {_stats(cor_bounce)} (n={len(cor_bounce)}) | |",
                f"| surface CoR e_s abs. error, median / p95 | {_stats(es)} (n={len(es)}) | {_stats(es_p)} (its CoR taken as e_s) |",
                f"| e_s: truth inside 95% interval | {_coverage(m, 'es', 'es_ci', 'es_true')} | no interval |",
                f"| K_t rel. error, median / p95 | {_stats(kt)} (n={len(kt)}) | {_stats(kt_p)} (½·m·v_f², J) |",
                f"| K_t: truth inside 95% interval | {_coverage(m, 'kt', 'kt_ci', 'kt_true')} | no interval |",
                f"| K_e rel. error where K_t/K_u < 0.7, median / p95 | {_stats(ke)} (n={len(ke)}, {ke_missing} as bound only) | none |",
                f"| K_e: truth inside 95% interval | {_coverage(ke_rows, 'ke', 'ke_ci', 'ke_true')} | no interval |", ""]
    ti = sum(r["truth_impacts"] for r in results)
    di = sum(r["detected_impacts"] for r in results)
    mt = sum(r["matched_truth"] for r in results)
    md = sum(r["matched_detected"] for r in results)
    nd = sum(r.get("neutral_detected", 0) for r in results)
    labels = list(load_library()) + ["unknown", None]
    conf = Counter((r["material_true"], r["material"]) for r in results)
    conf_p = Counter((r["material_true"], r["material_paper"]) for r in results)
    acc = np.mean([r["material"] == r["material_true"] for r in results])
    acc_p = np.mean([r["material_paper"] == r["material_true"] for r in results])
    ident = [r for r in results if any(row.get("estimable", True) for row in r["rows"])]
    acc_i = np.mean([r["material"] == r["material_true"] for r in ident]) if ident else float("nan")
    out += ["### Flights", "",
            f"- flights: {len(results)}; impacts: {ti} true, {di} found; impact recall {mt / max(ti, 1):.4f}, "
            f"precision {md / max(di - nd, 1):.4f} ({nd} found at a true bounce: neutral, as score.py counts)",
            f"- material accuracy: inspectfly {acc:.4f}; paper's method (nearest CoR range) {acc_p:.4f}",
            f"- material accuracy where identifiable (a flight with an estimable impact, as score.py counts: "
            f"{len(ident)} flights): inspectfly {acc_i:.4f}", "",
            "Confusion matrix, inspectfly (rows: true, columns: reported)", "",
            "| true \\ reported | " + " | ".join(str(x) for x in labels) + " |",
            "|" + " --- |" * (len(labels) + 1)]
    for t in labels[:-2]:
        out.append(f"| {t} | " + " | ".join(str(conf.get((t, x), 0)) for x in labels) + " |")
    out += ["", "Confusion matrix, paper's method", "",
            "| true \\ reported | " + " | ".join(str(x) for x in labels) + " |",
            "|" + " --- |" * (len(labels) + 1)]
    for t in labels[:-2]:
        out.append(f"| {t} | " + " | ".join(str(conf_p.get((t, x), 0)) for x in labels) + " |")
    out += ["", "### The actuator lag τ_a as the fits took it (the vehicle's or defaults', with the log's where it "
            "tells one: a command logged)", "",
            "| τ_a | flights | ln error median / p95 | truth inside 95% interval |", "| --- | --- | --- | --- |"]
    for label, sel in (("measured from the log (its own σ)", lambda r: r.get("lag_measured") is not None),
                       ("used, with the log's", lambda r: r.get("lag_measured") is not None),
                       ("used, no log's", lambda r: r.get("lag_measured") is None and "lag_used" in r)):
        sub = [r for r in results if sel(r)]
        key = "lag_measured" if label.startswith("measured") else "lag_used"
        err = [math.log(r[key][0] / r["lag_true"]) for r in sub]
        inside = [abs(e) <= 1.96 * r[key][1] for e, r in zip(err, sub)]
        out.append(f"| {label} | {len(sub)} | {_stats([abs(e) for e in err])} | "
                   f"{np.mean(inside) if inside else float('nan'):.3f} |")
    out += ["", *contact_table([c for r in results for c in r.get("contacts", [])])]
    ts = sum(r["t_sim"] for r in results)
    ta = sum(r["t_analysis"] for r in results)
    out += ["", f"time: simulation {ts:.0f} s, analysis {ta:.0f} s (CPU, summed over flights)"]
    return "\n".join(out)


def _one_process_a_flight() -> None:
    """The sweep spreads flights over the cores; a flight's pulses then stay in its
    worker (the analysis would fork workers of its own where a pulse is slow)."""
    os.environ["INSPECTFLY_JOBS"] = "1"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=300)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--drawn-impact-window", action="store_true",
                    help="draw the controller's T_imp from the surface's pulse (0.7–3×) instead of its 30 ms")
    ap.add_argument("--json", type=Path, default=None, help="write every pulse's figures here")
    ap.add_argument("--from-json", type=Path, default=None, help="summarise a saved run instead of flying one")
    ap.add_argument("--validation", type=Path, default=None,
                    help="score the validation flights in this folder first, with its score.py")
    ap.add_argument("--cmd", default="inspectfly", help="the command the validation flights are scored through")
    args = ap.parse_args()
    passed = True
    if args.validation is not None:
        passed = score_validation(args.validation, args.cmd, args.jobs)
        if args.flights == 0:
            sys.exit(0 if passed else 1)
        print()
    if args.from_json:
        print(summarise(json.loads(args.from_json.read_text())))
        return
    work = [(i, args.seed, args.drawn_impact_window) for i in range(args.flights)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs, initializer=_one_process_a_flight) as pool:
        results = list(pool.map(run_one, work, chunksize=1))
    print(f"## Accuracy over {args.flights} simulated flights (seed {args.seed}, {time.perf_counter() - t0:.0f} s)\n")
    print(summarise(results))
    if args.json:
        args.json.write_text(json.dumps(results, default=lambda o: o.tolist() if hasattr(o, "tolist") else None))
    sys.exit(0 if passed else 1)


def score_validation(folder: Path, cmd: str, jobs: int) -> bool:
    """The validation flights' table and gates, by the folder's own `score.py` (its
    rules, not a copy of them); True when every gate passes."""
    import importlib.util

    script = folder / "score.py"
    if not script.is_file():
        sys.exit(f"accuracy: no score.py in {folder}")
    spec = importlib.util.spec_from_file_location("validation_score", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    print(f"## Validation flights ({folder}), scored by its score.py through `{cmd}`\n", flush=True)
    code = module.main(["--cmd", cmd, "--data", str(folder), "--jobs", str(jobs)])
    return code == 0


if __name__ == "__main__":
    main()
