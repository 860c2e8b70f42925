"""The benchmarks' own rules (benchmarks/), where a sweep's table rests on them."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

from inspectfly_logs.parallel import BLAS_THREADS


@pytest.fixture
def accuracy():
    """benchmarks/accuracy.py as a module, the BLAS settings it makes at import undone."""
    before = {var: os.environ.get(var) for var in BLAS_THREADS}
    spec = importlib.util.spec_from_file_location("accuracy", Path(__file__).parents[1] / "benchmarks" / "accuracy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for var, value in before.items():
        if value is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = value
    return module


def test_a_coverage_is_marked_out_of_the_band_only_beyond_chance(accuracy):
    """29 of 29 inside (the validation's K_e) is what intervals holding the truth 97% of
    the time give 41% of the time: not a mark. 17 of 23 is not chance under 90%."""
    mark = accuracy.coverage_mark
    assert mark(29, 29) == mark(57, 57) == mark(950, 1000) == mark(26, 29) == ""
    assert mark(130, 130) == mark(990, 1000) == " ↑"
    assert mark(17, 23) == mark(880, 1000) == " ↓"
    assert mark(0, 0) == ""
    rows = [{"ci": (0.0, 1.0), "true": 0.5}] * 130
    assert accuracy._coverage(rows, "est", "ci", "true") == "1.000 (n=130) ↑"


def test_a_sweep_flight_without_a_vehicle_file_gets_the_defaults_as_a_user_does(accuracy):
    """Without a vehicle file the analysis knows the mass and the tool spring (the flags
    score.py gives), not the flight's controller: its F_on, T_imp and F_d are the
    defaults'. Before 5e7ff22 the sweep gave the flight's own, drawn ones."""
    from types import SimpleNamespace

    from inspectfly_logs.config.params import Vehicle
    from inspectfly_logs.sim import scenario_from_dict

    spec = accuracy.draw_scenario(7, 2026, drawn_window=True)
    scenario = scenario_from_dict(spec)
    kind = {"command": True, "receive_lag": False, "lag_known": False}
    res = SimpleNamespace(flight=SimpleNamespace(signals={}), scenario=scenario)
    _, vehicle = accuracy.delivered(res, kind, 7)
    defaults = Vehicle()
    assert vehicle.vehicle.mass_kg == spec["vehicle"]["mass_kg"]
    assert vehicle.vehicle.tool_stiffness_n_per_m == spec["vehicle"]["tool_stiffness_n_per_m"]
    assert vehicle.vehicle.actuator_lag_s == defaults.vehicle.actuator_lag_s
    for name in ("force_on_n", "impact_window_s", "desired_force_n"):
        assert getattr(vehicle.controller, name) == getattr(defaults.controller, name) != getattr(
            scenario.vehicle.controller, name)
    assert vehicle.source == "flags"


def test_a_sweep_flight_flies_a_rigs_gains_the_defaults_do_not_know(accuracy, monkeypatch):
    """Each flight's controller gains are a rig's tuning (within a factor of two of the
    reference's), flown by the simulator, in the vehicle file where there is one, and
    not in the defaults a flight without one is analysed with. Before, every flight
    flew the reference's gains, so the defaults' ±100% on them could never miss."""
    from types import SimpleNamespace

    from inspectfly_logs.config.params import ControllerParams
    from inspectfly_logs.sim import scenario_from_dict

    ref = ControllerParams()
    drawn = {name: [] for name in ("kp_velocity", "kp_force", "ki_force")}
    for i in range(40):
        spec = accuracy.draw_scenario(i, 2026)
        scenario = scenario_from_dict(spec)
        for name, values in drawn.items():
            value = getattr(scenario.vehicle.controller, name)
            assert 0.5 <= value / getattr(ref, name) <= 2.0
            values.append(value / getattr(ref, name))
        res = SimpleNamespace(flight=SimpleNamespace(signals={}), scenario=scenario)
        _, defaults = accuracy.delivered(res, {"command": True, "receive_lag": False, "lag_known": False}, i)
        assert defaults.controller.kp_force == ref.kp_force
    for values in drawn.values():  # spread over the range, not one value
        assert min(values) < 0.7 and max(values) > 1.4
    # their own random stream: the flights' other draws are as without them
    spec = accuracy.draw_scenario(3, 2026)
    for name in drawn:
        del spec["controller"][name]
    monkeypatch.setattr(accuracy, "draw_gains", lambda i, seed: {})
    assert spec == accuracy.draw_scenario(3, 2026)


def test_a_sweep_flights_vehicle_file_states_the_lag_as_a_specification_would(accuracy):
    """A rig's vehicle file states its actuator lag to the ±15% the analysis trusts a
    file's lag to, not as the flight flew it: given the flight's own, a file's share of
    an interval could never miss. The controller's settings are the flight's (a config's)."""
    import math
    from types import SimpleNamespace

    from inspectfly_logs.sim import scenario_from_dict

    kind = {"command": True, "receive_lag": False, "lag_known": True}
    off = []
    for i in range(120):
        scenario = scenario_from_dict(accuracy.draw_scenario(i, 2026))
        res = SimpleNamespace(flight=SimpleNamespace(signals={}), scenario=scenario)
        _, told = accuracy.delivered(res, kind, i)
        flown = scenario.vehicle
        off.append(math.log(told.vehicle.actuator_lag_s / flown.vehicle.actuator_lag_s))
        assert told.controller == flown.controller and told.given == flown.given
        assert told.vehicle.mass_kg == flown.vehicle.mass_kg
    assert 0.11 < float(np.std(off)) < 0.19 and abs(float(np.mean(off))) < 0.05


def test_a_sweep_flight_reaches_the_analysis_alike_through_a_bag_and_an_mcap(accuracy):
    """A quarter of the sweep's flights with receive times go through a ROS 1 bag and a
    quarter through a ROS 2 bag: each reader, its fast path and the clock alignment
    deliver the flight its MCAP does (an Odometry velocity, the command a wrench here)."""
    from inspectfly_logs.sim import scenario_from_dict, simulate

    spec = accuracy.draw_scenario(7, 2026)
    spec["flight"]["max_duration_s"] = 4.0
    res = simulate(scenario_from_dict(spec))
    kind = {**accuracy.draw_kind(7, 2026), "command": True, "lag_known": True}
    kind["types"] = {"force": "WrenchStamped", "velocity": "Odometry", "command": "WrenchStamped"}
    assert kind["receive_lag"] and set(accuracy.CONTAINERS) == {"mcap", "ros1", "sqlite3"}
    flights = {c: accuracy.delivered(res, {**kind, "container": c}, 7)[0] for c in accuracy.CONTAINERS}
    mcap = flights.pop("mcap")
    assert len(mcap.signals["force"]) > 1000 and mcap.source.stamp_aligned
    for container, flight in flights.items():
        assert set(flight.signals) == set(mcap.signals), container
        for role, signal in mcap.signals.items():
            np.testing.assert_array_equal(flight.signals[role].t_ns, signal.t_ns, err_msg=f"{container} {role}")
            np.testing.assert_array_equal(flight.signals[role].values, signal.values, err_msg=f"{container} {role}")
        assert flight.source.stamp_aligned == mcap.source.stamp_aligned
        assert flight.source.warnings == mcap.source.warnings
    assert not any("frame" in w for w in mcap.source.warnings)  # Odometry's twist: its child's (the body's)


@pytest.mark.parametrize("name", ["wood_bounce.mcap", "wood_bounce.bag", "wood_bounce_ros2"])
def test_the_fuzzers_message_damage_writes_a_whole_container(tmp_path, name):
    """benchmarks/fuzz.py's damage to a log's messages: the container reads back whole,
    with the messages as damaged (cut payloads, a topic gone, a topic of another type)."""
    import random
    import shutil

    spec = importlib.util.spec_from_file_location("fuzz", Path(__file__).parents[1] / "benchmarks" / "fuzz.py")
    fuzz = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fuzz)
    source = fuzz.FIXTURES / name
    original = fuzz._read_messages(source)
    for how in ("payload_cut", "drop_topic", "retype"):
        log = tmp_path / how / name
        log.parent.mkdir()
        (shutil.copytree if source.is_dir() else shutil.copy)(source, log)
        fuzz._damage_messages(random.Random(3), log, how)
        back = fuzz._read_messages(log)
        if how == "payload_cut":
            assert len(back) == len(original)
            assert sum(len(b[3]) < len(o[3]) for b, o in zip(back, original)) >= 1
        elif how == "drop_topic":
            assert 0 < len(back) < len(original) and len({m[0] for m in back}) == len({m[0] for m in original}) - 1
        else:
            assert {(m[0], m[1]) for m in back} != {(m[0], m[1]) for m in original}


def test_the_fuzzer_finds_a_crash_and_passes_the_fixtures(tmp_path, monkeypatch):
    """benchmarks/fuzz.py: a damaged copy that makes the CLI fail the contract is a
    failure, kept with what failed; the shipped CLI passes a few runs."""
    import subprocess

    spec = importlib.util.spec_from_file_location("fuzz", Path(__file__).parents[1] / "benchmarks" / "fuzz.py")
    fuzz = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fuzz)
    sources = [fuzz.FIXTURES / name for name in fuzz.LOGS]
    for run in range(3):
        result = fuzz._one((run, 7, tmp_path, sources))
        assert result["problems"] == [], result
    real = subprocess.run

    def crashing(argv, **kwargs):  # the CLI as it was before a fix: an internal error
        done = real(argv, **kwargs)
        return subprocess.CompletedProcess(argv, 1, done.stdout, "inspectfly: internal error: MemoryError\n")

    monkeypatch.setattr(fuzz.subprocess, "run", crashing)
    result = fuzz._one((0, 7, tmp_path, sources))
    assert "exit 1" in result["problems"] and "traceback / internal error" in result["problems"]
    assert any((tmp_path / d.name / "FAILED.txt").is_file() for d in tmp_path.iterdir())

    def hanging(argv, **kwargs):  # a run that never answers (a damaged time once asked for minutes of search)
        raise subprocess.TimeoutExpired(argv, kwargs["timeout"])

    monkeypatch.setattr(fuzz.subprocess, "run", hanging)
    result = fuzz._one((1, 7, tmp_path, sources))  # a failure kept, not the fuzzer's own crash
    assert "exit -9" in result["problems"] and result["said"] == f"no answer in {fuzz.RUN_TIMEOUT_S} s"
