"""A batch from its logs to its summary: jobs built, run (here or on a cluster), each
report written as it arrives, and the summary written at the end, also after Ctrl-C.

Every output goes through a temporary file and a rename, so an interrupted batch
leaves finished reports and no partial file; `--resume` trusts a report newer than
its log.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

from ..config.materials import Material
from ..config.vehicle import find_vehicle_file
from ..errors import UsageError
from ..io.atomic import atomic_write_text, writes_into
from ..options import AnalyzeOptions
from ..report.analysis import Report, write_report_dir
from . import summary as sm
from .logs import LogTable, find_logs, log_names
from .runner import Job, Outcome, run_jobs

OPTION_COLUMNS = ("mass", "tool_stiffness", "vehicle", "force", "velocity", "position", "pose", "state", "command",
                  "imu")
SUMMARY_FILES = ("summary.csv", "summary.json", "summary.md", "confusion.png", "surfaces.png")
EXIT_SOME_FAILED = 5
EXIT_INTERRUPTED = 130


@dataclass
class BatchOptions:
    analyze: AnalyzeOptions
    out: Path | None = None
    jobs: int = 1
    timeout_s: float | None = None
    resume: bool = False
    labels: Path | None = None
    log_options: Path | None = None
    scheduler: str | None = None  # None: child processes here; "local" or "tcp://…": Dask
    rerun: Path | None = None
    figures: bool = True
    progress: bool = False


@dataclass
class BatchResult:
    summary: dict[str, Any]
    rows: list[dict[str, Any]]
    interrupted: bool
    written: list[Path] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_SOME_FAILED if any(r["status"] != "ok" for r in self.rows) else 0


def _newest_mtime(log: Path) -> float:
    if log.is_dir():
        return max((p.stat().st_mtime for p in log.rglob("*") if p.is_file()), default=log.stat().st_mtime)
    return log.stat().st_mtime


def _reserved(name: str) -> str:
    """A log's folder never takes the name of a summary file."""
    return name + "_" if name in SUMMARY_FILES else name


def _options_for(log: Path, base: AnalyzeOptions, table: LogTable | None) -> AnalyzeOptions:
    """The batch's options for this log: its own vehicle file first (found by the
    contract's rule), else the batch's `--vehicle`; a per-log table's cells win."""
    opts = replace(base, selectors=dict(base.selectors))
    if opts.vehicle_file is not None and find_vehicle_file(log) is not None:
        opts.vehicle_file = None  # analyze_log finds the log's own, as `analyze` would
    row = table.row_for(log) if table is not None else None
    if table is None or row is None:
        return opts
    for key, value in row.items():
        if key == "log" or not value:
            continue
        if key in ("mass", "tool_stiffness"):
            try:
                number = float(value)
            except ValueError:
                raise UsageError(f"{table.path}: {key} of {row['log']} is not a number: {value!r}") from None
            if key == "mass":
                opts.mass_kg = number
            else:
                opts.tool_stiffness = number
        elif key == "vehicle":
            path = Path(value)
            opts.vehicle_file = path if path.is_absolute() else table.path.parent / path
        else:
            opts.selectors[key] = value
    return opts


def plan(paths: list[str], opts: BatchOptions) -> tuple[list[Job], list[str]]:
    """The jobs, and warnings about the tables."""
    skip = [p for p in (opts.out, opts.labels, opts.log_options, opts.rerun) if p is not None]
    logs = find_logs(paths, skip)
    if not logs:
        raise UsageError("no log found in " + ", ".join(paths) + " (.mcap, .bag, .db3, .csv or ROS 2 bag directories)")
    table = LogTable.read(opts.log_options, (), OPTION_COLUMNS) if opts.log_options else None
    warnings = [f"{opts.log_options}: '{name}' names no log of the batch" for name in table.unmatched(logs)] \
        if table else []
    for log in logs:
        for option, target in (("--out", opts.out), ("--rerun", opts.rerun)):
            if target is not None and writes_into(target, log):
                raise UsageError(f"{option} {target} would write into the log {log}: choose another place")
    names = log_names(logs)
    jobs = [Job(log, _reserved(names[log]), _options_for(log, opts.analyze, table)) for log in logs]
    return jobs, warnings


class _Progress:
    """done, failed and left, and the time left: on stderr, and only on a terminal."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.bar = None
        self.failed = 0
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("batch"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[failed]} failed, {task.fields[left]} left"),
                            TimeRemainingColumn(), console=Console(stderr=True), transient=True)
        self.task = self.bar.add_task("batch", total=total, failed=0, left=total)
        self.total = total
        self.bar.start()

    def advance(self, outcome: Outcome) -> None:
        self.failed += outcome.status != "ok"
        if self.bar is not None:
            self.bar.advance(self.task)
            done = int(self.bar.tasks[0].completed)
            self.bar.update(self.task, failed=self.failed, left=self.total - done)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def run_batch(paths: list[str], opts: BatchOptions, library: dict[str, Material]) -> BatchResult:
    """Every log analysed, its report written as it arrives, and the summary; `library`
    names the materials in the confusion matrix's order and draws their regions."""
    start = time.perf_counter()
    if opts.resume and opts.out is None:
        raise UsageError("--resume needs --out (it skips logs whose report is there)")
    labels = LogTable.read(opts.labels, ("material",)) if opts.labels else None
    jobs, warnings = plan(paths, opts)
    execute = _executor(opts)  # a bad --scheduler, or no Dask, is said before any work
    if labels:
        warnings += [f"{opts.labels}: '{name}' names no log of the batch"
                     for name in labels.unmatched([j.log for j in jobs])]
    parts_dir = None
    if opts.rerun is not None:
        opts.rerun.parent.mkdir(parents=True, exist_ok=True)
        parts_dir = Path(tempfile.mkdtemp(prefix=f".{opts.rerun.name}.", dir=opts.rerun.parent))
        jobs = [replace(j, rrd_part=parts_dir / f"{k:05d}.rrd") for k, j in enumerate(jobs)]
    if opts.out is not None:
        opts.out.mkdir(parents=True, exist_ok=True)

    rows: dict[str, dict[str, Any]] = {}
    order = {j.name: k for k, j in enumerate(jobs)}
    label_of = {j.name: (labels.row_for(j.log) or {}).get("material") if labels else None for j in jobs}
    parts: list[tuple[int, str]] = []
    progress = _Progress(len(jobs), opts.progress)

    def done(outcome: Outcome) -> None:
        if outcome.status == "ok" and outcome.report is not None and opts.out is not None and not outcome.resumed:
            write_report_dir(outcome.report, opts.out / outcome.name)
        if outcome.rrd_part:
            parts.append((order[outcome.name], outcome.rrd_part))
        row = sm.row_from(outcome.name, outcome.log, outcome.status, outcome.reason, outcome.exit_code,
                          outcome.time_s, outcome.report, outcome.resumed)
        row["label"] = label_of[outcome.name]
        if row["label"] and row["status"] == "ok":
            row["agrees"] = sm.verdict(row) == row["label"]
        rows[outcome.name] = row
        progress.advance(outcome)

    todo = []
    for job in jobs:
        resumed = _resumed(job, opts) if opts.resume else None
        if resumed is not None:
            done(resumed)
        else:
            todo.append(job)
    if opts.rerun is not None and len(todo) < len(jobs):
        warnings.append(f"--resume: the {len(jobs) - len(todo)} logs not analysed again are not in the recording")
    interrupted = False
    try:
        execute(todo, opts.jobs, opts.timeout_s, done)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.stop()
    ordered = sorted(rows.values(), key=lambda r: order[r["name"]])
    record = opts.rerun is not None and not interrupted and bool(parts)
    if opts.rerun is not None and not record:
        warnings.append(f"--rerun: no recording written ({'interrupted' if interrupted else 'no flight analysed'})")
    summary = sm.summary_dict(ordered, list(library), labels is not None, time.perf_counter() - start,
                              interrupted, warnings, planned=len(jobs))
    result = BatchResult(summary, ordered, interrupted)
    try:
        if opts.out is not None:
            result.written += write_summary(summary, opts.out, opts.figures, library)
        if record and opts.rerun is not None:
            from ..viz.recording import write_batch_recording

            result.written.append(write_batch_recording(
                opts.rerun, [p for _, p in sorted(parts)], sm.render(summary, markdown=True)))
    finally:
        if parts_dir is not None:
            shutil.rmtree(parts_dir, ignore_errors=True)
    return result


def _resumed(job: Job, opts: BatchOptions) -> Outcome | None:
    """A finished log's outcome, read back from its report, if that is newer than the log."""
    assert opts.out is not None
    path = opts.out / job.name / "report.json"
    try:
        if not path.is_file() or path.stat().st_mtime <= _newest_mtime(job.log):
            return None
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # unreadable: analysed again
    if not isinstance(report, dict) or report.get("schema_version") != "1":
        return None
    return Outcome(job.name, str(job.log), "ok", None, 0, None, cast(Report, report), None, resumed=True)


def _executor(opts: BatchOptions) -> Callable[..., None]:
    if opts.scheduler is None:
        return run_jobs
    from .cluster import dask_runner

    return dask_runner(opts.scheduler)


def write_summary(summary: dict[str, Any], out: Path, figures: bool, library: dict[str, Material]) -> list[Path]:
    """summary.csv, summary.json, summary.md and, with figures, surfaces.png and
    confusion.png; each whole or not at all."""
    written: list[Path] = []
    links: dict[str, str] = {}
    if figures:
        from ..viz.batch_figures import confusion_figure, surfaces_figure

        for stale in ("surfaces.png", "confusion.png"):
            (out / stale).unlink(missing_ok=True)
        if any(r["status"] == "ok" for r in summary["logs"]):
            written.append(surfaces_figure(summary["logs"], library, out / "surfaces.png"))
            links["surfaces"] = "surfaces.png"
        labels = summary.get("labels")
        if labels and labels["confusion"]["logs"]:
            written.append(confusion_figure(labels["confusion"], out / "confusion.png"))
            links["confusion"] = "confusion.png"
    files = {"summary.csv": sm.summary_csv(summary["logs"]), "summary.json": sm.summary_json(summary),
             "summary.md": sm.render(summary, markdown=True, figures=links)}
    for name, text in files.items():
        atomic_write_text(out / name, text)
        written.append(out / name)
    return written
