"""The actuator lag from the log's command and velocity (analysis/actuator.py)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from analysis_helpers import simulated

from inspectfly_logs.analysis.actuator import actuator_lag_from_log
from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library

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
