"""The analysis of one flight: the fits run in worker processes give exactly what they
give one by one, tied to the segmentation's own pulses."""

from __future__ import annotations

import sys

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
    monkeypatch.setattr(analysis, "PARALLEL_MIN_PULSES", 2)
    assert parallel.jobs_for(len(one.pulses), 2) == 2
    two = analysis.analyze_flight(flight, vehicle, load_library())
    assert len(one.pulses) == len(two.pulses) >= 4
    for a, b in zip(one.pulses, two.pulses):
        assert (a.t_onset, a.cor.value, a.k_contact.value, a.cor_surface.value) == \
            (b.t_onset, b.cor.value, b.k_contact.value, b.cor_surface.value)
    pulses = {id(p) for p in two.segmentation.pulses}
    assert all(id(p.pulse) in pulses for p in two.pulses)
    assert [[p.t_onset for p in imp] for imp in one.impacts] == [[p.t_onset for p in imp] for imp in two.impacts]
    assert two.surface.cor_surface.value == one.surface.cor_surface.value


def test_small_flights_stay_in_process(monkeypatch):
    monkeypatch.delenv("INSPECTFLY_JOBS", raising=False)
    assert parallel.jobs_for(analysis.PARALLEL_MIN_PULSES - 1, analysis.PARALLEL_MIN_PULSES) == 1


def test_a_long_flights_few_pulses_are_fitted_in_workers(monkeypatch):
    """A 30-minute outing's ten pulses, about 1 s of fitting each, went one by one below
    the pool's 16 (analyze 1.7× the bare MCAP iteration; in workers 2.2×)."""
    reader = open_log(FIXTURES / "wood_multi.csv")
    flight = read_flight(reader, choose_signals(reader, {}))
    vehicle = load_vehicle(FIXTURES / "wood_multi.vehicle.toml")
    asked: list[int] = []
    real = analysis.fork_map

    def recording(func, items, shared, min_items):
        asked.append(min_items)
        return real(func, items, shared, min_items)

    monkeypatch.setattr(analysis, "fork_map", recording)
    analysis.analyze_flight(flight, vehicle, load_library())
    assert asked and all(m == analysis.PARALLEL_MIN_PULSES for m in asked)  # a short flight: 16
    asked.clear()
    monkeypatch.setattr(analysis, "PARALLEL_MIN_SPAN_S", flight.source.duration_s)
    analysis.analyze_flight(flight, vehicle, load_library())
    assert asked and all(m == 2 for m in asked)
