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
    monkeypatch.setattr(parallel, "cpu_ticks", _machine(idle=0.5))  # the other core free
    jobs: list[int] = []
    real = parallel.jobs_for
    monkeypatch.setattr(parallel, "jobs_for", lambda n, m, c: jobs.append(real(n, m, c)) or jobs[-1])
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


def _machine(idle: float):
    """`parallel.cpu_ticks` of a two-core machine idle this share of the time."""
    calls = iter(range(1_000_000))

    def ticks() -> tuple[int, int, int]:
        k = next(calls)
        return int(100 * idle * k), 100 * k, 2

    return ticks


def _pid(shared: float, item: int) -> tuple[int, int]:
    """An item that works (burns CPU) for `shared` s, and says where it ran."""
    end = time.thread_time() + shared
    while time.thread_time() < end:
        pass
    return item, os.getpid()


def _waits(shared: float, item: int) -> tuple[int, int]:
    """An item that waits `shared` s (asleep, no CPU), and says where it ran."""
    time.sleep(shared)
    return item, os.getpid()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the pool forks (Linux only)")
def test_pulses_go_to_workers_only_where_the_first_forecasts_the_work(monkeypatch):
    """The pool's start costs 0.1–0.15 s: cheap pulses stay here, however many; a
    validation flight's five pulses of 0.3 s each used one core of two (forked only
    from 16 pulses)."""
    monkeypatch.setenv("INSPECTFLY_JOBS", "2")
    monkeypatch.setattr(parallel, "cpu_ticks", _machine(idle=0.5))
    cheap = parallel.fork_map(_pid, list(range(40)), 0.0, 2, probe=True)
    assert [i for i, _ in cheap] == list(range(40))
    assert {pid for _, pid in cheap} == {os.getpid()}
    # waiting is not work: the first's 10 ms asleep (a loaded machine's wall time) forecast none
    waiting = parallel.fork_map(_waits, list(range(40)), 0.01, 2, probe=True)
    assert {pid for _, pid in waiting} == {os.getpid()}
    costly = parallel.fork_map(_pid, list(range(4)), parallel.FORK_WORTH_S / 2, 2, probe=True)
    assert [i for i, _ in costly] == list(range(4))
    assert costly[0][1] == os.getpid()  # the probe, here
    assert {pid for _, pid in costly[1:]} - {os.getpid()}  # the rest in workers


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the pool forks (Linux only)")
def test_pulses_stay_here_where_the_other_cores_were_busy_during_the_first(monkeypatch):
    """Two logs analysed at once on two cores: a pool there only adds its start-up."""
    monkeypatch.setenv("INSPECTFLY_JOBS", "2")
    work = parallel.FORK_WORTH_S / 2
    monkeypatch.setattr(parallel, "cpu_ticks", _machine(idle=0.1))  # this process's core aside, 0.2 free
    busy = parallel.fork_map(_pid, list(range(4)), work, 2, probe=True)
    assert [i for i, _ in busy] == list(range(4))
    assert {pid for _, pid in busy} == {os.getpid()}
    monkeypatch.setattr(parallel, "cpu_ticks", _machine(idle=0.4))  # 0.8 of the other core free
    assert {pid for _, pid in parallel.fork_map(_pid, list(range(4)), work, 2, probe=True)[1:]} - {os.getpid()}


def test_the_free_cores_are_the_idle_ticks_share_plus_this_process():
    assert parallel.cores_free((100, 400, 2), (150, 600, 2)) == pytest.approx(1.5)
    assert parallel.cores_free((100, 400, 4), (100, 800, 4)) == pytest.approx(1.0)
    assert parallel.cores_free(None, (100, 800, 4)) is None
    assert parallel.cores_free((100, 400, 2), (100, 401, 2)) is None  # too few ticks to tell
    real = parallel.cpu_ticks()
    if sys.platform.startswith("linux"):
        assert real is not None and real[0] <= real[1] and real[2] >= 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/stat is Linux's")
def test_the_cores_counted_are_the_ones_this_process_may_use(monkeypatch):
    """In a container or under `taskset`, the host's other cores are neither free for a
    pool nor its jobs."""
    monkeypatch.delenv("INSPECTFLY_JOBS", raising=False)
    monkeypatch.setattr(parallel, "_usable_cores", lambda: {0})
    ticks = parallel.cpu_ticks()
    assert ticks is not None and ticks[2] == 1
    assert parallel.jobs_for(10, 2) == 1


def test_a_vehicle_file_is_trusted_only_for_the_values_it_sets():
    """A file of the mass and the tool spring does not give τ_a or the contact law: held
    to the defaults' 10 ms and 2 N at a file's ±15%, a flight with another controller's
    were fitted to the wrong ones. A scenario (the simulator's, or the file `sim`
    writes) sets them all."""
    from inspectfly_logs.analysis.pulse_fit import (
        ACTUATOR_LAG_SIGMA_LN,
        ACTUATOR_LAG_SIGMA_LN_FILE,
        FORCE_GAIN_SIGMA_FILE,
    )
    from inspectfly_logs.config.params import vehicle_from_dict
    from inspectfly_logs.sim import scenario_from_dict

    partial = vehicle_from_dict({"vehicle": {"mass_kg": 2.5, "tool_stiffness_n_per_m": 6e4}}, source="v.toml")
    vm = analysis.vehicle_model(partial, from_file=True)
    assert vm.actuator_lag_sigma == ACTUATOR_LAG_SIGMA_LN
    assert vm.desired_force_sigma == pytest.approx(vm.desired_force)  # ±100%: the defaults'
    lag_and_fd = vehicle_from_dict({"vehicle": {"actuator_lag_s": 0.012}, "controller": {"desired_force_n": 3.0}},
                                   source="v.toml", base=partial)
    vm = analysis.vehicle_model(lag_and_fd, from_file=True)
    assert vm.actuator_lag_sigma == ACTUATOR_LAG_SIGMA_LN_FILE
    assert vm.desired_force_sigma == pytest.approx(FORCE_GAIN_SIGMA_FILE * 3.0)
    assert vm.force_gains_sigma == pytest.approx(vm.force_gains)  # the gains still the defaults'
    scenario = scenario_from_dict({"surface": {"material": "wood"}}).vehicle
    vm = analysis.vehicle_model(scenario, from_file=True)
    assert vm.actuator_lag_sigma == ACTUATOR_LAG_SIGMA_LN_FILE
    assert vm.force_gains_sigma == pytest.approx([FORCE_GAIN_SIGMA_FILE * g for g in vm.force_gains])


@pytest.mark.parametrize("broken, says", [("state code", "codes outside"), ("backwards force", "go backwards")])
def test_a_flight_built_in_memory_that_no_reader_would_give_is_refused_in_one_line(broken, says):
    from dataclasses import replace

    import numpy as np

    from inspectfly_logs.flight import Signal

    reader = open_log(FIXTURES / "wood_multi.csv")
    flight = read_flight(reader, choose_signals(reader, {}))
    role = {"state code": "state", "backwards force": "force"}[broken]
    s = flight.get(role)
    assert s is not None
    values, t_ns = s.values.astype(np.float64), s.t_ns.copy()
    if broken == "state code":
        values[len(values) // 2] = 7
    else:
        t_ns[10], t_ns[11] = t_ns[11], t_ns[10]
    bad = replace(flight, signals={**flight.signals, role: Signal(t_ns, values, s.unit, s.selector)})
    with pytest.raises(ValueError, match=says):
        analysis.analyze_flight(bad, load_vehicle(FIXTURES / "wood_multi.vehicle.toml"), load_library())


def test_non_finite_samples_in_memory_are_dropped_as_a_reader_drops_them(capfd):
    """An all-NaN velocity is no velocity: said once, and no solver's complaint on stderr."""
    from dataclasses import replace

    import numpy as np

    from inspectfly_logs.flight import Signal

    reader = open_log(FIXTURES / "wood_multi.csv")
    flight = read_flight(reader, choose_signals(reader, {}))
    s = flight.get("velocity")
    assert s is not None
    nan = Signal(s.t_ns, np.full(len(s), np.nan), s.unit, s.selector)
    an = analysis.analyze_flight(replace(flight, signals={**flight.signals, "velocity": nan}),
                                 load_vehicle(FIXTURES / "wood_multi.vehicle.toml"), load_library())
    assert f"{len(s)} non-finite velocity samples were dropped" in an.warnings
    assert any(w.startswith("no velocity signal") for w in an.warnings)
    assert an.pulses and all(p.cor.value is None and p.cor.reason == "no velocity signal" for p in an.pulses)
    assert all(p.k_contact.value is not None for p in an.pulses)  # the force alone still tells K_t
    assert "DLASCL" not in capfd.readouterr().err
