"""Each log of a batch analysed as `analyze` would, in a child process of its own.

A child per log (forked, so it inherits the imported package and costs milliseconds)
gives what a batch needs and a pool of long-lived workers does not: a per-log timeout
that can kill, a crash that fails one row, memory returned to the system after every
log, and Ctrl-C handled by the parent alone (the children ignore SIGINT). No threads:
the parent waits on the children's pipes with `multiprocessing.connection.wait`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from ..errors import InspectflyError
from ..pipeline import AnalyzeOptions, analyze_log
from ..report import build_report


@dataclass(frozen=True)
class Job:
    log: Path
    name: str  # the log's folder in the batch's output, unique in the batch
    options: AnalyzeOptions
    rrd_part: Path | None = None  # where this flight's Rerun recording goes, if one is wanted


@dataclass
class Outcome:
    """What travels back from a worker: small, plain and picklable."""

    name: str
    log: str
    status: str  # "ok" or "failed"
    reason: str | None
    exit_code: int  # the exit code `analyze` would have given
    time_s: float | None
    report: dict[str, Any] | None = None
    rrd_part: str | None = None
    resumed: bool = False

    @classmethod
    def failed(cls, job: Job, reason: str, exit_code: int, time_s: float | None) -> Outcome:
        return cls(job.name, str(job.log), "failed", reason, exit_code, time_s)


def analyze_job(job: Job) -> Outcome:
    """One log, in this process. Every failure becomes the row's reason: a batch's one
    damaged log must never end the batch, so unknown errors are caught here too."""
    start = time.perf_counter()
    try:
        analysis, signals, vehicle_from = analyze_log(job.log, job.options)
        report = build_report(analysis, signals, vehicle_from)
        part = None
        if job.rrd_part is not None:
            from ..viz.recording import write_recording

            part = str(write_recording(job.rrd_part, analysis, report))
    except InspectflyError as exc:
        return Outcome.failed(job, str(exc).replace("\n", " "), exc.exit_code, time.perf_counter() - start)
    except MemoryError:
        return Outcome.failed(job, "out of memory", 1, time.perf_counter() - start)
    except Exception as exc:  # noqa: BLE001 - one log's bug fails its row, not the batch
        return Outcome.failed(job, f"internal error: {type(exc).__name__}: {exc}", 1, time.perf_counter() - start)
    return Outcome(job.name, str(job.log), "ok", None, 0, time.perf_counter() - start, report, part)


def _child(job: Job, conn: Connection) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # a library's chatter must not break the parent's table or progress bar
    os.dup2(devnull, 2)
    try:
        conn.send(analyze_job(job))
    finally:
        conn.close()


class _InterruptGuard:
    """Ctrl-C as a flag and a byte on a pipe, so the loop stops at a point of its own
    choosing: a KeyboardInterrupt raised inside `fork` (in an at-fork handler) would be
    swallowed by the interpreter, and the batch would run on."""

    def __init__(self) -> None:
        self.fired = False
        self.read_fd = self.write_fd = -1
        self._previous: Any = None

    def __enter__(self) -> _InterruptGuard:
        if threading.current_thread() is threading.main_thread():
            self.read_fd, self.write_fd = os.pipe()
            os.set_blocking(self.write_fd, False)
            self._previous = signal.signal(signal.SIGINT, self._fire)
        return self

    def _fire(self, signum: int, frame: Any) -> None:
        self.fired = True
        try:
            os.write(self.write_fd, b"!")
        except OSError:
            pass

    def check(self) -> None:
        if self.fired:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        for fd in (self.read_fd, self.write_fd):
            if fd >= 0:
                os.close(fd)


# What the readers and the fits import when first used: imported once in the parent, a
# forked child inherits them instead of importing them again for every log (measured:
# 0.4 s a log, twice the analysis of a short flight).
PRELOAD = ("scipy.signal", "scipy.optimize", "scipy.stats", "pandas", "mcap.reader", "mcap.stream_reader",
           "mcap_ros2.decoder", "mcap_ros1.decoder", "rosbags.highlevel", "rosbags.typesys",
           "inspectfly_logs.io.mcaplog", "inspectfly_logs.io.mcapfast", "inspectfly_logs.io.baglog",
           "inspectfly_logs.io.ros1bag", "inspectfly_logs.io.layouts")


def preload() -> None:
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    from ..io.baglog import typestore

    typestore()  # rosbags caches the store it builds


def can_fork_children() -> bool:
    """Daemonic processes (a pool's workers, some Dask workers) may not have children."""
    return hasattr(os, "fork") and not mp.current_process().daemon


def run_jobs(jobs: Iterable[Job], n_jobs: int, timeout_s: float | None,
             on_outcome: Callable[[Outcome], None]) -> None:
    """Run the jobs `n_jobs` at a time, each in its own child; `on_outcome` gets each
    result as it arrives, in the parent. An exception (Ctrl-C) kills the children."""
    if not can_fork_children():
        for job in jobs:
            on_outcome(analyze_job(job))
        return
    preload()
    ctx = mp.get_context("fork")
    pending = deque(jobs)
    running: dict[Connection, tuple[Any, Job, float]] = {}
    with _InterruptGuard() as guard:
        try:
            _loop(ctx, pending, running, n_jobs, timeout_s, on_outcome, guard)
        finally:
            for conn, (proc, _, _) in running.items():
                _stop(conn, proc)


def _loop(ctx: Any, pending: deque[Job], running: dict[Connection, tuple[Any, Job, float]], n_jobs: int,
          timeout_s: float | None, on_outcome: Callable[[Outcome], None], guard: _InterruptGuard) -> None:
    while pending or running:
        guard.check()
        while pending and len(running) < n_jobs:
            job = pending.popleft()
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(job, send), daemon=True, name=f"inspectfly {job.name}")
            proc.start()
            send.close()
            running[recv] = (proc, job, time.monotonic())
        wait_s = None
        if timeout_s is not None:
            first_deadline = min(started for _, _, started in running.values()) + timeout_s
            wait_s = max(0.0, first_deadline - time.monotonic())
        wake = [guard.read_fd] if guard.read_fd >= 0 else []
        for conn in wait([*running, *wake], timeout=wait_s):
            if conn in wake:
                guard.check()
                continue
            proc, job, started = running.pop(conn)  # type: ignore[index]
            on_outcome(_collect(conn, proc, job, started))
        if timeout_s is not None:
            now = time.monotonic()
            for conn, (proc, job, started) in list(running.items()):
                if now - started >= timeout_s:
                    del running[conn]
                    _stop(conn, proc)
                    on_outcome(Outcome.failed(job, f"timed out after {timeout_s:g} s", 1, now - started))


def _collect(conn: Connection, proc: Any, job: Job, started: float) -> Outcome:
    try:
        outcome = conn.recv()
    except (EOFError, OSError):
        outcome = None
    conn.close()
    proc.join()
    if outcome is None:
        code = proc.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        return Outcome.failed(job, f"the worker died ({how})", 1, time.monotonic() - started)
    return outcome


def _stop(conn: Connection, proc: Any) -> None:
    proc.kill()
    proc.join()
    conn.close()


def run_one(job: Job, timeout_s: float | None) -> Outcome:
    """One job with the same isolation, for a worker elsewhere (a Dask task)."""
    done: list[Outcome] = []
    run_jobs([job], 1, timeout_s, done.append)
    return done[0]
