"""The same batch on a Dask cluster (`pip install 'inspectfly[dask]'`).

Each log is one task: `runner.run_one`, which analyses the log in a child process of
the Dask worker, with the same timeout and isolation as a batch on one machine. The
logs are read where the workers run (a path they share with the client), and only the
outcome travels back. A worker that may not fork (a daemonic one) analyses in its own
process; the timeout then cannot stop it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..errors import UsageError
from .runner import Job, Outcome, run_one

LOCAL = "local"


def _client(scheduler: str, n_jobs: int) -> tuple[Any, Any]:
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler == LOCAL:
        # non-daemonic workers, so that each log runs in a child that a timeout can kill
        with dask.config.set({"distributed.worker.daemon": False}):
            cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=50)
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout="10s"), None
    except (OSError, TimeoutError) as exc:
        raise UsageError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None


def dask_runner(scheduler: str) -> Callable[[list[Job], int, float | None, Callable[[Outcome], None]], None]:
    """A runner with `runner.run_jobs`'s signature that sends the jobs to Dask; the
    arguments and the extra are checked here, before any log is read."""
    if scheduler != LOCAL and not scheduler.startswith(("tcp://", "tls://", "ws://", "wss://", "inproc://")):
        raise UsageError(f"--scheduler takes 'local' or a scheduler address (tcp://HOST:PORT), not {scheduler!r}")
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise UsageError("--scheduler needs Dask: pip install 'inspectfly[dask]'") from None

    def run(jobs: list[Job], n_jobs: int, timeout_s: float | None, on_outcome: Callable[[Outcome], None]) -> None:
        from dask.distributed import as_completed

        client, cluster = _client(scheduler, n_jobs)
        futures = []
        try:
            futures = [client.submit(run_one, job, timeout_s, key=f"inspectfly-{k}", pure=False)
                       for k, job in enumerate(jobs)]
            job_of = {f.key: job for f, job in zip(futures, jobs)}
            for future in as_completed(futures):
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker fails its log's row, not the batch
                    outcome = Outcome.failed(job_of[future.key], f"the Dask task failed: {type(exc).__name__}: "
                                             f"{exc}", 1, None)
                on_outcome(outcome)
        finally:
            if futures:
                client.cancel(futures)
            client.close()
            if cluster is not None:
                cluster.close()

    return run
