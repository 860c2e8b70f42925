"""Replay and what-if against simulated flights (issue 6's targets).

For each flight of the accuracy sweep's distribution (benchmarks/accuracy.py):
replay the controller with the gains it was flown with, on the logged command's
ticks, and measure the agreement (share of ticks in the same state, command RMS
difference as a share of its range); then fly the what-if without overrides
against the surface identified from the log, and compare with the log: the
bounce count, the peak force and the time to a steady force.

    python benchmarks/replay.py --flights 100 --jobs 2 [--validation ../shared/validation]

Each flight is also replayed as a real rig logs it: the state at 50 Hz, no command,
and a vehicle file whose hover time is a second off the flown one (the operator's
plan); the replay must still agree, taking the plan from the log. Then the
validation flights (../shared/validation, those with a NAME.replay.toml) are replayed
through the CLI exactly as its score_replay.py does.

Targets: same state on ≥ 99.5% of ticks and command RMS ≤ 2% of its range; what-if:
bounce count right on ≥ 95% of flights, peak force within 10%, time to steady force
within 20%.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from inspectfly_logs.parallel import single_threaded_blas  # noqa: E402

single_threaded_blas()  # before numpy: one thread a worker, the workers are the parallelism

import argparse
import json
import shutil
import subprocess
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from accuracy import draw_scenario

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.config.params import vehicle_from_dict
from inspectfly_logs.flight import Flight, Signal
from inspectfly_logs.replay.replay import replay, what_if
from inspectfly_logs.sim import scenario_from_dict, simulate


def as_a_rig_logs_it(flight: Flight) -> Flight:
    """The state at a tenth of the controller's rate (50 Hz), and no command."""
    signals = {k: v for k, v in flight.signals.items() if k != "command"}
    st = signals["state"]
    signals["state"] = Signal(st.t_ns[::10], st.values[::10], st.unit, st.selector)
    return Flight(flight.source, signals)


def validation_replays(data: Path) -> None:
    """`inspectfly replay` on the validation flights, as score_replay.py runs it."""
    sys.path.insert(0, str(data))
    from score import build_args  # the scorer's own command lines

    cli = [shutil.which("inspectfly") or sys.executable, *([] if shutil.which("inspectfly") else
                                                           ["-m", "inspectfly_logs.cli"])]
    print(f"\n## Validation flights ({data}), through the CLI\n")
    print("| flight | mode | state logged | command logged | state agreement | reactive transitions matched | "
          "command RMS / range |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    bad = 0
    for tp in sorted(data.glob("*.truth.json")):
        t = json.loads(tp.read_text())
        vt = data / tp.name.replace(".truth.json", ".replay.toml")
        if t["plan"]["n_approaches"] != 1 or not vt.exists():
            continue
        args = build_args(t, data / t["log"]["path"])
        args[0] = "replay"
        p = subprocess.run([*cli, *args, "--vehicle", str(vt)], capture_output=True, text=True)
        if p.returncode != 0:
            bad += 1
            print(f"| {t['log']['path']} | {t['mode']} | | | failed: {p.stderr.strip()[:80]} | | |")
            continue
        ag = json.loads(p.stdout)["agreement"] or {}
        tr = ag.get("transitions") or {}
        state = f"{ag['state_agreement']:.4f}" if ag.get("state_agreement") is not None else "-"
        cmd = f"{ag['command_rms_fraction_of_range']:.4f}" if ag.get("command_rms_fraction_of_range") is not None \
            else "-"
        matched = f"{tr['matched']}/{tr['checked']}" if tr else "-"
        print(f"| {t['log']['path']} | {t['mode']} | {'yes' if t['log_spec'].get('state') else 'no'} | "
              f"{'yes' if t['log_spec'].get('command') else 'no'} | {state} | {matched} | {cmd} |")
    print(f"\nfailed: {bad}")


def run_one(args: tuple[int, int]) -> dict:
    i, seed = args
    try:
        spec = draw_scenario(i, seed)
        res = simulate(scenario_from_dict(spec))
        library = load_library()
        an = analyze_flight(res.flight, res.scenario.vehicle, library)
        rp = replay(res.flight, res.scenario.vehicle)
        rig = replay(as_a_rig_logs_it(res.flight), vehicle_from_dict(
            {"controller": {"hover_time_s": res.scenario.vehicle.controller.hover_time_s + 1.0}}, "benchmark",
            base=res.scenario.vehicle))
        out = {"flight": i, "material": spec["surface"]["material"], "mode": spec["flight"]["mode"],
               "state_agreement": rp.agreement["state_agreement"],
               "command_rms_fraction": rp.agreement["command_rms_fraction_of_range"],
               "rig_state_agreement": rig.agreement["state_agreement"],
               "rig_transitions_unmatched": len(rig.agreement["transitions"]["unmatched"])}
        if an.impacts:
            wi = what_if(res.flight, an, {}, library).report
            out.update(logged=wi["logged"], simulated=wi["simulated"])
        return out
    except Exception as exc:  # a crash is a finding
        return {"flight": i, "error": f"{type(exc).__name__}: {exc}"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--validation", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "validation")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(run_one, [(i, args.seed) for i in range(args.flights)], chunksize=1))
    errors = [r for r in results if "error" in r]
    ok = [r for r in results if "error" not in r]
    states = np.array([r["state_agreement"] for r in ok])
    cmd = np.array([r["command_rms_fraction"] for r in ok])
    wi = [r for r in ok if "logged" in r]
    bounces = np.mean([r["logged"]["bounces"] == r["simulated"]["bounces"] for r in wi]) if wi else float("nan")
    peak = [abs(r["simulated"]["peak_force_n"] / r["logged"]["peak_force_n"] - 1) for r in wi
            if r["logged"]["peak_force_n"] and r["simulated"]["peak_force_n"]]
    steady = [abs(r["simulated"]["time_to_steady_s"] / r["logged"]["time_to_steady_s"] - 1) for r in wi
              if r["logged"]["time_to_steady_s"] and r["simulated"]["time_to_steady_s"]]
    contact_match = np.mean([r["logged"]["contact"] == r["simulated"]["contact"] for r in wi]) if wi else float("nan")
    print(f"## Replay and what-if over {args.flights} simulated flights (seed {args.seed}, "
          f"{time.perf_counter() - t0:.0f} s)\n")
    print(f"flights that raised: {len(errors)}" + "".join(f"\n- flight {e['flight']}: {e['error']}" for e in errors))
    print("\n| figure | result | target |\n| --- | --- | --- |")
    print(f"| replay: ticks in the same state, min / median | {states.min():.4f} / {np.median(states):.4f} | ≥ 0.995 |")
    print(f"| replay: flights with ≥ 99.5% of ticks agreeing | {np.mean(states >= 0.995):.3f} | 1 |")
    print(f"| replay: command RMS / range, max / median | {cmd.max():.4f} / {np.median(cmd):.4f} | ≤ 0.02 |")
    rig = np.array([r["rig_state_agreement"] for r in ok])
    print(f"| replay as a rig logs it (state at 50 Hz, no command, hover 1 s off the vehicle file): logged state "
          f"samples agreeing, min / median | {rig.min():.4f} / {np.median(rig):.4f} | ≥ 0.995 |")
    print(f"| ... flights with a reactive transition the replay did not make | "
          f"{sum(r['rig_transitions_unmatched'] > 0 for r in ok)} | 0 |")
    print(f"| what-if: bounce count right | {bounces:.3f} (n={len(wi)}) | ≥ 0.95 |")
    print(f"| what-if: held contact (or not) right | {contact_match:.3f} | |")
    print(f"| what-if: peak force within 10% | {np.mean(np.array(peak) <= 0.1):.3f} (median error {np.median(peak):.3f}) | 1 |")
    if steady:
        print(f"| what-if: time to steady force within 20% | {np.mean(np.array(steady) <= 0.2):.3f} "
              f"(n={len(steady)}, median error {np.median(steady):.3f}) | 1 |")


    if args.validation and (args.validation / "manifest.json").is_file():
        validation_replays(args.validation)


if __name__ == "__main__":
    main()
