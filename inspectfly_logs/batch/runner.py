"""Each log of a batch analysed as `analyze` would, in worker processes the batch
forks and watches.

A worker is forked from the batch (so it inherits the imported package), analyses one
log at a time, and is replaced when it must be: a log past its timeout kills it, a
crash fails that log's row only, and after `LOGS_PER_WORKER` logs, or once it has grown
past `WORKER_RSS_LIMIT_MB` (a long log), it is retired, so memory goes back to the
system and never grows with the batch. A worker lives for
many logs because a fresh process is slower at its first log (measured: a forked
child per log took 0.33 s a log where a long-lived one took 0.20 s). Ctrl-C is the
parent's alone (the workers ignore SIGINT). No threads: the parent waits on the
workers' pipes with `multiprocessing.connection.wait`; the workers' BLAS runs
single-threaded (two threaded BLAS on two cores slowed each other).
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
from ..options import AnalyzeOptions
from ..pipeline import analyze_log
from ..report.analysis import Report, build_report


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
    report: Report | None = None
    rrd_part: str | None = None
    resumed: bool = False
    worker_rss_mb: float | None = None  # the worker's size after this log: when to retire it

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


LOGS_PER_WORKER = 200  # then the worker is retired and a fresh one forked
WORKER_RSS_LIMIT_MB = 1024.0  # a worker grown past this after a log (a long one) is retired too


def _rss_mb() -> float | None:
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def _serve(conn: Connection) -> None:
    """A worker: jobs in, outcomes out, until told to stop (None) or the pipe closes."""
    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # a library's chatter must not break the parent's table or progress bar
    os.dup2(devnull, 2)
    with threadpool_limits(1):
        while True:
            try:
                job = conn.recv()
            except (EOFError, OSError):
                return
            if job is None:
                return
            outcome = analyze_job(job)
            outcome.worker_rss_mb = _rss_mb()
            conn.send(outcome)


class _Worker:
    def __init__(self, ctx: Any, number: int) -> None:
        self.conn, theirs = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_serve, args=(theirs,), daemon=True, name=f"inspectfly worker {number}")
        self.proc.start()
        theirs.close()
        self.job: Job | None = None
        self.started = 0.0
        self.done = 0

    def give(self, job: Job) -> None:
        self.conn.send(job)
        self.job, self.started = job, time.monotonic()

    def receive(self) -> Outcome:
        """The outcome of its job, or a failed one if the worker died on it."""
        job, self.job = self.job, None
        assert job is not None
        try:
            outcome = self.conn.recv()
        except (EOFError, OSError):
            self.kill()
            code = self.proc.exitcode
            how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            return Outcome.failed(job, f"the worker died ({how})", 1, time.monotonic() - self.started)
        self.done += 1
        return outcome

    def retire(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass
        self.proc.join(timeout=5)
        self.kill()

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join()
        self.conn.close()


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
    """Run the jobs `n_jobs` at a time in workers; `on_outcome` gets each result as it
    arrives, in the parent. An exception (Ctrl-C) kills the workers."""
    if not can_fork_children():
        for job in jobs:
            on_outcome(analyze_job(job))
        return
    preload()
    pool = _Pool(mp.get_context("fork"), n_jobs)
    with _InterruptGuard() as guard:
        try:
            pool.run(deque(jobs), timeout_s, on_outcome, guard)
        finally:
            pool.close()


class _Pool:
    def __init__(self, ctx: Any, size: int) -> None:
        self.ctx, self.size = ctx, size
        self.workers: list[_Worker] = []
        self.forked = 0

    def _fresh(self) -> _Worker:
        self.forked += 1
        worker = _Worker(self.ctx, self.forked)
        self.workers.append(worker)
        return worker

    def _drop(self, worker: _Worker, retire: bool = False) -> None:
        self.workers.remove(worker)
        worker.retire() if retire else worker.kill()

    def _assign(self, pending: deque[Job]) -> None:
        while pending:
            idle = [w for w in self.workers if w.job is None]
            if not idle and len(self.workers) >= self.size:
                return
            worker = idle[0] if idle else self._fresh()
            job = pending.popleft()
            try:
                worker.give(job)
            except OSError:  # it died while idle: a fresh one takes the job
                self._drop(worker)
                pending.appendleft(job)

    def run(self, pending: deque[Job], timeout_s: float | None, on_outcome: Callable[[Outcome], None],
            guard: _InterruptGuard) -> None:
        self.timeout_s, self.on_outcome = timeout_s, on_outcome
        while pending or any(w.job is not None for w in self.workers):
            guard.check()
            self._assign(pending)
            busy = [w for w in self.workers if w.job is not None]
            wait_s = None
            if self.timeout_s is not None:
                wait_s = max(0.0, min(w.started for w in busy) + self.timeout_s - time.monotonic())
            wake = [guard.read_fd] if guard.read_fd >= 0 else []
            ready = wait([*(w.conn for w in busy), *wake], timeout=wait_s)
            if any(r in wake for r in ready):
                guard.check()
            for worker in busy:
                if worker.conn in ready:
                    outcome = worker.receive()
                    alive = worker.proc.is_alive()
                    grown = (outcome.worker_rss_mb or 0.0) > WORKER_RSS_LIMIT_MB
                    if not alive or grown or worker.done >= LOGS_PER_WORKER:
                        self._drop(worker, retire=alive)
                    self.on_outcome(outcome)
                elif self.timeout_s is not None and time.monotonic() - worker.started >= self.timeout_s:
                    job, took = worker.job, time.monotonic() - worker.started
                    self._drop(worker)
                    assert job is not None
                    self.on_outcome(Outcome.failed(job, f"timed out after {self.timeout_s:g} s", 1, took))

    def close(self) -> None:
        for worker in list(self.workers):
            self._drop(worker, retire=worker.job is None)


_LOCAL = threading.local()  # a Dask worker thread's own pool, kept from one task to the next


def run_one(job: Job, timeout_s: float | None) -> Outcome:
    """One job with the same isolation, for a worker elsewhere (a Dask task). The pool
    stays for the thread's next task, so its worker lives for many logs too."""
    if not can_fork_children():
        return analyze_job(job)
    pool = getattr(_LOCAL, "pool", None)
    if pool is None:
        preload()
        pool = _LOCAL.pool = _Pool(mp.get_context("fork"), 1)
    done: list[Outcome] = []
    with _InterruptGuard() as guard:
        pool.run(deque([job]), timeout_s, done.append, guard)
    return done[0]
