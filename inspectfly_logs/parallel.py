"""Independent pieces of work (the pulses' fits, the impacts' figures) spread over
forked worker processes where they are worth it.

The workers inherit what they need by fork (nothing large is pickled on the way in);
only the results travel back. Where fork is not available, inside a daemon worker
(`inspectfly batch`'s), with `INSPECTFLY_JOBS=1` (a benchmark's pool sets it: a
`ProcessPoolExecutor`'s workers are not daemonic), with little to do, or where the
other cores were busy while the first item ran (two logs analysed at once on two
cores: forking there made each log 10% slower, measured), the work runs in this
process. Either way the BLAS runs single-threaded: the work is many small matrices,
and a threaded BLAS in two processes on two cores made the fits four times slower
(measured).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import Any

_SHARED: dict[str, Any] = {}

BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas() -> None:
    """One BLAS thread unless the user set one, for a process about to import numpy (the
    command, a benchmark): numpy's and scipy's OpenBLAS each start a thread pool at
    import, 0.2 s of CPU a run (a quarter of a short log's start-up, measured), and the
    fits outside `fork_map`'s limit ran their small matrices on two threads."""
    for var in BLAS_THREADS:
        os.environ.setdefault(var, "1")


CORE_IDLE_SHARE = 0.7  # a core counts as free where it was idle this share of the time


def jobs_for(n_items: int, min_items: int, cores: float | None = None) -> int:
    """`INSPECTFLY_JOBS` if set, else one a core (`cores` of them where known: this
    process's and the idle ones); one below `min_items` items."""
    import multiprocessing as mp

    env = os.environ.get("INSPECTFLY_JOBS", "").strip()
    want = int(env) if env.isdigit() else len(_usable_cores())
    if cores is not None:
        want = min(want, int(cores + 1.0 - CORE_IDLE_SHARE))
    if n_items < min_items or not sys.platform.startswith("linux") or mp.current_process().daemon:
        return 1
    return max(1, min(want, n_items))


def _usable_cores() -> set[int]:
    """The cores this process may run on (a container's or `taskset`'s, not the host's)."""
    if hasattr(os, "sched_getaffinity"):
        return set(os.sched_getaffinity(0))
    return set(range(os.cpu_count() or 1))


def cpu_ticks() -> tuple[int, int, int] | None:
    """The (idle, all) clock ticks so far of the cores this process may use, and their
    number, from Linux's /proc/stat; None elsewhere."""
    usable = _usable_cores()
    idle = total = cores = 0
    try:
        with open("/proc/stat") as stat:
            for line in stat:
                name, _, rest = line.partition(" ")
                if not (name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in usable):
                    continue
                ticks = [int(x) for x in rest.split()[:8]]  # user nice system idle iowait irq softirq steal
                idle, total, cores = idle + ticks[3] + ticks[4], total + sum(ticks), cores + 1
    except (OSError, ValueError, IndexError):
        return None
    return (idle, total, cores) if cores else None


def cores_free(before: tuple[int, int, int] | None, after: tuple[int, int, int] | None) -> float | None:
    """The cores that were idle between two `cpu_ticks`, plus the one this process ran
    on: the cores a pool could have had. None where the ticks do not say."""
    if before is None or after is None or after[1] - before[1] < 2:
        return None
    return 1.0 + after[2] * (after[0] - before[0]) / (after[1] - before[1])


def _run(batch: list[Any]) -> list[Any]:
    from threadpoolctl import threadpool_limits

    func, shared = _SHARED["func"], _SHARED["shared"]
    with threadpool_limits(1):
        return [func(shared, item) for item in batch]


FORK_WORTH_S = 0.3  # the work forecast for the workers that pays for starting them (0.1–0.15 s, measured)


def fork_map(func: Callable[[Any, Any], Any], items: list[Any], shared: Any, min_items: int,
             probe: bool = False) -> list[Any]:
    """`[func(shared, item) for item in items]`, in order, in worker processes when worth it.

    `probe` (for items whose cost is not known beforehand: a pulse's fits take 10 ms to
    3 s): in place of `min_items`, the first runs here, its CPU time measured, and the
    rest go to workers where it forecasts FORK_WORTH_S of work for them, as many as
    there were cores free while it ran. CPU time, not wall time: on a loaded machine a
    cheap item's wall time is mostly waiting, and forecast as work it forked forty
    items of a millisecond each (a test of this saw it with four processes on two
    cores). This thread's (the item runs in it, its BLAS held to one thread), not the
    process's, which counts other threads' too (a test runner's)."""
    cores = None
    if probe and len(items) >= 2:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            t0, ticks = time.thread_time(), cpu_ticks()
            first = func(shared, items[0])
            worth = (time.thread_time() - t0) * (len(items) - 1) >= FORK_WORTH_S
            cores = cores_free(ticks, cpu_ticks())
        items, done, min_items = items[1:], [first], 2 if worth else len(items)
    else:
        done = []
    jobs = jobs_for(len(items), min_items, cores)
    if jobs > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        n_batches = min(len(items), jobs * 4)
        batches = [items[k::n_batches] for k in range(n_batches)]  # interleaved: even loads
        _SHARED.update(func=func, shared=shared)
        try:
            with ProcessPoolExecutor(jobs, mp_context=mp.get_context("fork")) as pool:
                results = list(pool.map(_run, batches))
        except (OSError, RuntimeError):  # no processes to be had: in this process below
            results = None
        finally:
            _SHARED.clear()
        if results is not None:
            out: list[Any] = [None] * len(items)
            for k, batch_results in enumerate(results):
                out[k::n_batches] = batch_results
            return done + out
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return done + [func(shared, item) for item in items]
