"""Simulate a small flight and analyse it in memory (no files)."""

from __future__ import annotations

from functools import lru_cache

from inspectfly_logs.analysis.analyze import Analysis, analyze_flight
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.sim import scenario_from_dict, simulate


def simulated(spec: dict):
    return simulate(scenario_from_dict(spec))


@lru_cache(maxsize=32)
def _cached(key: str):
    import json

    spec = json.loads(key)
    res = simulated(spec)
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    return res, an


def sim_and_analyze(spec: dict) -> tuple[object, Analysis]:
    import json

    return _cached(json.dumps(spec, sort_keys=True))
