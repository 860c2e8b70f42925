"""The actuator lag from the log's command and velocity (analysis/actuator.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from analysis_helpers import simulated

from inspectfly_logs.analysis.actuator import MISFIT_SIGMA_LN, LagEstimate, actuator_lag_from_log, combined_lag
from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.analysis.pulse_fit import ACTUATOR_LAG_SIGMA_LN
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.report.analysis import build_report

SPEC = {"surface": {"material": "wood"}, "flight": {"seed": 21},
        "vehicle": {"actuator_lag_s": 0.018},
        "controller": {"approaches": 2, "hits_per_approach": 2, "hover_between_s": 0.6}}


def _held_at_ten_ms(res):
    """The vehicle the analysis is told of: the defaults' 10 ms, not the flight's 18."""
    vehicle = res.scenario.vehicle
    return replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.010))


def test_the_log_tells_the_actuator_lag():
    """Held at the defaults' 10 ms, the pulse fits miss the thrust's share of Δv: the
    CoR moved by a few hundredths on the validation flights. The command, the force and
    the velocity over the flight tell the lag."""
    res = simulated(SPEC)
    an = analyze_flight(res.flight, _held_at_ten_ms(res), load_library(), vehicle_from_file=False)
    assert an.actuator_lag is not None
    assert an.actuator_lag.lag_s == pytest.approx(0.018, rel=0.15)
    assert an.model.actuator_lag == pytest.approx(0.018, rel=0.2)  # the prior's pull is small
    assert an.model.actuator_lag_sigma < 0.2  # against the defaults' 0.40
    for est, tp in zip(an.pulses, res.truth["pulses"]):
        assert est.cor.ci[0] <= tp["cor"] <= est.cor.ci[1]
        assert est.cor.value == pytest.approx(tp["cor"], abs=0.01)


def test_without_a_command_the_lag_stays_the_vehicles():
    res = simulated(SPEC)
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, _held_at_ten_ms(res), load_library(), vehicle_from_file=False)
    assert an.actuator_lag is None and an.model.actuator_lag == 0.010
    assert actuator_lag_from_log(None, res.flight.get("velocity"), an.segmentation, an.model, 0.0) is None


def _through_mcap(flight, path, lags: dict, types: dict):
    from inspectfly_logs.io import choose_signals, open_log, read_flight
    from inspectfly_logs.io.mcaplog import write_mcap

    write_mcap(flight, path, receive_lag_s=lags, seed=5, types=types)
    reader = open_log(path)
    return read_flight(reader, choose_signals(reader, {}))


def test_a_command_on_its_own_clock_is_moved_onto_the_forces(tmp_path):
    """A `Float64` command has only its receive time, 5 ms later than the force's here:
    the fits saw the thrust 5 ms late, a delay no τ_a makes up (the sweep's intervals
    held the truth 0.78–0.82 of the time in such logs). Its steps at the impacts, a
    controller tick after the force passed F_on, tell the offset."""
    res = simulated(SPEC)
    lags = {"force": (0.002, 0.0003), "velocity": (0.003, 0.0003), "position": (0.003, 0.0003),
            "state": (0.004, 0.0003), "command": (0.007, 0.0003)}
    flight = _through_mcap(res.flight, tmp_path / "late.mcap", lags, {"command": "Float64"})
    assert flight.source.own_clock == ["command", "state"]
    vehicle = res.scenario.vehicle
    an = analyze_flight(flight, vehicle, load_library())
    tick = 1.0 / vehicle.controller.rate_hz
    assert an.command_offset is not None and an.command_offset.impacts == len(res.truth["impacts"])
    assert an.command_offset.offset_s == pytest.approx(0.005, abs=0.6 * tick)
    assert any("moved onto it" in w for w in an.warnings)
    source = build_report(an, {}, "test")["source"]
    assert source["command_offset_s"] == pytest.approx(an.command_offset.offset_s, abs=1e-9)
    flight.source.own_clock = []  # as before: the receive times taken as the force's clock
    unmoved = analyze_flight(flight, vehicle, load_library())
    k_true = res.truth["surface"]["contact_stiffness_n_per_m"]
    es_true = res.truth["surface"]["cor_surface"]
    for p in an.pulses:
        assert p.k_contact.ci[0] <= k_true <= p.k_contact.ci[1]
        assert p.cor_surface.ci[0] <= es_true <= p.cor_surface.ci[1]
    err = {name: max(abs(p.k_contact.value / k_true - 1) for p in a.pulses) for name, a in
           (("moved", an), ("unmoved", unmoved))}
    assert err["moved"] < 0.5 * err["unmoved"]
    assert sum(not (p.k_contact.ci[0] <= k_true <= p.k_contact.ci[1]) for p in unmoved.pulses) >= 2


def test_a_command_on_the_forces_clock_stays_where_it_is(tmp_path):
    """Stamped, the command and the force share the stamps' clock: nothing is measured
    or moved, whatever the receive times."""
    res = simulated(SPEC)
    lags = {role: (0.002 + 0.001 * k, 0.0003) for k, role in
            enumerate(("force", "velocity", "position", "state", "command"))}
    flight = _through_mcap(res.flight, tmp_path / "stamped.mcap", lags, {"command": "WrenchStamped"})
    assert flight.source.own_clock == ["state"]
    an = analyze_flight(flight, res.scenario.vehicle, load_library())
    assert an.command_offset is None
    assert np.array_equal(an.flight.signals["command"].t_ns, flight.signals["command"].t_ns)


def test_the_logs_lag_carries_its_models_misfit():
    """The log's τ_a is off by more than its χ² curvature says (the velocity estimator is
    no pure delay): the misfit adds in quadrature, to a sharp curvature and to a wide one
    alike, in place of a floor that left wide ones as they were and sharp ones at 15%."""
    prior = (0.010, ACTUATOR_LAG_SIGMA_LN)
    for sigma in (0.01, 0.2):
        _, combined = combined_lag(*prior, LagEstimate(0.012, sigma, 1000))
        measured = math.hypot(sigma, MISFIT_SIGMA_LN)
        assert combined == pytest.approx((prior[1] ** -2 + measured**-2) ** -0.5, rel=1e-12)
    res = simulated(SPEC)
    an = analyze_flight(res.flight, _held_at_ten_ms(res), load_library(), vehicle_from_file=False)
    assert an.model.actuator_lag_sigma == pytest.approx(
        (ACTUATOR_LAG_SIGMA_LN**-2 + math.hypot(an.actuator_lag.sigma_ln, MISFIT_SIGMA_LN) ** -2) ** -0.5)
    assert an.model.actuator_lag_sigma < 0.13  # the 15% floor's gave 0.14
    assert abs(math.log(an.model.actuator_lag / 0.018)) < 2 * an.model.actuator_lag_sigma
