"""Simulate a small flight and analyse it in memory (no files)."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from inspectfly_logs.analysis.analyze import Analysis, analyze_flight
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.sim import scenario_from_dict, simulate

# Flights of the accuracy sweep (benchmarks/accuracy.py, seed 2026), by number, as drawn
# before it drew the impact window (the controller's default 30 ms); "-drawn" ones as
# `--drawn-impact-window` draws them.
SWEEP_FLIGHTS = json.loads((Path(__file__).parent / "analysis" / "sweep_flights.json").read_text())


def foam_250(seed: int) -> dict:
    """Foam at a 250 Hz force sensor (200 Hz velocity): a 100 ms pulse, three impact windows long."""
    return {"surface": {"material": "foam"}, "flight": {"seed": seed},
            "sensors": {"force_rate_hz": 250.0, "velocity_rate_hz": 200.0}}


def simulated(spec: dict):
    return simulate(scenario_from_dict(spec))


def truth_pulse(res, t_onset: float) -> dict:
    """The simulated truth's pulse nearest an onset."""
    return min(res.truth["pulses"], key=lambda p: abs(p["t_onset"] - t_onset))


def user_vehicle(res):
    """The vehicle a user without a vehicle file gives (as `score.py` runs it): the
    simulated flight's mass and tool spring, all else the defaults'."""
    from inspectfly_logs.config.params import Vehicle
    from inspectfly_logs.config.vehicle import with_flags

    v = res.scenario.vehicle.vehicle
    return with_flags(Vehicle(), v.mass_kg, v.tool_stiffness_n_per_m)


@lru_cache(maxsize=32)
def _cached(key: str):
    spec = json.loads(key)
    res = simulated(spec)
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    return res, an


def sim_and_analyze(spec: dict) -> tuple[object, Analysis]:
    return _cached(json.dumps(spec, sort_keys=True))
