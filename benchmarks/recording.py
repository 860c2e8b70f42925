"""Writing a Rerun recording and the report's figures for a long, high-rate flight
(issue 5's benchmark).

The 30-minute flight of benchmarks/ingest.py (1 kHz force, 200 Hz velocity, 100 Hz
pose, plus the controller's state and command) is analysed once, then measured:
the time to write its `.rrd` and the memory that adds above the analysis (VmHWM reset
through /proc/self/clear_refs just before), the file's size, and the same for the
figures (three-stage plot, one close-up per impact, the bounces).

    python benchmarks/recording.py [--minutes 30] [--figures]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _status(key: str) -> float:
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) / 1024
    return float("nan")


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def measure(label: str, work) -> None:
    base = _status("VmRSS")
    exact = _reset_peak()
    t0 = time.perf_counter()
    detail = work()
    seconds = time.perf_counter() - t0
    peak = _status("VmHWM")
    added = f"{peak - base:.0f} MB" if exact else "(peak not resettable here)"
    print(f"| {label} | {seconds:.2f} s | {added} | {detail} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--figures", action="store_true", help="also time the figures (one PNG per impact)")
    args = ap.parse_args()
    from ingest import make_flight

    from inspectfly_logs.analysis.analyze import analyze_flight
    from inspectfly_logs.config.materials import load_library
    from inspectfly_logs.report.analysis import build_report

    flight, res, reps = make_flight(args.minutes, ("force", "velocity", "position", "x", "z", "state", "command"))
    samples = sum(len(s) for s in flight.signals.values())
    t0 = time.perf_counter()
    an = analyze_flight(flight, res.scenario.vehicle, load_library())
    t_an = time.perf_counter() - t0
    report = build_report(an, {}, "benchmark")
    print(f"## Recording: {args.minutes:g} minutes, {samples / 1e6:.2f} M samples, {len(an.impacts)} impacts "
          f"(analysed in {t_an:.0f} s, RSS {_status('VmRSS'):.0f} MB)\n")
    print("| output | time | memory added | size |\n| --- | --- | --- | --- |")
    work = Path(tempfile.mkdtemp(prefix="inspectfly-rrd-"))

    def recording() -> str:
        from inspectfly_logs.viz.recording import write_recording

        path = write_recording(work / "flight.rrd", an, report)
        return f"{path.stat().st_size / 1e6:.0f} MB"

    measure("Rerun recording (.rrd)", recording)
    if args.figures:
        def figures() -> str:
            from inspectfly_logs.viz.figures import write_figures

            written = write_figures(an, report, work / "figures")
            total = sum(p.stat().st_size for p in (work / "figures").iterdir())
            return f"{1 + len(written['impacts']) + bool(written['bounces'])} PNGs, {total / 1e6:.0f} MB"

        measure("figures (PNG)", figures)
    print(f"\noutputs in {work}")


if __name__ == "__main__":
    main()
