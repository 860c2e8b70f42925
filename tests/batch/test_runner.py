"""Each log in a child of its own: results, failures, timeouts and crashes."""

from __future__ import annotations

import os
import time
from pathlib import Path

from conftest import FIXTURES

from inspectfly_logs.batch import runner
from inspectfly_logs.batch.runner import Job, Outcome, run_jobs
from inspectfly_logs.options import AnalyzeOptions


def _job(log: Path, name: str | None = None) -> Job:
    return Job(log, name or log.name, AnalyzeOptions({}))


def _run(jobs: list[Job], n_jobs: int = 2, timeout_s: float | None = None) -> dict[str, Outcome]:
    got: list[Outcome] = []
    run_jobs(jobs, n_jobs, timeout_s, got.append)
    assert len(got) == len(jobs)
    return {o.name: o for o in got}


def test_each_log_gives_its_report_or_its_reason(tmp_path: Path) -> None:
    text = tmp_path / "notes.csv"
    text.write_bytes(b"\x00\x01 not a log")
    out = _run([_job(FIXTURES / "wood_bounce.mcap"), _job(text), _job(tmp_path / "gone.bag")])
    ok = out["wood_bounce.mcap"]
    assert ok.status == "ok" and ok.report["surface"]["material"] == "wood" and ok.time_s > 0
    assert out["notes.csv"].status == "failed" and out["notes.csv"].exit_code == 3
    assert "not a log" in out["notes.csv"].reason
    assert out["gone.bag"].exit_code == 2 and "no such file" in out["gone.bag"].reason


def test_an_unknown_error_fails_its_row_only(monkeypatch) -> None:
    def broken(log, opts):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(runner, "analyze_log", broken)  # the forked children inherit it
    out = _run([_job(FIXTURES / "wood_bounce.csv")], n_jobs=1)
    assert out["wood_bounce.csv"].reason == "internal error: ZeroDivisionError: a bug"


def test_a_log_past_its_timeout_is_killed(monkeypatch) -> None:
    real = runner.analyze_log

    def slow(log, opts):
        if log.suffix == ".bag":
            time.sleep(60)
        return real(log, opts)

    monkeypatch.setattr(runner, "analyze_log", slow)
    start = time.monotonic()
    out = _run([_job(FIXTURES / "wood_bounce.bag"), _job(FIXTURES / "wood_bounce.csv")], n_jobs=2, timeout_s=3.0)
    assert time.monotonic() - start < 20
    assert out["wood_bounce.bag"].status == "failed" and "timed out after 3 s" in out["wood_bounce.bag"].reason
    assert out["wood_bounce.csv"].status == "ok"


def test_a_worker_that_dies_fails_its_row(monkeypatch) -> None:
    def dies(log, opts):
        os._exit(9)

    monkeypatch.setattr(runner, "analyze_log", dies)
    out = _run([_job(FIXTURES / "wood_bounce.csv")], n_jobs=1)
    assert out["wood_bounce.csv"].reason == "the worker died (exit code 9)"


def test_run_one_gives_the_same_outcome_as_the_pool() -> None:
    job = _job(FIXTURES / "cardboard_bounce.csv")
    alone = runner.run_one(job, None)
    pooled = _run([job])[job.name]
    assert alone.report == pooled.report


def test_workers_are_retired_and_replaced(monkeypatch) -> None:
    monkeypatch.setattr(runner, "LOGS_PER_WORKER", 2)
    pids = []
    real = runner.analyze_job

    def tagged(job):
        out = real(job)
        out.reason = str(os.getpid())
        return out

    monkeypatch.setattr(runner, "analyze_job", tagged)
    got: list[Outcome] = []
    run_jobs([_job(FIXTURES / "wood_bounce.csv", f"log{k}") for k in range(5)], 1, None, got.append)
    pids = [o.reason for o in got]
    assert [o.status for o in got] == ["ok"] * 5
    assert pids[0] == pids[1] != pids[2] == pids[3] != pids[4]  # two logs a worker, then a fresh one
    assert all(o.worker_rss_mb and o.worker_rss_mb > 10 for o in got)
