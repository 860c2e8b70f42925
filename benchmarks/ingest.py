"""Reading speed, memory and segmentation on long, high-rate logs.

Two parts, each measured in separate processes (so that peak RSS is each one's own):

- **outings** (issue 11; `--outing-minutes 30,120`): a whole outing as a rig logs it
  (benchmarks/longflight.py: long hovers, five approach blocks of two impacts a half
  hour, a wandering bias; `WrenchStamped` 1 kHz, `TwistStamped` 200 Hz, `PoseStamped`
  100 Hz, `Imu` 200 Hz, `String` state 50 Hz), as a zstd ROS 2 MCAP. It reports the
  pulses, impacts and contacts found against the truth, `inspectfly analyze` end to end
  against the mcap library's bare `iter_messages()` over the same file and rosbags'
  AnyReader with deserialisation, our reader alone, peak RSS, and how the time scales
  with the duration.
- **formats** (`--formats mcap,sqlite3,ros1`; `--formats none` skips it): one simulated
  approach repeated for `--minutes`, written as a zstd ROS 2 MCAP, a ROS 2 SQLite3 bag
  and a ROS 1 bag: the same measures per format.

    python benchmarks/ingest.py [--outing-minutes 30,120] [--formats none] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

MEASURE = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
kind, path = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
n = 0
if kind == "reader":
    from inspectfly_logs.io import choose_signals, open_log, read_flight
    r = open_log(__import__("pathlib").Path(path))
    f = read_flight(r, choose_signals(r, {{}}))
    n = sum(len(s) for s in f.signals.values())
elif kind == "mcap_raw":
    from mcap.reader import make_reader
    with open(path, "rb") as fh:
        for _ in make_reader(fh).iter_messages():
            n += 1
elif kind == "rosbags":
    from pathlib import Path
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
elif kind == "analyze":
    from inspectfly_logs.cli import main
    out = sys.argv[4] if len(sys.argv) > 4 else "/dev/null"
    sys.argv = ["inspectfly", "analyze", path, "--vehicle", sys.argv[3], "--format", "json"]
    sys.stdout = open(out, "w")
    try:
        main()
    except SystemExit:
        pass
    sys.stdout.close()
    sys.stdout = sys.__stdout__
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM")][0].split()[1]
print(json.dumps({{"seconds": time.perf_counter() - t0, "messages": n, "peak_rss_mb": int(hwm) / 1024}}))
"""


def make_flight(minutes: float, roles: tuple[str, ...] = ("force", "velocity", "position", "x", "z")):
    """One simulated approach, repeated to fill the time (by default force, velocity, position)."""
    import numpy as np

    from inspectfly_logs.flight import Flight, LogFormat, Signal, SourceInfo
    from inspectfly_logs.sim import scenario_from_dict, simulate

    res = simulate(scenario_from_dict({"surface": {"material": "wood"}, "flight": {"seed": 1, "end_hover_s": 0.2}}))
    base = res.flight.signals
    period = int((res.truth["duration_s"] + 0.1) * 1e9)
    reps = int(minutes * 60e9 // period)
    signals = {}
    for role in roles:
        s = base[role]
        t = np.concatenate([s.t_ns + k * period for k in range(reps)])
        signals[role] = Signal(t, np.tile(s.values, reps), s.unit, s.selector)
    return Flight(SourceInfo("(benchmark)", LogFormat.SIM, None, reps * period * 1e-9), signals), res, reps


def run(kind: str, path: Path, *extra: str) -> dict:
    """One measurement in a fresh process: its peak RSS is its own (VmHWM resets at exec)."""
    code = MEASURE.format(root=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code, kind, str(path), *extra], capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr else "failed"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _matched(found: list[float], truth: list[float], tol: float = 0.005) -> int:
    return sum(any(abs(f - t) <= tol for f in found) for t in truth)


def outings(work: Path, minutes_list: list[float], with_rosbags: bool) -> None:
    """Issue 11's long outings: segmentation against the truth, speed, memory."""
    import longflight

    print("## Long outings (hover, five approach blocks a half hour, a wandering bias)\n")
    print("| outing | messages | impacts found / true (extra) | pulses found / true | contacts | "
          "analyze | mcap iter_messages() | analyze speed-up | rosbags AnyReader + deserialize | our reader | "
          "analyze peak RSS |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    times = {}
    for minutes in minutes_list:
        path = work / f"outing_{minutes:g}min.mcap"
        truth_path = work / f"outing_{minutes:g}min.truth.json"
        if not path.exists() or not truth_path.exists():
            t0 = time.perf_counter()
            longflight.write(path, minutes)
            print(f"(wrote {path.name} in {time.perf_counter() - t0:.0f} s)\n")
        truth = json.loads(truth_path.read_text())
        vehicle = work / "outing.vehicle.toml"
        vehicle.write_text(longflight.vehicle_toml())
        report = work / f"outing_{minutes:g}min.report.json"
        an = run("analyze", path, str(vehicle), str(report))
        raw = run("mcap_raw", path)
        ours = run("reader", path)
        bags = {"error": "skipped"}
        if with_rosbags:
            folder = work / f"outing_{minutes:g}min_bag"
            longflight.write_bag_dir(path, folder, truth)
            bags = run("rosbags", folder)
        found = json.loads(report.read_text()) if report.exists() and report.stat().st_size else {}
        onsets = [i["t_onset"] for i in found.get("impacts", [])]
        pulses = onsets + [b["t_onset"] for i in found.get("impacts", []) for b in i.get("bounces", [])]
        true_on = [i["t_onset_log_s"] for i in truth["impacts"]]
        hit = _matched(onsets, true_on)
        times[minutes] = an.get("seconds")

        def fmt(r: dict) -> str:
            return r.get("error") or f"{r['seconds']:.1f} s"

        ratio = f"{raw['seconds'] / an['seconds']:.1f}×" if "seconds" in raw and "seconds" in an else "-"
        print(f"| {minutes:g} min | {truth['messages'] / 1e6:.2f} M | {hit} / {len(true_on)} ({len(onsets) - hit}) | "
              f"{len(pulses)} / {len(truth['pulses'])} | {len(found.get('contacts', []))} | {fmt(an)} | {fmt(raw)} | "
              f"{ratio} | {fmt(bags)} | {fmt(ours)} | {an.get('peak_rss_mb', 0):.0f} MB |")
    if len(times) > 1 and all(times.values()):
        (m0, t0), (m1, t1) = sorted(times.items())[0], sorted(times.items())[-1]
        print(f"\n{m1:g} min against {m0:g} min: {t1 / t0:.2f}× the time for {m1 / m0:g}× the duration")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="the formats' log")
    ap.add_argument("--outing-minutes", default="30,120", help="the outings' durations ('' skips them)")
    ap.add_argument("--no-rosbags", action="store_true", help="skip rosbags on the outings (slow)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the generated logs here")
    ap.add_argument("--formats", default="mcap,sqlite3,ros1", help="which of mcap, sqlite3, ros1 to measure")
    args = ap.parse_args()
    from inspectfly_logs.config.vehicle import vehicle_to_toml
    from inspectfly_logs.io import write_flight

    work = args.keep or Path(tempfile.mkdtemp(prefix="inspectfly-ingest-"))
    work.mkdir(parents=True, exist_ok=True)
    if args.outing_minutes.strip():
        outings(work, [float(m) for m in args.outing_minutes.split(",")], not args.no_rosbags)
    if args.formats.strip() in ("", "none"):
        print(f"logs in {work}")
        return
    flight, res, reps = make_flight(args.minutes)
    n_msgs = sum(len(flight.signals[r]) for r in ("force", "velocity", "position"))
    vehicle = work / "vehicle.toml"
    vehicle.write_text(vehicle_to_toml(res.scenario.vehicle))
    files = {"ROS 2 MCAP (zstd)": work / "flight.mcap", "ROS 2 SQLite3 bag": work / "flight_sqlite3",
             "ROS 1 bag": work / "flight.bag"}
    keys = dict(zip(files, ("mcap", "sqlite3", "ros1")))
    files = {k: v for k, v in files.items() if keys[k] in args.formats.split(",")}
    print(f"## Ingestion: {args.minutes:g} minutes, {n_msgs / 1e6:.2f} M messages "
          f"({reps} approaches; 1 kHz force, 200 Hz velocity, 100 Hz pose)\n")
    for name, path in files.items():
        if not path.exists():
            t0 = time.perf_counter()
            write_flight(flight, path)
            print(f"wrote {name} in {time.perf_counter() - t0:.0f} s")
    print("\n| file | ours: analyze end to end | ours: reader | library baseline | reader speed-up | "
          "analyze speed-up | analyze peak RSS |\n| --- | --- | --- | --- | --- | --- | --- |")
    for name, path in files.items():
        base_kind = "mcap_raw" if path.suffix == ".mcap" else "rosbags"
        base = run(base_kind, path)
        ours = run("reader", path)
        an = run("analyze", path, str(vehicle))
        label = "mcap iter_messages()" if base_kind == "mcap_raw" else "rosbags AnyReader + deserialize"

        def fmt(r: dict) -> str:
            return r.get("error") or f"{r['seconds']:.1f} s, {r['peak_rss_mb']:.0f} MB"

        ratio = (f"{base['seconds'] / ours['seconds']:.1f}×" if "seconds" in base and "seconds" in ours else "-")
        ratio_an = (f"{base['seconds'] / an['seconds']:.1f}×" if "seconds" in base and "seconds" in an else "-")
        print(f"| {name} | {fmt(an)} | {fmt(ours)} | {label}: {fmt(base)} | {ratio} | {ratio_an} | "
              f"{an.get('peak_rss_mb', 0):.0f} MB |")
    print(f"\nlogs in {work}")


if __name__ == "__main__":
    main()
