"""Replay against the log (true and wrong gains), what-if flights, saturation."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from analysis_helpers import sim_and_analyze, simulated
from conftest import FIXTURES

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.config.params import vehicle_from_dict
from inspectfly_logs.replay.replay import replay, what_if


@pytest.mark.parametrize("spec", [
    {"surface": {"material": "wood"}, "flight": {"seed": 21}},
    {"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}},
    {"surface": {"material": "drywall"}, "flight": {"seed": 2},
     "sensors": {"force_rate_hz": 733, "velocity_rate_hz": 87}},
])
def test_replay_with_the_true_gains_agrees(spec):
    res, an = sim_and_analyze(spec)
    rp = replay(res.flight, res.scenario.vehicle)
    ag = rp.agreement
    assert ag["state_agreement"] >= 0.995
    assert ag["command_rms_fraction_of_range"] <= 0.02
    assert ag["first_state_divergence"] is None


def test_replay_with_wrong_gains_finds_the_divergence_where_it_is():
    res, _ = sim_and_analyze({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    truth = res.truth
    approach_start = next(p["t_start"] for p in truth["phases"] if p["state"] == "approach")
    impact_start = next(p["t_start"] for p in truth["phases"] if p["state"] == "impact")
    # A different velocity gain: the command parts at the first approach tick.
    wrong = vehicle_from_dict({"controller": {"kp_velocity": 12.0}}, "test", base=res.scenario.vehicle)
    rp = replay(res.flight, wrong)
    d = rp.agreement["first_command_divergence"]
    assert d["state"] == "approach" and d["t"] == pytest.approx(approach_start, abs=0.005)
    # A higher force threshold: the replay misses the impact the logged controller entered.
    wrong = vehicle_from_dict({"controller": {"force_on_n": 200.0, "force_off_n": 0.4}}, "test",
                              base=res.scenario.vehicle)
    rp = replay(res.flight, wrong)
    d = rp.agreement["first_state_divergence"]
    assert d["logged"] == "impact" and d["replayed"] == "approach"
    assert d["t"] == pytest.approx(impact_start, abs=0.005)
    assert rp.agreement["state_agreement"] < 0.995


def test_what_if_without_overrides_reproduces_the_flight():
    res, an = sim_and_analyze({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    wi = what_if(res.flight, an, {}, load_library()).report
    assert wi["simulated"]["bounces"] == wi["logged"]["bounces"]
    assert wi["simulated"]["peak_force_n"] == pytest.approx(wi["logged"]["peak_force_n"], rel=0.1)
    val = wi["validation"]
    assert val["force_rms_difference_n"] < 0.2 * val["peak_force_log_n"]


def test_a_velocity_that_leads_the_force_is_flown_without_a_lag():
    """A stamped velocity beside a force in receive time leads the force's clock: the
    log's velocity lag comes out below zero, which the simulator cannot fly (the
    what-if exited with a usage error on one of our benchmark's flights)."""
    from inspectfly_logs.replay.replay import scenario_like

    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    for p in an.pulses:
        p.checks["velocity_lag_s"] = -0.0004
    assert scenario_like(res.flight, an, {})["sensors"]["velocity_lag_s"] == 0.0
    wi = what_if(res.flight, an, {}, load_library()).report
    assert wi["simulated"]["bounces"] == wi["logged"]["bounces"]


def test_what_if_a_higher_impact_gain_holds_the_contact():
    # A soft surface, a long impact window and a low impact gain: the tool bounces off.
    spec = {"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 1},
            "controller": {"impact_gain": 0.2, "hits_per_approach": 1, "contact_time_s": 1.0,
                           "impact_window_s": 0.08, "expected_cor": 0.34}}
    res, an = sim_and_analyze(spec)
    assert not an.contacts
    wi = what_if(res.flight, an, {"controller": {"impact_gain": 1.0}}, load_library()).report
    assert wi["logged"]["contact"] is False
    assert wi["simulated"]["contact"] is True


def test_saturation_is_flagged():
    res, _ = sim_and_analyze({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    weak = res.scenario.vehicle
    weak = replace(weak, allocation=replace(weak.allocation, max_rotor_speed_rad_s=500.0))
    rp = replay(res.flight, weak)
    assert rp.saturation["saturated"] and rp.saturation["max_rotor_speed_fraction"] > 1.0
    assert np.isfinite(rp.saturation["t_max"])


def test_replay_cli_json_and_out(cli, tmp_path):
    out = tmp_path / "rp"
    result = cli("replay", str(FIXTURES / "wood_bounce.csv"), "--format", "json", "--out", str(out))
    assert result.returncode == 0, result.stderr
    rep = json.loads(result.stdout)
    assert {"schema_version", "source", "vehicle", "ticks", "states", "command", "agreement", "saturation",
            "what_if", "warnings"} <= set(rep)
    assert rep["agreement"]["state_agreement"] == 1.0
    assert sorted(p.name for p in out.iterdir()) == ["replay.csv", "replay.json"]
    assert cli("replay", str(FIXTURES / "wood_bounce.csv"), "--set", "controller.impact_gain=1").returncode == 2


def test_replay_without_velocity_is_a_clear_error(tmp_path):
    from inspectfly_logs.errors import UsageError

    res, _ = sim_and_analyze({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    flight = res.flight
    signals = dict(flight.signals)
    signals.pop("velocity")
    stripped = replace(flight, signals=signals)
    with pytest.raises(UsageError, match="velocity"):
        replay(stripped, res.scenario.vehicle)
    analyze_flight(stripped, res.scenario.vehicle, load_library())  # the analysis still runs


def _decimated(flight, keep: int, drop_command: bool):
    """The flight as a real rig logs it: the state at a tenth of the controller's rate, no command."""
    from inspectfly_logs.flight import Flight, Signal

    signals = dict(flight.signals)
    st = signals["state"]
    signals["state"] = Signal(st.t_ns[::keep], st.values[::keep], st.unit, st.selector)
    if drop_command:
        signals.pop("command")
    return Flight(flight.source, signals)


@pytest.mark.parametrize("spec", [
    {"surface": {"material": "wood"}, "flight": {"seed": 21}},
    {"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}},
])
def test_a_state_logged_at_50_hz_replays_at_the_controllers_500_hz(spec):
    res, _ = sim_and_analyze(spec)
    assert res.scenario.vehicle.controller.rate_hz == 500
    flight = _decimated(res.flight, 10, drop_command=True)
    rp = replay(flight, res.scenario.vehicle)
    assert 1.0 / np.median(np.diff(rp.t)) == pytest.approx(500.0)
    ag = rp.agreement
    assert ag["state_samples_compared"] == len(flight.signals["state"])
    assert ag["state_agreement"] >= 0.995, ag["first_state_divergence"]
    assert ag["transitions"]["matched"] == ag["transitions"]["checked"] > 0


def test_the_plan_is_taken_from_the_log_and_the_reactions_checked():
    spec = {"surface": {"material": "wood"}, "flight": {"seed": 21}, "controller": {"hover_time_s": 3.2}}
    res, _ = sim_and_analyze(spec)
    told = vehicle_from_dict({"controller": {"hover_time_s": 1.5}}, "test", base=res.scenario.vehicle)
    rp = replay(res.flight, told)  # the vehicle file says 1.5 s: the operator waited longer
    ag = rp.agreement
    assert ag["state_agreement"] >= 0.995 and ag["command_rms_fraction_of_range"] <= 0.02
    taken = ag["transitions"]["taken_from_log"]
    assert len(taken) == 1 and taken[0]["t"] == pytest.approx(3.2, abs=0.003)
    assert ag["transitions"]["checked"] >= 3 and ag["transitions"]["unmatched"] == []
    # a reactive transition is checked, not taken: a wrong threshold still shows
    wrong = vehicle_from_dict({"controller": {"force_on_n": 200.0, "force_off_n": 0.4}}, "test", base=told)
    bad = replay(res.flight, wrong).agreement
    assert bad["transitions"]["unmatched"][0]["transition"] == "approach → impact"


def test_without_a_position_the_return_to_hover_is_taken_from_the_log():
    """The retreat ends `d_clear` back from the touch: without a position the replay
    cannot tell when, stayed in retreat through the next hover (agreement 53–71% on
    the sweep's flights that log no pose), and its command, otherwise right, was not
    used for the thrust."""
    from inspectfly_logs.replay.replay import replayed_command

    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}, "controller": {"approaches": 2}})
    flight = replace(res.flight, signals={k: v for k, v in res.flight.signals.items()
                                          if k not in ("position", "x", "z", "command")})
    ag = replay(flight, res.scenario.vehicle).agreement
    assert ag["state_agreement"] >= 0.995, ag["first_state_divergence"]
    taken = [x["transition"] for x in ag["transitions"]["taken_from_log"]]
    assert taken.count("retreat → hover") >= 1 and taken.count("hover → approach") == 2
    assert ag["transitions"]["unmatched"] == []
    assert replayed_command(flight, res.scenario.vehicle)[0] is not None


NO_COMMAND_CONTACT = {"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 4}}


def test_without_a_command_the_vehicle_files_controller_gives_the_thrust():
    """A contact flight's pulse outlasts the impact window: a step held through it
    missed the contact law after it, `K_t` 40–80% off, and a second fitted level after
    the window (the law's push taken as constant) still left 10–15%; the contact law
    fitted after it (its F_d free) leaves 4%. The vehicle file's controller, replayed
    on the logged force and velocity, gives the thrust as a logged command would, and
    `K_t` within 2%."""
    from inspectfly_logs.replay.replay import replayed_command

    res = simulated(NO_COMMAND_CONTACT)
    logged = res.flight.signals.pop("command")
    command, note = replayed_command(res.flight, res.scenario.vehicle)
    assert command is not None and "replayed" in note
    at = np.searchsorted(command.t_ns, logged.t_ns, side="right") - 1
    assert np.sqrt(np.mean((command.values[at[at >= 0]] - logged.values[at >= 0]) ** 2)) < 0.02
    k_true = res.truth["surface"]["contact_stiffness_n_per_m"]
    fitted = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    res.flight.signals["replayed_command"] = command
    replayed = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    errors = [abs(p.k_contact.value / k_true - 1) for p in replayed.pulses]
    assert max(errors) < 0.02
    assert max(abs(p.k_contact.value / k_true - 1) for p in fitted.pulses) > max(errors)


def test_a_replay_the_logged_state_disowns_is_not_used():
    from inspectfly_logs.replay.replay import replayed_command

    res = simulated(NO_COMMAND_CONTACT)
    del res.flight.signals["command"]
    wrong = vehicle_from_dict({"controller": {"impact_window_s": 0.2}}, "test", base=res.scenario.vehicle)
    command, note = replayed_command(res.flight, wrong)
    assert command is None and "the thrust was fitted instead" in note
    vehicle_keys = frozenset(k for k in res.scenario.vehicle.given if k.startswith("vehicle."))
    defaults = replace(res.scenario.vehicle, given=vehicle_keys)  # a file without [controller]
    assert replayed_command(res.flight, defaults) == (None, None)


def test_a_partial_controller_is_replayed_only_where_a_logged_state_checks_it():
    """A file that sets a key or two of `[controller]` leaves the rest of the law to the
    defaults: unchecked, that replay would stand in for the vehicle's controller as if
    it were known. With the logged state it is checked (here the flight flew the
    defaults' law, so it agrees and is used)."""
    from inspectfly_logs.replay.replay import LAW_KEYS, replayed_command

    res = simulated(NO_COMMAND_CONTACT)
    del res.flight.signals["command"]
    vehicle_keys = frozenset(k for k in res.scenario.vehicle.given if k.startswith("vehicle."))
    partial = replace(res.scenario.vehicle, given=vehicle_keys | {"controller.desired_force_n"})
    command, note = replayed_command(res.flight, partial)
    assert command is not None and "replayed" in note
    whole = replace(res.scenario.vehicle, given=vehicle_keys | set(LAW_KEYS))
    state = res.flight.signals.pop("state")
    command, note = replayed_command(res.flight, partial)
    assert command is None and "leaves rate_hz, max_force_n" in note and "the thrust was fitted" in note
    command, note = replayed_command(res.flight, whole)
    assert command is not None and "replayed" in note and state is not None


def test_the_report_says_the_command_was_replayed(tmp_path):
    """End to end: a log without a command, its vehicle file beside it."""
    from inspectfly_logs.options import AnalyzeOptions
    from inspectfly_logs.pipeline import analyze_log
    from inspectfly_logs.sim.output import write_simulation

    res = simulated(NO_COMMAND_CONTACT)
    del res.flight.signals["command"]
    log = tmp_path / "flight.mcap"
    write_simulation(res, log)
    analysis, signals, _ = analyze_log(log, AnalyzeOptions(selectors={}))
    assert "replayed" in signals["command"]["reason"] and signals["command"]["samples"] > 100
    assert any("vehicle file's controller replayed" in w for w in analysis.flight.source.warnings)
    rp = replay(analysis.flight, analysis.vehicle)
    assert "command_rms_difference_n" not in (rp.agreement or {})  # nothing logged to compare with


def test_a_long_log_keeps_the_fitted_thrust(monkeypatch):
    """The replay runs tick by tick: over a 30-minute outing it cost more than the
    whole analysis, so past REPLAYED_MAX_S the thrust is fitted, and the report says so."""
    from inspectfly_logs.replay import replay as module

    res = simulated(NO_COMMAND_CONTACT)
    del res.flight.signals["command"]
    monkeypatch.setattr(module, "REPLAYED_MAX_S", 1.0)
    command, note = module.replayed_command(res.flight, res.scenario.vehicle)
    assert command is None and "min long" in note and "the thrust was fitted" in note


def test_a_replay_that_fails_leaves_the_fitted_thrust(monkeypatch):
    """The replay only stands in for a missing command: its failure is a note, not the
    analysis's end."""
    from inspectfly_logs.replay import replay as module

    def broken(*args, **kwargs):
        raise ValueError("a broken controller")

    res = simulated(NO_COMMAND_CONTACT)
    del res.flight.signals["command"]
    monkeypatch.setattr(module, "replay", broken)
    command, note = module.replayed_command(res.flight, res.scenario.vehicle)
    assert command is None and "could not be replayed (a broken controller)" in note


def test_a_state_on_a_clock_of_its_own_is_moved_onto_the_forces(tmp_path):
    """A `String` state has no stamps: its receive times trail the ticks by its own lag
    (2 ms here against the force's 7), and a replay ticking from them ran 5 ms off the
    controller (half a tick in phase). Its 'impact' entries, 0 to one tick after the
    force passed F_on, tell the offset to within that tick: here both crossings fell
    just after a tick, so the middle of the interval is half a tick off."""
    from inspectfly_logs.io import choose_signals, open_log, read_flight
    from inspectfly_logs.io.mcaplog import write_mcap
    from inspectfly_logs.replay.replay import state_on_force_clock

    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}, "controller": {"approaches": 2}})
    path = tmp_path / "lagged.mcap"
    write_mcap(res.flight, path, receive_lag_s={"force": (0.007, 0.0002), "velocity": (0.005, 0.0002),
                                                "state": (0.002, 0.0002)})
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert "state" in flight.source.own_clock
    force_shift = np.median(flight.signals["force"].t_ns - res.flight.signals["force"].t_ns)
    truth = res.flight.signals["state"].t_ns

    def off_ms(f):
        return float(np.median(f.signals["state"].t_ns - force_shift - truth)) / 1e6

    assert off_ms(flight) == pytest.approx(-5.0, abs=0.3)
    moved, note = state_on_force_clock(flight, res.scenario.vehicle)
    assert abs(off_ms(moved)) < 1.2 and "were moved onto it" in note  # half the 2 ms tick, and the jitter
    assert flight.signals["state"].t_ns[0] != moved.signals["state"].t_ns[0]  # the input left as it was
    assert state_on_force_clock(res.flight, res.scenario.vehicle) == (res.flight, None)  # on the force's clock


def test_the_thrust_replay_runs_the_laws_of_the_states_the_log_shows():
    """A decision at a threshold (here a vehicle file's F_off above the contact's F_d,
    so the replay leaves `contact` where the controller held it) is
    the controller's to make: following the logged state, the replayed thrust is the
    contact law's as flown."""
    res = simulated(NO_COMMAND_CONTACT)
    c = res.scenario.vehicle.controller
    thresholds = {"force_on_n": 3.0 * c.desired_force_n, "force_off_n": 1.5 * c.desired_force_n}
    wrong = vehicle_from_dict({"controller": thresholds}, "test", base=res.scenario.vehicle)
    logged_u, st = res.flight.signals["command"], res.flight.signals["state"]
    reactive = replay(res.flight, wrong)
    followed = replay(res.flight, wrong, follow_state=True)
    in_contact = st.values == 3
    assert in_contact.sum() > 100

    def rms_in_contact(rp):
        at = np.searchsorted(rp.t, logged_u.t[in_contact] - 1e-9)
        return float(np.sqrt(np.mean((rp.command[at] - logged_u.values[in_contact]) ** 2)))

    assert reactive.agreement["state_agreement"] < 0.99
    assert followed.agreement["state_agreement"] > 0.999
    assert rms_in_contact(followed) < min(0.1, 0.25 * rms_in_contact(reactive))  # 0.05 N against 0.44


def test_the_controller_ticks_within_a_minute_of_the_force_whatever_a_signals_clock_does():
    """A pose whose clock jumps 5 h part-way (its later half stamped on local time): the
    replay's ticks ran from the first command to the last sample of any signal, 9 M of
    them (minutes, gigabytes). The controller's measured input is the force: its ticks
    stay within a minute of the force's span; a log whose signals end together keeps
    its ticks as they were."""
    from inspectfly_logs.io import choose_signals, open_log, read_flight
    from inspectfly_logs.replay.replay import _ticks

    reader = open_log(FIXTURES / "wood_bounce.mcap")
    flight = read_flight(reader, choose_signals(reader, {}))
    whole, how = _ticks(flight, 500.0)
    assert "within a minute" not in how
    t = flight.signals["position"].t_ns.copy()
    t[t.size // 2 :] += 5 * 3600 * 10**9
    jumped = replace(flight, signals={**flight.signals, "position": replace(flight.signals["position"], t_ns=t)})
    ticks, how = _ticks(jumped, 500.0)
    force = flight.signals["force"].t_ns
    assert ticks[0] == whole[0] and ticks[-1] <= force[-1] + 60 * 10**9 and ticks.size < 40_000
    assert "within a minute of the force's span" in how
