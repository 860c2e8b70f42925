"""The analysis of one flight: the fits run in worker processes give exactly what they
give one by one, tied to the segmentation's own pulses."""

from __future__ import annotations

import os
import sys
import time

import pytest
from conftest import FIXTURES

from inspectfly_logs import parallel
from inspectfly_logs.analysis import analyze as analysis
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.config.vehicle import load_vehicle
from inspectfly_logs.io import choose_signals, open_log, read_flight


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the pool forks (Linux only)")
def test_parallel_fits_equal_sequential(monkeypatch):
    reader = open_log(FIXTURES / "wood_multi.csv")
    flight = read_flight(reader, choose_signals(reader, {}))
    vehicle = load_vehicle(FIXTURES / "wood_multi.vehicle.toml")
    monkeypatch.setenv("INSPECTFLY_JOBS", "1")
    one = analysis.analyze_flight(flight, vehicle, load_library())
    monkeypatch.setenv("INSPECTFLY_JOBS", "2")
    monkeypatch.setattr(parallel, "FORK_WORTH_S", 0.0)
    jobs: list[int] = []
    real = parallel.jobs_for
    monkeypatch.setattr(parallel, "jobs_for", lambda n, m: jobs.append(real(n, m)) or jobs[-1])
    two = analysis.analyze_flight(flight, vehicle, load_library())
    assert 2 in jobs  # the pulses after the first went to two workers
    assert len(one.pulses) == len(two.pulses) >= 4
    for a, b in zip(one.pulses, two.pulses):
        assert (a.t_onset, a.cor.value, a.k_contact.value, a.cor_surface.value) == \
            (b.t_onset, b.cor.value, b.k_contact.value, b.cor_surface.value)
    pulses = {id(p) for p in two.segmentation.pulses}
    assert all(id(p.pulse) in pulses for p in two.pulses)
    assert [[p.t_onset for p in imp] for imp in one.impacts] == [[p.t_onset for p in imp] for imp in two.impacts]
    assert two.surface.cor_surface.value == one.surface.cor_surface.value


def _pid(shared: float, item: int) -> tuple[int, int]:
    time.sleep(shared)
    return item, os.getpid()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the pool forks (Linux only)")
def test_pulses_go_to_workers_only_where_the_first_forecasts_the_work(monkeypatch):
    """The pool's start costs 0.1–0.15 s: cheap pulses stay here, however many; a
    validation flight's five pulses of 0.3 s each used one core of two (forked only
    from 16 pulses)."""
    monkeypatch.setenv("INSPECTFLY_JOBS", "2")
    cheap = parallel.fork_map(_pid, list(range(40)), 0.0, 2, probe=True)
    assert [i for i, _ in cheap] == list(range(40))
    assert {pid for _, pid in cheap} == {os.getpid()}
    costly = parallel.fork_map(_pid, list(range(4)), parallel.FORK_WORTH_S / 2, 2, probe=True)
    assert [i for i, _ in costly] == list(range(4))
    assert costly[0][1] == os.getpid()  # the probe, here
    assert {pid for _, pid in costly[1:]} - {os.getpid()}  # the rest in workers
