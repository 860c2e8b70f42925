"""Reading speed and memory on a long, high-rate log (issue 4's benchmark).

Makes a 30-minute flight at 1 kHz force, 200 Hz velocity and 100 Hz pose (2.3 M
messages, interleaved in every chunk) by repeating one simulated approach, writes it
as a zstd ROS 2 MCAP, a ROS 2 SQLite3 bag and a ROS 1 bag, and measures in separate
processes (so that peak RSS is each one's own): `inspectfly analyze` end to end; our
reader alone; the mcap library's raw `iter_messages()` over all messages; rosbags'
AnyReader with per-message deserialisation — and prints the ratios.

    python benchmarks/ingest.py [--minutes 30] [--keep DIR]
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
    sys.argv = ["inspectfly", "analyze", path, "--vehicle", sys.argv[3], "--format", "json"]
    sys.stdout = open("/dev/null", "w")
    try:
        main()
    except SystemExit:
        pass
    sys.stdout = sys.__stdout__
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM")][0].split()[1]
print(json.dumps({{"seconds": time.perf_counter() - t0, "messages": n, "peak_rss_mb": int(hwm) / 1024}}))
"""


def make_flight(minutes: float, roles: tuple[str, ...] = ("force", "velocity", "position", "x", "z")):
    """One simulated approach, repeated to fill the time (by default force, velocity, position)."""
    import numpy as np

    from inspectfly_logs.flight import Flight, Signal, SourceInfo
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
    return Flight(SourceInfo("(benchmark)", "sim", None, reps * period * 1e-9), signals), res, reps


def run(kind: str, path: Path, *extra: str) -> dict:
    """One measurement in a fresh process: its peak RSS is its own (VmHWM resets at exec)."""
    code = MEASURE.format(root=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code, kind, str(path), *extra], capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr else "failed"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--keep", type=Path, default=None, help="keep the generated logs here")
    ap.add_argument("--formats", default="mcap,sqlite3,ros1", help="which of mcap, sqlite3, ros1 to measure")
    args = ap.parse_args()
    from inspectfly_logs.io import write_flight
    from inspectfly_logs.vehicle import vehicle_to_toml

    work = args.keep or Path(tempfile.mkdtemp(prefix="inspectfly-ingest-"))
    work.mkdir(parents=True, exist_ok=True)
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
