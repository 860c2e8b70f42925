"""`inspectfly batch` on a season's worth of logs (issue 13's benchmark).

Simulated flights in mixed formats (CSV, ROS 2 MCAP, ROS 1 bag, ROS 2 bag directory;
every material of the library, drawn at random inside its range; bouncing and contact
flights), then the validation flights of ../shared/validation with their materials as
labels. It measures, each through the CLI as a user runs it:

- wall time with 1 and 2 jobs and on a local Dask cluster, and the speed-up;
- the per-log overhead: the batch's time per log against the same analysis in one
  process (`analyze_log` and the report, warmed up), and against `inspectfly analyze`
  run once per log (which pays the interpreter's start-up every time); and the fixed
  cost of a batch (a batch of one log) apart from the per-log one;
- that every verdict equals the single-log analysis' (every flight), and a sample of
  single `inspectfly analyze` runs;
- the batch process's memory over the run (its RSS sampled; the 2nd and 9th tenths) and
  the largest child's peak;
- accuracy and the confusion matrix on the validation flights (their mass, tool
  spring and the selectors auto-detection cannot find come from their truth, as
  score.py passes them, here through `--log-options`).

    python benchmarks/batch.py [--flights 200] [--validation ../shared/validation] [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MATERIALS = ("concrete", "wood", "drywall", "cardboard", "foam")
FORMATS = ("csv", "mcap", "bag", "ros2")


def cli() -> list[str]:
    exe = shutil.which("inspectfly")
    return [exe] if exe else [sys.executable, "-m", "inspectfly_logs.cli"]


def make_flights(root: Path, n: int) -> Path:
    """n flights, cycling through materials and formats; labels.csv beside them."""
    from inspectfly_logs.sim import scenario_from_dict, simulate
    from inspectfly_logs.sim.output import write_simulation

    rows = ["log,material"]
    for k in range(n):
        material, fmt = MATERIALS[k % len(MATERIALS)], FORMATS[(k // len(MATERIALS)) % len(FORMATS)]
        name = f"flight_{k:03d}_{material}"
        out = root / (name if fmt == "ros2" else f"{name}.{fmt}")
        spec = {"surface": {"material": material, "draw": "random"},
                "flight": {"seed": 1000 + k, "mode": "contact" if k % 7 == 3 else "exploratory"}}
        write_simulation(simulate(scenario_from_dict(spec)), out)
        rows.append(f"{out.name},{material}")
    (root / "labels.csv").write_text("\n".join(rows) + "\n")
    return root / "labels.csv"


def stage_validation(data: Path, work: Path) -> tuple[list[str], Path, Path]:
    """The validation logs, and tables of their options and labels (from the truth, as
    score.py builds its command lines)."""
    manifest = json.loads((data / "manifest.json").read_text())
    logs, options, labels = [], [], []
    for entry in manifest["logs"]:
        truth = json.loads((data / entry["truth"]).read_text())
        c = truth["cli"]
        log = (data / truth["log"]["path"]).resolve()
        row = {"log": str(log), "mass": repr(c["mass_kg"]), "tool_stiffness": repr(c["tool_stiffness_n_per_m"])}
        for role in ("force", "velocity", "position"):
            if role in c["selectors"] and not c["auto_detect"].get(role, False):
                row[role] = c["selectors"][role]
        if "state" in c["selectors"]:
            row["state"] = c["selectors"]["state"]
        options.append(row)
        labels.append({"log": str(log), "material": entry["material"]})
        logs.append(str(log))
    opt_path, lab_path = work / "validation_options.csv", work / "validation_labels.csv"
    fields = ["log", "mass", "tool_stiffness", "force", "velocity", "position", "state"]
    with opt_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fields)
        w.writeheader()
        w.writerows(options)
    with lab_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, ["log", "material"])
        w.writeheader()
        w.writerows(labels)
    return logs, opt_path, lab_path


def _rss_mb(pid: int) -> float | None:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def run_batch(args: list[str]) -> dict:
    """The CLI run, its wall time, its summary, and its RSS over time."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([*cli(), "batch", *args, "--format", "json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    samples: list[float] = []

    def sample() -> None:
        while proc.poll() is None:
            rss = _rss_mb(proc.pid)
            if rss is not None:
                samples.append(rss)
            time.sleep(0.2)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    out, err = proc.communicate()
    watcher.join()
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 5):
        raise SystemExit(f"batch failed ({proc.returncode}): {err.strip()}")
    tenth = max(1, len(samples) // 10)  # the 2nd and the 9th tenth: both while logs are analysed
    return {"wall_s": wall, "summary": json.loads(out), "rss_first": max(samples[tenth:2 * tenth], default=float("nan")),
            "rss_last": max(samples[-2 * tenth:-tenth], default=float("nan")), "rss_max": max(samples, default=float("nan"))}


def single_analyses(logs: list[Path]) -> tuple[float, dict[str, str | None]]:
    """The same analysis one log after another in this process: time per log and verdicts."""
    from threadpoolctl import threadpool_limits

    from inspectfly_logs.options import AnalyzeOptions
    from inspectfly_logs.pipeline import analyze_log
    from inspectfly_logs.report.analysis import build_report

    verdicts: dict[str, str | None] = {}
    with threadpool_limits(1):
        analyze_log(logs[0], AnalyzeOptions({}))  # warm: imports and caches
        t0 = time.perf_counter()
        for log in logs:
            an, signals, vf = analyze_log(log, AnalyzeOptions({}))
            verdicts[str(log)] = build_report(an, signals, vf)["surface"]["material"]
    return (time.perf_counter() - t0) / len(logs), verdicts


def cli_analyses(logs: list[Path]) -> tuple[float, dict[str, str | None]]:
    verdicts = {}
    t0 = time.perf_counter()
    for log in logs:
        p = subprocess.run([*cli(), "analyze", str(log), "--format", "json"], capture_output=True, text=True)
        verdicts[str(log)] = json.loads(p.stdout)["surface"]["material"] if p.returncode == 0 else None
    return (time.perf_counter() - t0) / len(logs), verdicts


def confusion_table(c: dict) -> str:
    head = "| label \\ verdict | " + " | ".join(c["verdicts"]) + " |"
    rows = [f"| {label} | " + " | ".join(str(n) for n in counts) + " |" for label, counts in zip(c["labels"], c["matrix"])]
    return "\n".join([head, "|" + " --- |" * (len(c["verdicts"]) + 1), *rows])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=200)
    ap.add_argument("--validation", type=Path, default=ROOT.parent / "shared" / "validation")
    ap.add_argument("--keep", type=Path, help="keep the flights and outputs here")
    ap.add_argument("--cli-sample", type=int, default=20, help="single `inspectfly analyze` runs to time")
    a = ap.parse_args()
    work = a.keep or Path(tempfile.mkdtemp(prefix="inspectfly-batch-"))
    flights = work / "flights"
    flights.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    labels = make_flights(flights, a.flights)
    print(f"simulated {a.flights} flights in {time.perf_counter() - t0:.0f} s ({work})\n")

    runs = {}
    for label, extra in (("1 job", ["--jobs", "1"]), ("2 jobs", ["--jobs", "2"]),
                         ("Dask LocalCluster, 2 workers", ["--jobs", "2", "--scheduler", "local"])):
        out = work / f"out_{label.split()[0]}"
        runs[label] = run_batch([str(flights), "--labels", str(labels), "--out", str(out), *extra])
    base = runs["1 job"]
    n = base["summary"]["totals"]["logs"]
    logs = [Path(r["log"]) for r in base["summary"]["logs"]]
    fixed = run_batch([str(logs[0]), "--out", str(work / "out_one"), "--jobs", "1"])["wall_s"]
    per_log_inproc, single = single_analyses(logs)
    sample = logs[:: max(1, len(logs) // a.cli_sample)][: a.cli_sample]
    per_log_cli, single_cli = cli_analyses(sample)
    children_peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024

    print(f"## {n} simulated flights, {len(FORMATS)} formats, {len(MATERIALS)} materials\n")
    print("| run | wall s | per log s | speed-up | batch process RSS, 2nd / 9th tenth of the run, MB | ok | accuracy |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label, r in runs.items():
        t = r["summary"]["totals"]
        acc = r["summary"]["labels"]["confusion"]["accuracy"]
        print(f"| {label} | {r['wall_s']:.1f} | {r['wall_s'] / n:.3f} | {base['wall_s'] / r['wall_s']:.2f}× | "
              f"{r['rss_first']:.0f} / {r['rss_last']:.0f} | {t['ok']}/{t['logs']} | {acc:.1%} |")
    same = {label: all(r2["material"] == single[str(Path(r2["log"]))] for r2 in r["summary"]["logs"])
            for label, r in runs.items()}
    same_cli = all(single_cli[str(log)] == single[str(log)] for log in sample)
    one = base["wall_s"] / n
    marginal = (base["wall_s"] - (fixed - per_log_inproc)) / n  # less what a batch of one costs beyond its log
    print(f"\nper-log overhead of the batch (1 job): {one:.3f} s a log against {per_log_inproc:.3f} s for the same "
          f"analysis in one process ({(one / per_log_inproc - 1):+.1%}), and against {per_log_cli:.3f} s for "
          f"`inspectfly analyze` run once per log ({(one / per_log_cli - 1):+.1%}; {len(sample)} logs). "
          f"A batch of one log takes {fixed:.2f} s (start-up, imports, summary and figures): without that fixed "
          f"part, {marginal:.3f} s a log ({(marginal / per_log_inproc - 1):+.1%} against one process)")
    print("verdicts equal to the single-log analysis on every flight: "
          + ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in same.items())
          + f"; `inspectfly analyze` agrees on the {len(sample)} sampled: {'yes' if same_cli else 'NO'}")
    print(f"largest child's peak RSS: {children_peak:.0f} MB")
    print("\nconfusion matrix (2 jobs):\n")
    print(confusion_table(runs["2 jobs"]["summary"]["labels"]["confusion"]))

    if a.validation and (a.validation / "manifest.json").is_file():
        vlogs, opts, vlabels = stage_validation(a.validation, work)
        r = run_batch([*vlogs, "--log-options", str(opts), "--labels", str(vlabels), "--out",
                       str(work / "out_validation"), "--jobs", "2"])
        s = r["summary"]
        c = s["labels"]["confusion"]
        print(f"\n## {len(vlogs)} validation flights (../shared/validation), 2 jobs: {r['wall_s']:.1f} s, "
              f"{s['totals']['ok']}/{s['totals']['logs']} ok, accuracy {c['accuracy']:.1%} "
              f"({c['correct']} of {c['logs']})\n")
        print(confusion_table(c))
        for d in s["labels"]["disagreements"]:
            conf = "-" if d["confidence"] is None else f"{d['confidence']:.2f}"
            print(f"- {Path(d['log']).name}: label {d['label']}, verdict {d['material']} (confidence {conf})")
    if a.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
