"""Independent pieces of work (the pulses' fits, the impacts' figures) spread over
forked worker processes where they are worth it.

The workers inherit what they need by fork (nothing large is pickled on the way in);
only the results travel back. Where fork is not available, inside a daemon worker
(`inspectfly batch`'s), with `INSPECTFLY_JOBS=1` (a benchmark's pool sets it: a
`ProcessPoolExecutor`'s workers are not daemonic), or with little to do, the work runs
in this process. Either way the
BLAS runs single-threaded: the work is many small matrices, and a threaded BLAS in
two processes on two cores made the fits four times slower (measured).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import Any

_SHARED: dict[str, Any] = {}


def jobs_for(n_items: int, min_items: int) -> int:
    """`INSPECTFLY_JOBS` if set, else one a core; one below `min_items` items."""
    import multiprocessing as mp

    env = os.environ.get("INSPECTFLY_JOBS", "").strip()
    want = int(env) if env.isdigit() else (os.cpu_count() or 1)
    if n_items < min_items or not sys.platform.startswith("linux") or mp.current_process().daemon:
        return 1
    return max(1, min(want, n_items))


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
    3 s): in place of `min_items`, the first runs here, timed, and the rest go to workers
    where it forecasts FORK_WORTH_S of work for them."""
    if probe and len(items) >= 2:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            t0 = time.perf_counter()
            first = func(shared, items[0])
            worth = (time.perf_counter() - t0) * (len(items) - 1) >= FORK_WORTH_S
        return [first, *fork_map(func, items[1:], shared, 2 if worth else len(items))]
    jobs = jobs_for(len(items), min_items)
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
            return out
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return [func(shared, item) for item in items]
