"""Estimators on simulated impacts with known truth."""

from dataclasses import replace

import numpy as np
import pytest
from analysis_helpers import SWEEP_FLIGHTS, foam_250, sim_and_analyze, simulated, user_vehicle

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.core.dynamics import U
from inspectfly_logs.core.sensor import first_order


def _check_pulse(est, truth, tol_cor=0.03, tol_es=0.03, tol_k=0.05):
    tp = truth["pulses"][0]
    surf = truth["surface"]
    if tp["cor"] is not None:
        assert est.cor.value == pytest.approx(tp["cor"], abs=tol_cor)
        assert est.cor.ci[0] < est.cor.value < est.cor.ci[1]
        assert est.approach_velocity.value == pytest.approx(tp["approach_velocity_mps"], rel=0.03)
        assert est.rebound_velocity.value == pytest.approx(tp["rebound_velocity_mps"], abs=0.01)
    assert est.cor_surface.value == pytest.approx(surf["cor_surface"], abs=tol_es)
    assert est.k_contact.value == pytest.approx(surf["contact_stiffness_n_per_m"], rel=tol_k)
    assert est.paper_energy_index_j is None or est.paper_energy_index_j > 0


@pytest.mark.parametrize("material", ["wood", "cardboard", "foam", "concrete"])
def test_estimates_on_hard_and_soft_surfaces(material):
    res, an = sim_and_analyze({"surface": {"material": material}, "flight": {"seed": 21}})
    _check_pulse(an.pulses[0], res.truth)
    assert an.classification.material == material


def test_surface_stiffness_only_bounded_when_kt_near_ku():
    res, an = sim_and_analyze({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    est = an.pulses[0]
    assert est.k_surface.value is None and "lower bound" in est.k_surface.reason
    assert est.k_surface_lower < res.truth["surface"]["surface_stiffness_n_per_m"] * 1.2


def test_surface_stiffness_with_interval_on_a_soft_surface():
    res, an = sim_and_analyze({"surface": {"material": "cardboard"}, "flight": {"seed": 21}})
    est = an.pulses[0]
    k_e = res.truth["surface"]["surface_stiffness_n_per_m"]
    assert est.k_surface.value == pytest.approx(k_e, rel=0.15)
    assert est.k_surface.ci[0] < est.k_surface.value < est.k_surface.ci[1]


def test_noise_and_bias():
    res, an = sim_and_analyze({"surface": {"material": "drywall"}, "flight": {"seed": 2},
                               "sensors": {"force_noise_n": 0.1, "force_bias_n": -0.5, "force_drift_n_per_s": 0.02}})
    _check_pulse(an.pulses[0], res.truth, tol_cor=0.04, tol_es=0.04, tol_k=0.08)


def test_several_bounces_each_estimated():
    spec = {"surface": {"material": "wood"}, "flight": {"seed": 4},
            "controller": {"approaches": 2, "hits_per_approach": 2, "hover_between_s": 0.6}}
    res, an = sim_and_analyze(spec)
    for est, tp in zip(an.pulses, res.truth["pulses"]):
        assert est.cor.value == pytest.approx(tp["cor"], abs=0.03)
    assert an.surface.cor_surface.value == pytest.approx(res.truth["surface"]["cor_surface"], abs=0.02)
    assert an.surface.n_pulses == 4


def test_contact_mode_reports_no_rebound_cor_but_stiffness():
    res, an = sim_and_analyze({"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}})
    held = [p for p in an.pulses if p.pulse.held]
    assert held
    est = held[0]
    assert est.cor.value is None and "stayed in contact" in est.cor.reason
    assert est.rebound_velocity.value is None
    assert est.k_contact.value == pytest.approx(res.truth["surface"]["contact_stiffness_n_per_m"], rel=0.05)
    assert est.cor_surface.value == pytest.approx(res.truth["surface"]["cor_surface"], abs=0.03)
    assert len(an.contacts) == 1
    cm, tc = an.contacts[0], res.truth["contacts"][0]
    assert cm.mean_force_n == pytest.approx(tc["mean_force_n"], abs=0.05)
    assert cm.time_to_steady_s == pytest.approx(tc["time_to_steady_s"], abs=0.1)
    assert cm.span.losses == tc["losses_of_contact"]


def test_without_velocity_no_cor_with_a_reason():
    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    del res.flight.signals["velocity"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    est = an.pulses[0]
    assert est.cor.value is None and est.cor.reason == "no velocity signal"
    assert est.k_contact.value == pytest.approx(res.truth["surface"]["contact_stiffness_n_per_m"], rel=0.05)


def test_without_command_the_thrust_is_fitted():
    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    assert any("no controller command" in w for w in an.warnings)
    est = an.pulses[0]
    assert est.fit.preload is not None
    truth = res.truth
    assert est.k_contact.value == pytest.approx(truth["surface"]["contact_stiffness_n_per_m"], rel=0.05)
    assert est.cor_surface.ci[0] <= truth["surface"]["cor_surface"] <= est.cor_surface.ci[1]
    assert est.cor.ci[0] <= truth["pulses"][0]["cor"] <= est.cor.ci[1]


def test_a_poor_fit_is_said():
    # A command logged with the wrong sign (a thrust the pulse cannot have had): the
    # model cannot fit the pulse, and the report must say its fit is poor. (Once a soft
    # pulse without a command was such a case; its thrust after the window is fitted now.)
    res = simulated({"surface": {"material": "cardboard"}, "flight": {"seed": 21}})
    command = res.flight.signals["command"]
    res.flight.signals["command"] = replace(command, values=-command.values)
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    assert any("fits poorly" in w for w in an.warnings)
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    assert not any("fits poorly" in w for w in an.warnings)
    assert an.pulses[0].k_contact.value == pytest.approx(res.truth["surface"]["contact_stiffness_n_per_m"], rel=0.03)


def test_no_impact_gives_empty_results_and_a_warning():
    res = simulated({"surface": {"distance_m": 5.0}, "flight": {"max_duration_s": 3.0, "seed": 1}})
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    assert an.pulses == [] and an.impacts == []
    assert "no impact was found in the log" in an.warnings
    assert an.classification.material is None


# -- degenerate pulses: one pulse never sinks the flight ------------------------------
def _cut(sig, lo, hi):
    from inspectfly_logs.flight import Signal

    keep = (sig.t >= lo) & (sig.t <= hi)
    return Signal(sig.t_ns[keep], sig.values[keep], sig.unit, sig.selector)


def _degenerate_flights():
    """A bouncing flight, spoiled in each of the ways a real log is."""
    from inspectfly_logs.flight import Flight, Signal

    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}})
    fl, onset = res.flight, res.truth["impacts"][0]["t_onset"]
    vel, force = fl.signals["velocity"], fl.signals["force"]

    def with_(**changes):
        return Flight(fl.source, {**fl.signals, **changes})

    flat = np.random.default_rng(1).normal(0.2, 0.03, force.values.size)
    i = int(np.searchsorted(force.t, 2.0))
    two = flat.copy()
    two[i:i + 2] = 10.0
    one = flat.copy()
    one[i] = 10.0
    v_nan = vel.values.copy()
    j = int(np.searchsorted(vel.t, onset))
    v_nan[j - 3:j + 3] = np.nan
    f_nan = force.values.copy()
    k = int(np.searchsorted(force.t, onset))
    f_nan[k + 2:k + 5] = np.nan
    return res, {
        "no velocity sample in the window": with_(velocity=_cut(vel, 0.0, 0.5)),
        "two force samples": with_(force=Signal(force.t_ns, two, force.unit, force.selector)),
        "one force sample": with_(force=Signal(force.t_ns, one, force.unit, force.selector)),
        "NaN velocity in the window": with_(velocity=Signal(vel.t_ns, v_nan, vel.unit, vel.selector)),
        "NaN force in the window": with_(force=Signal(force.t_ns, f_nan, force.unit, force.selector)),
        "a pulse at the log's last sample": Flight(fl.source, {n: _cut(s, 0, onset + 0.004)
                                                              for n, s in fl.signals.items()}),
        "a pulse at the log's first sample": Flight(fl.source, {n: _cut(s, onset + 0.003, 1e9)
                                                               for n, s in fl.signals.items()}),
    }


DEGENERATE = ["no velocity sample in the window", "two force samples", "one force sample",
              "NaN velocity in the window", "NaN force in the window", "a pulse at the log's last sample",
              "a pulse at the log's first sample"]


@pytest.fixture(scope="module")
def degenerate():
    return _degenerate_flights()


@pytest.mark.parametrize("case", DEGENERATE)
def test_a_degenerate_pulse_gives_null_estimates_with_reasons(degenerate, case):
    res, flights = degenerate
    an = analyze_flight(flights[case], res.scenario.vehicle, load_library())
    for p in an.pulses:
        for est in (p.approach_velocity, p.rebound_velocity, p.cor, p.cor_surface, p.k_contact, p.k_surface):
            if est.value is None:
                assert est.reason, case
            else:
                assert np.isfinite(est.value), case
                assert est.ci is None or all(np.isfinite(est.ci)), case
        assert p.cor.value is None or 0.0 <= p.cor.value <= 1.2


def test_each_estimator_is_guarded(monkeypatch):
    """A fit that raises fails its own estimates only, with a note; a failure of the
    whole estimation fails that pulse only."""
    from inspectfly_logs.analysis import analyze as analysis
    from inspectfly_logs.analysis import estimate

    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 21}})

    def broken(*args, **kwargs):
        raise ValueError("all the input array dimensions except for the concatenation axis must match exactly")

    monkeypatch.setattr(estimate, "fit_velocity", broken)
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    p = an.pulses[0]
    assert p.k_contact.value is not None and p.cor_surface.value is not None  # the force fit stands
    assert any("velocity fit failed (ValueError" in w for w in an.warnings)
    monkeypatch.setattr(analysis, "estimate_pulse", broken)
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    assert an.pulses and all(p.cor.value is None and "estimation failed" in p.cor.reason for p in an.pulses)
    assert an.impacts  # the impacts are still there, with null estimates


@pytest.mark.parametrize("material", ["concrete", "drywall"])
def test_a_low_passed_sensor_at_a_high_rate(material):
    """A sensor filters the continuous force: the touch's force step shows in the first
    sample by where it fell in the interval. Fitted as a filter of the samples, the
    touch time and the filter's constant trade off (residuals tens of times the noise,
    CoR errors of 0.02–0.1 on the validation flights)."""
    res, an = sim_and_analyze({"surface": {"material": material}, "flight": {"seed": 8},
                               "sensors": {"force_rate_hz": 2000.0, "force_lowpass_hz": 350.0,
                                           "force_noise_n": 0.03}})
    est, tp = an.pulses[0], res.truth["pulses"][0]
    assert est.fit.rms_n < 1.5 * 0.03
    assert est.cor.value == pytest.approx(tp["cor"], abs=0.01)
    assert est.k_contact.value == pytest.approx(res.truth["surface"]["contact_stiffness_n_per_m"], rel=0.02)
    assert est.fit.lowpass_tau_s == pytest.approx(1 / (2 * np.pi * 350.0), rel=0.1)


def test_a_short_stiff_pulse_through_a_low_pass_fits_to_its_noise():
    """15 samples of a 60 N concrete pulse through a 380 Hz filter at 1 kHz: with the
    filter's input linear between nodes half a sample apart, the model missed the
    noise-free pulse by 10–20 mN, and the fit paid for it with the filter's constant
    (10–30% low) and the damping (`e_s` +0.02 on the validation flights)."""
    res, an = sim_and_analyze({"surface": {"material": "concrete"}, "flight": {"seed": 0},
                               "sensors": {"force_rate_hz": 1000.0, "force_lowpass_hz": 379.0,
                                           "force_noise_n": 0.001}})
    est, surface = an.pulses[0], res.truth["surface"]
    assert est.fit.rms_n < 0.003
    assert est.fit.lowpass_tau_s == pytest.approx(1 / (2 * np.pi * 379.0), rel=0.03)
    assert est.fit.zeta == pytest.approx(surface["damping_ratio"], rel=0.02)
    assert est.cor_surface.value == pytest.approx(surface["cor_surface"], abs=0.002)


def test_without_command_the_velocity_lag_is_the_logs():
    """The estimator's lag is a property of the log: pooled over its impacts, through
    each impact's velocity drop (the approach alone leaves it to the noise, and the
    second hits of a bounce, re-approaching fast, then get v⁻ wrong)."""
    spec = {"surface": {"material": "drywall"}, "flight": {"seed": 12},
            "controller": {"approaches": 2, "hits_per_approach": 2, "hover_between_s": 0.6},
            "sensors": {"velocity_lag_s": 0.015}}
    res = simulated(spec)
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    lags = {round(e.velocity_fit.lag, 6) for e in an.pulses}
    assert len(lags) == 1 and abs(lags.pop() - 0.015) < 0.002
    for est, tp in zip(an.pulses, res.truth["pulses"]):
        assert est.cor.ci[0] <= tp["cor"] <= est.cor.ci[1]
        assert est.cor.value == pytest.approx(tp["cor"], abs=0.02)


def test_a_fit_run_to_its_damping_bound_gives_no_numbers():
    """Held on concrete in contact mode without a command, the guessed thrust cannot fit
    the pulse and the damping runs to zero: the pulse's K_t, e_s and CoR are null with
    the reason, never numbers with intervals that mean nothing."""
    from inspectfly_logs.analysis.pulse_fit import ZETA_BOUNDS

    for seed in range(3):
        res = simulated({"surface": {"material": "concrete"}, "flight": {"seed": seed, "mode": "contact"},
                         "controller": {"contact_time_s": 1.0}})
        del res.flight.signals["command"]
        an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
        for est in an.pulses:
            if est.fit is None and est.cor_surface.reason and "bound" in est.cor_surface.reason:
                assert est.k_contact.value is None and est.cor.value is None
                assert any("bound" in n for n in est.notes)
            else:
                assert est.fit is not None and ZETA_BOUNDS[0] * 1.05 < est.fit.zeta < ZETA_BOUNDS[1] / 1.05


def test_a_bounce_without_a_command_fits_the_push_it_began_under():
    """A contact-mode flight's bounce, 20 ms after the first touch, without a command:
    the controller still pushes (its feed-forward, then the approach law catching up).
    Held to the steady approach's drag·v⁻, the bounce's `e_s` came out 0.29 off at 192 σ;
    with its thrust before the switch fitted (where a likelihood-ratio test asks for
    it), its interval holds the truth. (A flight of the accuracy sweep, seed 2026, no. 37.)"""
    spec = SWEEP_FLIGHTS["37"]
    res = simulated(spec)
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=False)
    e_s = res.truth["surface"]["cor_surface"]
    bounce = an.pulses[1]
    assert bounce.t_onset - an.pulses[0].t_separation < 0.05 and bounce.fit.before_free  # a₀ fitted
    assert bounce.cor_surface.ci[0] <= e_s <= bounce.cor_surface.ci[1]
    assert not an.pulses[0].fit.before_free  # the first touch, after a steady approach: drag·v⁻


_LONG_CARDBOARD = SWEEP_FLIGHTS["233"]  # a 52 ms pulse, T_imp 30 ms


@pytest.mark.parametrize("with_state", [True, False])
def test_a_pulse_that_outlasts_the_impact_window_fits_the_thrust_after_it(with_state):
    """Without a command, a soft pulse longer than T_imp is pushed by the law the
    controller switches to after it (here `retreat`, −1.6 N against the feed-forward's
    +3 N). Held to the feed-forward, its K_t came out 56% off; with the thrust after the
    window fitted too (the window from the logged state, else the vehicle's T_imp),
    within 10%, and the intervals hold the truth. (5.5% low: the law's level there, a₂,
    free, trades with K_t, −3.2 N fitted for −1.9 N; its interval is ±35%.)"""
    res = simulated(_LONG_CARDBOARD)
    del res.flight.signals["command"]
    if not with_state:
        del res.flight.signals["state"]
    vehicle = replace(res.scenario.vehicle, vehicle=replace(res.scenario.vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est, surface = an.pulses[0], res.truth["surface"]
    assert est.fit.t_exit is not None and est.fit.t_exit - est.fit.t_switch == pytest.approx(0.03, abs=0.003)
    assert est.fit.preload[2] < 0.0 < est.fit.preload[1]  # the retreat's pull after the feed-forward's push
    assert est.k_contact.value == pytest.approx(surface["contact_stiffness_n_per_m"], rel=0.1)
    for value, truth in ((est.k_contact, surface["contact_stiffness_n_per_m"]),
                         (est.cor_surface, surface["cor_surface"]), (est.cor, res.truth["pulses"][0]["cor"])):
        assert value.ci[0] <= truth <= value.ci[1]


def test_a_second_hit_without_a_command_takes_its_push_from_the_velocity_before():
    """The second hit of an approach, 0.19 s after the first bounce: the approach law is
    still catching up (1.24 N, against drag·v⁻ = 0.02 N), which the pulse's 25 samples
    barely tell. The velocity's slope before the touch gives it (`thrust_before`), and
    the fit holds its a₀ to that: held to drag·v⁻, the CoR came out 0.014 off at 3 σ."""
    spec = {"surface": {"material": "drywall"}, "flight": {"seed": 12},
            "controller": {"approaches": 2, "hits_per_approach": 2, "hover_between_s": 0.6},
            "sensors": {"velocity_lag_s": 0.015}}
    res = simulated(spec)
    command = res.flight.signals.pop("command")
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    second, truth = an.pulses[1], res.truth["pulses"][1]
    pushed = float(np.interp(second.t_onset - 0.005, command.t, command.values))
    assert pushed > 1.0 and second.fit.before_free
    assert second.fit.preload[0] == pytest.approx(pushed, abs=0.25)
    assert second.cor.ci[0] <= truth["cor"] <= second.cor.ci[1]
    assert second.cor.value == pytest.approx(truth["cor"], abs=0.008)


def test_a_quick_second_hit_fits_its_push_where_the_velocity_cannot_tell_it():
    """The second hit 64 ms after the bounce, with a 50 Hz velocity: too few samples
    since the bounce to read the push off (`thrust_before` gives none). The approach
    law is still catching up, yet the samples alone did not pass the likelihood-ratio
    test for a₀, and held to drag·v⁻ (0.03 N) the hit's `e_s` came out 0.549 ±
    0.024 for 0.490 (validation log_008's slow touches after each bounce the same: K_t
    13% high). Fitted always this soon after a touch: its intervals hold the truth."""
    spec = {"surface": {"material": "drywall"}, "flight": {"seed": 12},
            "controller": {"hits_per_approach": 2, "kp_velocity": 30.0}, "sensors": {"velocity_rate_hz": 50.0}}
    res = simulated(spec)
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    second, surface = an.pulses[1], res.truth["surface"]
    assert second.t_onset - an.pulses[0].t_separation < 0.07 and second.fit.a0_prior is None
    assert second.fit.before_free
    for value, truth in ((second.k_contact, surface["contact_stiffness_n_per_m"]),
                         (second.cor_surface, surface["cor_surface"])):
        assert value.ci[0] <= truth <= value.ci[1]


def test_a_quick_touch_whose_push_is_untold_weighs_in_the_fit_without_it():
    """The push of a touch soon after another is fitted always, and the fit held at
    drag·v⁻ weighs in by its Akaike weight: where the samples tell neither, the two can
    part widely. Drawn-window sweep flight 215's concrete chatter without a command: the
    free fit alone gave `e_s` 0.50 ± 0.04 for 0.92 (the other at ζ's bound, rejected
    before the push was kept)."""
    res = simulated(SWEEP_FLIGHTS["215-drawn"])
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=True)
    est = next(p for p in an.pulses if abs(p.t_onset - 3.741) < 0.002)
    surface = res.truth["surface"]
    assert est.fit.before_free and est.fit.a0_prior is None and est.fit.alternative is not None
    for value, truth in ((est.k_contact, surface["contact_stiffness_n_per_m"]),
                         (est.cor_surface, surface["cor_surface"])):
        assert value.ci[0] <= truth <= value.ci[1]


def test_a_third_bounce_takes_its_push_at_the_logs_velocity_lag():
    """Sweep flight 235 (concrete, contact mode, the impact window drawn), no command or
    vehicle file: each approach bounces three times, the third 33 ms after the second's
    separation. That pulse's own velocity fit has too few samples, and at a lag of 0
    for the log's 17 ms the line before it read the second bounce's rebound as a push
    (7.8 N for 3.0 N; `e_s` 0.81 for 0.89, outside its interval). The second pass
    fits it again at the log's lag, and past the feed-forward's tail."""
    res = simulated(SWEEP_FLIGHTS["235"])
    command = res.flight.signals.pop("command")
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    third = an.pulses[5]
    assert third.t_onset == pytest.approx(7.1196, abs=0.002) and third.fit.a0_prior is not None
    tau = res.scenario.vehicle.vehicle.actuator_lag_s
    rho = float(np.exp(-np.median(np.diff(command.t)) / tau))  # the command held a tick, through the lag
    applied = first_order(np.concatenate([[0.0], command.values[:-1]]), rho, 1.0 - rho)
    at_touch = float(np.interp(third.t_onset, command.t, applied))
    assert third.fit.preload[0] == pytest.approx(at_touch, abs=1.0)
    es = res.truth["surface"]["cor_surface"]
    assert third.cor_surface.ci[0] <= es <= third.cor_surface.ci[1]


def _second_approach_of_198():
    """Sweep flight 198 without its command, the defaults' τ_a and no vehicle file, from
    7.5 s (its second approach alone: the first ends in a held contact, slow to fit)."""
    res = simulated(SWEEP_FLIGHTS["198"])
    del res.flight.signals["command"]
    later = {role: replace(s, t_ns=s.t_ns[s.t_ns >= 7.5e9], values=s.values[s.t_ns >= 7.5e9])
             for role, s in res.flight.signals.items()}
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    return res, analyze_flight(replace(res.flight, signals=later), vehicle, load_library(), vehicle_from_file=False)


def test_a_touch_soon_after_another_fits_the_velocity_from_when_its_push_set_in():
    """Sweep flight 198 (cardboard, contact mode, a 212 ms impact window), no command or
    vehicle file: the third touch of an approach came 28 ms after the second's window
    ended, the thrust 0.15 N (its feed-forward) until then and 3 N (the approach law)
    from there. The velocity was fitted back to the touch before under the fit's one
    push before the touch: v⁻ came out 0.060 for 0.026, and the CoR 0.14 for 0.41."""
    res, an = _second_approach_of_198()
    third = next(p for p in an.pulses if abs(p.t_onset - 8.414) < 0.003)
    truth = next(p for p in res.truth["pulses"] if abs(p["t_onset"] - 8.414) < 0.003)
    assert third.velocity_fit.v_in == pytest.approx(truth["approach_velocity_mps"], rel=0.25)
    assert third.cor.value == pytest.approx(truth["cor"], abs=0.15)


def test_after_the_window_the_approach_law_starts_from_the_velocity_the_controller_saw():
    """250 Hz foam without a command, seed 5: after the 30 ms window the controller runs
    `retreat` (the logged state says so), whose first command is K_pv·(v_ref − v) at
    the velocity it saw then (−2.1 N here), and follows that velocity after. With that
    level free the fit found it 0.9 N high, v⁻ 11% low and K_t 1.6 times the truth, and
    the CoR 0.272 ± 0.008 for 0.256 (z 4.2). Held to the law's level (the vehicle's
    K_pv and v_ref, ±15% each from its file), the level comes within 0.6 N and K_t and
    the CoR hold the truth. Without the state the law is not told (approach or
    retreat) and the level stays free."""
    res = simulated(foam_250(5))
    command = res.flight.signals.pop("command")
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    est, fit = an.pulses[0], an.pulses[0].fit
    after = command.values[np.searchsorted(command.t, fit.t_exit + 0.004)]  # the law's first full tick
    assert fit.trajectory.law == "approach" and fit.preload[2] == pytest.approx(after, abs=0.6)
    truth = res.truth
    assert est.k_contact.ci[0] <= truth["surface"]["contact_stiffness_n_per_m"] <= est.k_contact.ci[1]
    assert est.cor.ci[0] <= truth["pulses"][0]["cor"] <= est.cor.ci[1]
    assert est.cor.value == pytest.approx(truth["pulses"][0]["cor"], abs=0.015)
    res.flight.signals.pop("state")
    free = analyze_flight(res.flight, res.scenario.vehicle, load_library()).pulses[0].fit
    assert abs(free.preload[2] - after) > abs(fit.preload[2] - after) + 0.2


def test_without_a_command_the_velocity_updates_the_pulse_fits_change_of_velocity():
    """A 250 Hz sensor on foam, no command: the free thrust trades the pulse's scale
    against its shape, so the fit alone knows v⁻ and Δv to ±50% but their ratio to a
    few percent. The velocity signal's v⁻ updates the pair together; Δv combined alone
    with that v⁻ gave CoRs of 0.5–0.7 (truth 0.25) inside intervals ±5 wide. (The
    pulse outlasts the 30 ms window threefold and the law after it is not the fit's
    constant: the sweep's weakest kind, where errors of 0.02–0.04 remain. That law's
    unknown gain is carried in by secants to both sides: the one to +1σ alone gave
    seeds 4 and 5 intervals of ±0.009 and ±0.020 that missed errors of 0.015 and 0.034.)"""
    for seed in (3, 4, 5):
        res = simulated(foam_250(seed))
        del res.flight.signals["command"]
        an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
        est, truth = an.pulses[0], res.truth["pulses"][0]["cor"]
        half = 0.5 * (est.cor.ci[1] - est.cor.ci[0])
        assert abs(est.cor.value - truth) < 0.04 and half < 0.1  # not the ±5 of Δv alone
        assert est.cor.ci[0] <= truth <= est.cor.ci[1]


def test_a_pulse_fits_the_actuator_lag_held_to_the_vehicles():
    """Without a command or a vehicle file (the defaults' τ_a of 10 ms, the flight's
    18 ms), a 71 ms cardboard pulse: held at 10 ms, its K_t came out 47% low and e_s
    0.026 off; fitted (held to the prior by its σ), 4% and 0.001. (Sweep flight 128.)"""
    res = simulated(SWEEP_FLIGHTS["128"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est, surface = an.pulses[0], res.truth["surface"]
    assert est.fit.actuator_lag_s > 0.012  # moved from the prior's 10 ms toward the flight's 18
    assert est.k_contact.value == pytest.approx(surface["contact_stiffness_n_per_m"], rel=0.15)
    assert est.cor_surface.value == pytest.approx(surface["cor_surface"], abs=0.01)


def test_an_interval_takes_the_actuator_lag_as_bounded_only_from_the_defaults():
    """Sweep flight 128 (cardboard, no command): with the defaults' τ_a its K_t and
    e_s intervals, and the surface's over the pulses, take its share as the range's
    (narrower than Gaussian); from a vehicle file (±15%, a specification) as Gaussian."""
    from inspectfly_logs.analysis.uncertainty import Z95

    res = simulated(SWEEP_FLIGHTS["128"])
    del res.flight.signals["command"]
    defaults = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=False)
    est = defaults.pulses[0]
    assert est.fit.lag_bounded and est.k_contact.bounded and est.cor_surface.bounded
    assert est.k_contact.z95 < Z95 and est.cor_surface.z95 <= Z95
    assert defaults.surface.k_contact.bounded and defaults.surface.k_contact.z95 < Z95
    from_file = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    est = from_file.pulses[0]
    assert not est.fit.lag_bounded and est.k_contact.z95 == Z95 and from_file.surface.k_contact.z95 == Z95


def test_a_pulse_just_past_the_impact_window_fits_the_thrust_after_it():
    """A concrete wall behind a soft tool (K_t ≈ K_u = 22 kN/m): 50 ms pulses, the
    impact window 30 ms, no command, the defaults' τ_a. The next law's thrust was tried
    only where 2 τ_a of the pulse were left after the window; held to the feed-forward
    to the end, K_t came out 40% low at 24 σ. (Sweep flight 85.)"""
    res = simulated(SWEEP_FLIGHTS["85"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est, k_t = an.pulses[0], res.truth["surface"]["contact_stiffness_n_per_m"]
    assert est.fit.t_exit is not None
    assert est.k_contact.value == pytest.approx(k_t, rel=0.05)
    assert est.k_contact.ci[0] <= k_t <= est.k_contact.ci[1]


@pytest.mark.parametrize("seed", [3, 4])
def test_without_a_command_the_unknown_law_after_the_window_widens_k_t(seed):
    """250 Hz foam, no command: the 100 ms pulse outlasts the 30 ms window, after which
    the retreat law's thrust follows the velocity (−2.4 N rising to −1.0 N). The fit's
    constant there finds K_t 1.5–2 times the truth at the noise (the samples cannot
    tell); its interval held to the constant was ±20% and missed the truth. With the
    law's unknown velocity gain carried in, the interval held it on seed 4, and on
    seed 3 missed it (z 1.99, K_t 2.1 times the truth): the law's feedback was centred
    on 0, not on −K_pv, and on the model's velocity, not on the one the controller saw
    (the log's, 10 ms late here, and its noise). On the log's velocity, at −K_pv, seeds
    1–12 gave K_t within 0.8–1.6 of the truth, every interval holding it; with the law's
    level held to what the logged state says, 0.89–1.33."""
    res = simulated(foam_250(seed))
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    est, k_t = an.pulses[0], res.truth["surface"]["contact_stiffness_n_per_m"]
    assert est.fit.t_exit is not None and est.fit.trajectory.law == "approach"
    assert est.k_contact.ci[0] <= k_t <= est.k_contact.ci[1]
    assert est.k_contact.value == pytest.approx(k_t, rel=0.3)


def test_a_soft_pulse_fitted_as_a_damper_gives_no_numbers():
    """Foam without a command: with the thrust after the window free, a damper (ζ ≈ 7,
    K_t ≈ 3 N/m against the truth's 364) fits the first pulse at the noise. It gave
    CoR 0.004 ± 0.0004 for 0.24 and e_s 0.004 for 0.17; now K_t, e_s and the CoR are
    null with the reason (a damper, or its damping run to the bound), and no
    velocity-ratio fallback stands in (its interval does not hold the thrust's push on
    the levels). The second pulse, a spring, keeps its numbers. (Sweep flight 204.)"""
    res = simulated(SWEEP_FLIGHTS["204"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    first, second = an.pulses[0], an.pulses[1]
    for est in (first.k_contact, first.cor_surface, first.cor):
        assert est.value is None and ("damper" in est.reason or "damping ran to its bound" in est.reason)
    assert second.cor.value == pytest.approx(res.truth["pulses"][1]["cor"], abs=0.03)
    assert second.k_contact.ci[0] <= res.truth["surface"]["contact_stiffness_n_per_m"] <= second.k_contact.ci[1]


def test_without_a_command_the_contact_law_follows_the_window():
    """Contact mode, no command, no vehicle file: the feed-forward saturates at u_max
    (15 N) for 30 ms, then the controller's contact law pushes toward F_d. Fitted from no
    push with a constant after the window, the 1.6 s contact came out a slack, damped
    spring: K_t 82% low, e_s 0.21 for 0.33, both far outside their intervals. Started
    near u_max too, with the contact law's PI (its F_d fitted, held to the vehicle's)
    after the window, both hold, and the fit's command there follows the controller's.
    (Sweep flight 248.)"""
    res = simulated(SWEEP_FLIGHTS["248"])
    logged = res.flight.signals.pop("command")
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est, surface = an.pulses[0], res.truth["surface"]
    fit = est.fit
    assert est.pulse.held and fit.trajectory.law == "contact"
    k_t, e_s = surface["contact_stiffness_n_per_m"], surface["cor_surface"]
    assert est.k_contact.value == pytest.approx(k_t, rel=0.1)
    assert est.k_contact.ci[0] <= k_t <= est.k_contact.ci[1]
    assert est.cor_surface.value == pytest.approx(e_s, abs=0.03)
    assert est.cor_surface.ci[0] <= e_s <= est.cor_surface.ci[1]
    ticks = np.arange(fit.t_exit + 0.005, fit.t0 + 0.15, 0.002)
    fitted = fit.trajectory.state_at(ticks)[0][:, U]
    flown = logged.values[np.searchsorted(logged.t, ticks, side="right") - 1]
    assert np.max(np.abs(fitted - flown)) < 0.5 < np.ptp(flown)  # the law's own change, followed


def test_with_no_contact_time_the_controller_retreats_after_the_window():
    """An exploratory flight's task has no contact time: at the window's end the
    controller passes through `contact` to `retreat` at once (physics.md §4), so the law
    flown after it is the retreat's, not the contact PI. Fitted with the contact law, the
    CoR of this 57-sample cardboard pulse came out 0.34 for 0.24. (Sweep flight 73.)"""
    res = simulated(SWEEP_FLIGHTS["73"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    assert vehicle.controller.contact_time_s == 0.0
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est = an.pulses[0]
    assert est.fit.t_exit is not None and est.fit.trajectory.law == "approach"
    assert est.cor.value == pytest.approx(res.truth["pulses"][0]["cor"], abs=0.02)


def test_a_fit_without_an_uncertainty_gives_no_numbers():
    """A fit whose K_t or ζ lost its variance (pinv gives a parameter the Jacobian lost
    none) would show a zero-width interval: it is no estimate. Nor is one whose residual
    is ten times the noise and over 1% of the pulse's peak."""
    from inspectfly_logs.analysis.estimate import _rejected_fit

    _, an = sim_and_analyze({"surface": {"material": "wood"}, "flight": {"seed": 1}})
    fit = an.pulses[0].fit
    noise, peak = an.segmentation.noise_n, an.pulses[0].peak_force_n
    assert _rejected_fit(fit, None, noise, peak) is None
    cov = fit.cov.copy()
    cov[0, :] = cov[:, 0] = 0.0
    assert "uncertainty" in _rejected_fit(replace(fit, cov=cov), None, noise, peak)
    # a residual of 20 times the noise: no estimate, unless it is under 1% of the peak
    misfit = replace(fit, rms_n=20.0 * max(noise, 1e-3))
    assert "does not fit this pulse" in _rejected_fit(misfit, None, noise, 50.0 * misfit.rms_n)
    assert _rejected_fit(misfit, None, noise, 200.0 * misfit.rms_n) is None


def test_without_a_command_an_intervals_width_is_the_fits_own():
    """Without a command or the actuator lag, one contact-mode concrete pulse reported
    `e_s` 0.8680 in [0.8680, 0.8681] for 0.876: its ζ shared a direction with the touch
    time, which the raw pseudo-inverse cut. (Sweep flight 55.)"""
    res = simulated(SWEEP_FLIGHTS["55"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    e_s, k_t = res.truth["surface"]["cor_surface"], res.truth["surface"]["contact_stiffness_n_per_m"]
    assert len(an.pulses) == 4
    for est in an.pulses:
        assert est.cor_surface.ci[0] <= e_s <= est.cor_surface.ci[1]
        assert est.k_contact.ci[0] <= k_t <= est.k_contact.ci[1]


def test_a_touch_soon_after_a_bounce_meets_the_surface_still_relaxing():
    """A soft surface comes back from a bounce over a few c_t/K_t (18 ms on this
    cardboard): a contact 45 ms after one met it still deformed by 47 µm, a third of
    its first force. Fitted as if relaxed, ζ came out 9% high and `e_s` 0.2815 in
    [0.2777, 0.2853] for 0.3068. (Sweep flight 48, its command logged.)"""
    from inspectfly_logs.analysis.estimate import surface_relaxing

    res = simulated(SWEEP_FLIGHTS["48"])
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    e_s = res.truth["surface"]["cor_surface"]
    index = next(i for i, p in enumerate(an.pulses) if abs(p.t_onset - 7.880) < 0.002)
    est = an.pulses[index]
    assert est.pulse.held
    assert surface_relaxing(an.pulses, index, an.model.mass, an.segmentation.noise_n) is not None
    assert est.cor_surface.ci[0] <= e_s <= est.cor_surface.ci[1]
    assert est.cor_surface.value == pytest.approx(e_s, abs=0.005)


def test_a_surface_still_coming_back_may_catch_a_leaving_tool():
    """Foam relaxes over c_t/K_t = 125 ms: 19 ms after a bounce it caught up with the
    tool, which was already leaving (v⁻ −12 mm/s against a deformation of 1.8 mm).
    Fitted as relaxed, v⁻ stopped at its bound of 1 mm/s; with the deformation but v⁻
    held above zero, `e_s` came out 0.41 ± 0.04 for 0.11, K_t twice the truth's.
    (Sweep flight 289, its command logged.)"""
    res = simulated(SWEEP_FLIGHTS["289"])
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    surf = res.truth["surface"]
    est = next(p for p in an.pulses if abs(p.t_onset - 2.606) < 0.003)
    assert est.pulse.held and est.fit is not None
    assert est.fit.v_in < 0
    assert est.cor_surface.ci[0] <= surf["cor_surface"] <= est.cor_surface.ci[1]
    assert est.k_contact.ci[0] <= surf["contact_stiffness_n_per_m"] <= est.k_contact.ci[1]
    # the touch before it (v⁻ −3 mm/s, the truth's CoR none) reports none either, and why
    caught = next(p for p in an.pulses if abs(p.t_onset - 2.548) < 0.003)
    assert caught.cor.value is None and "not approaching" in caught.cor.reason


def test_a_held_damped_contact_is_fitted_from_a_soft_start_too():
    """Sweep flight 99 (foam, contact mode, a 391 ms impact window drawn), its command
    logged, τ_a the defaults': the held contact's force peaks at the touch (c_t·v⁻) and
    decays, so its peak tells no period; the fit started at the 2 ms floor's stiffness
    and stopped at a stiff damper (ζ 5.2, `K_t` 1.8e5 N/m for 1224, `e_s` 0.009 for
    0.15, each interval under 1%)."""
    res = simulated(SWEEP_FLIGHTS["99"])
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    surf = res.truth["surface"]
    est = next(p for p in an.pulses if p.pulse.held)
    assert est.fit is not None and est.fit.zeta < 2.0
    assert est.cor_surface.ci[0] <= surf["cor_surface"] <= est.cor_surface.ci[1]
    assert est.k_contact.ci[0] <= surf["contact_stiffness_n_per_m"] <= est.k_contact.ci[1]
    assert est.k_contact.value == pytest.approx(surf["contact_stiffness_n_per_m"], rel=0.15)


def test_a_fit_that_strains_its_actuator_lag_widens_its_interval():
    """Sweep flight 77 (drywall, contact mode), no command, the vehicle's τ_a (5.5 ms
    ± 15%): after two bounces the tool comes back under the contact law and stays. The
    model's thrust (a step at F_on, the window, then the law) misfits that touch, and
    its fit took τ_a to its 1 ms bound, 11σ off its prior; the samples' χ² did not show
    it, and `e_s` came out 0.550 in [0.545, 0.555] for 0.523. Scaled by that prior's
    χ², its interval holds the truth; the bounces' fits, unstrained, are as they were."""
    res = simulated(SWEEP_FLIGHTS["77"])
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    e_s = res.truth["surface"]["cor_surface"]
    held = [p for p in an.pulses if p.pulse.held]
    assert len(held) == 2
    for est in held:
        strain = np.log(est.fit.actuator_lag_s / an.model.actuator_lag) / an.model.actuator_lag_sigma
        assert abs(strain) > 3.0
        assert est.cor_surface.ci[0] <= e_s <= est.cor_surface.ci[1]
    for est in an.pulses:
        if not est.pulse.held:
            assert est.cor_surface.ci[1] - est.cor_surface.ci[0] < 0.025


def test_a_logged_commands_pulse_carries_what_it_tells_of_the_actuator_lag():
    """Sweep flight 48 (cardboard, four bounces and two held contacts), a command logged:
    the force's answer to the command's known steps tells τ_a to 1%, where its prior
    (the log's measured lag) allows 11%, and the bounces' intervals carry the fit's own
    posterior, holding the truth. Without the command (the vehicle file's controller
    replayed: its own misfit) each fit keeps the prior."""
    res = simulated(SWEEP_FLIGHTS["48"])
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    e_s, k_t = res.truth["surface"]["cor_surface"], res.truth["surface"]["contact_stiffness_n_per_m"]
    bounces = [p for p in an.pulses if not p.pulse.held and p.fit is not None]
    assert len(bounces) == 4
    for est in bounces:
        assert est.fit.lag_sigma < 0.25 * an.model.actuator_lag_sigma
        assert est.cor_surface.ci[0] <= e_s <= est.cor_surface.ci[1]
        assert est.k_contact.ci[0] <= k_t <= est.k_contact.ci[1]
    del res.flight.signals["command"]
    replayed = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    fits = [p.fit for p in replayed.pulses if p.fit is not None]
    assert fits and all(f.lag_sigma == pytest.approx(replayed.model.actuator_lag_sigma, rel=1e-6) for f in fits)


def test_a_strained_fit_is_still_held_to_the_velocitys_approach_speed():
    """Sweep flight 248 (cardboard, contact mode), no command, τ_a the defaults': the
    held contact's first fits miss it (residuals 30 times the noise), τ_a at its 1 ms
    bound (5.8σ from the defaults' 10 ms). That strain widens their interval, and at
    the widened v⁻ sigma the fit no longer seemed far from the velocity's level, so it
    was not refitted with v⁻ held to it: `K_t` came out 16% of the truth's."""
    res = simulated(SWEEP_FLIGHTS["248"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est = next(p for p in an.pulses if p.pulse.held)
    assert est.fit.v_prior is not None
    k_t = res.truth["surface"]["contact_stiffness_n_per_m"]
    assert est.k_contact.value == pytest.approx(k_t, rel=0.1)
    assert est.k_contact.ci[0] <= k_t <= est.k_contact.ci[1]


def test_a_held_contact_fits_its_disturbance_drifting_over_the_window():
    """The slow disturbance (σ 0.13 N over 0.9 s here) drifts over a held contact's
    0.15 s window. Fitted as a constant, this foam contact's `e_s` came out 0.2409 in
    [0.2397, 0.2421] for 0.2442, with its command and actuator lag known; its drift is
    fitted too now. (Sweep flight 9.)"""
    res = simulated(SWEEP_FLIGHTS["9"])
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    surf = res.truth["surface"]
    est = next(p for p in an.pulses if p.pulse.held)
    assert est.fit is not None and est.fit.disturbance_slope is not None
    assert est.cor_surface.ci[0] <= surf["cor_surface"] <= est.cor_surface.ci[1]
    assert est.k_contact.ci[0] <= surf["contact_stiffness_n_per_m"] <= est.k_contact.ci[1]
    assert est.cor_surface.value == pytest.approx(surf["cor_surface"], abs=0.01)


def test_a_held_contact_after_a_bounce_fits_its_push_before_from_every_start():
    """Without a command, a contact that follows a bounce is fitted again with the push
    before its touch free. Started from the fit without it (its nested optimum), the
    held drywall contacts of this flight stopped in another minimum: `e_s` 0.45 for
    0.52 outside its interval, `K_t` 23% high outside its own; the four starts find
    the truth's: 0.51 and 0.55 (each ± 0.06). (Sweep flight 37.)"""
    res = simulated(SWEEP_FLIGHTS["37"])
    del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=False)
    surf = res.truth["surface"]
    held = [p for p in an.pulses if p.pulse.held and p.fit is not None and p.fit.before_free]
    assert held
    for est in held:
        assert est.cor_surface.ci[0] <= surf["cor_surface"] <= est.cor_surface.ci[1]
        assert est.k_contact.ci[0] <= surf["contact_stiffness_n_per_m"] <= est.k_contact.ci[1]
        assert est.cor_surface.value == pytest.approx(surf["cor_surface"], abs=0.04)


@pytest.fixture(scope="module")
def flight_108():
    """Sweep flight 108 (cardboard, contact mode) as most logs come: no command, no
    vehicle file (the defaults' actuator lag)."""
    res = simulated(SWEEP_FLIGHTS["108"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    return res, analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)


def test_a_held_push_widens_by_the_fit_with_the_law_change_it_hardly_told_from(flight_108):
    """Without a command or the vehicle's file, a held push past the impact window fits
    about as well (χ² 1.0 apart) with and without the thrust changing at the window's
    end. Chosen without it, `e_s` was 0.392 at ±0.015 for the truth's 0.366, and `K_t`
    13% high at ±3%; the other fit's Akaike weight (0.37) and its shift widen both:
    `e_s` holds the truth, and `K_t` the other fit's value (the truth, 5% beyond it,
    not: its lower bound is 3% above)."""
    res, an = flight_108
    surf = res.truth["surface"]
    held = [p for p in an.pulses if p.pulse.held]
    assert len(held) == 2
    for est in held:
        alt = est.fit.alternative
        assert alt is not None and 0.2 < alt.weight < 0.5
        assert est.cor_surface.ci[0] <= surf["cor_surface"] <= est.cor_surface.ci[1]
        assert est.k_contact.ci[0] <= np.exp(alt.params[0]) <= est.k_contact.ci[1]
        assert est.k_contact.ci[1] / est.k_contact.ci[0] > 1.15


def test_a_clear_choice_of_thrust_levels_keeps_its_interval(flight_108):
    """Where the samples choose (χ² thousands apart, as for this flight's bounces past
    the window), the other fit's weight is nil and the chosen interval is its own."""
    from inspectfly_logs.analysis.estimate import _better, _chi2

    _, an = flight_108
    fit = next(p for p in an.pulses if not p.pulse.held and p.fit is not None).fit
    worse = replace(fit, rms_n=fit.rms_n * 10.0, params=fit.params[:-1], cov=fit.cov * 4.0, alternative=None)
    assert _chi2(worse, 0.03) > _chi2(fit, 0.03) + 1000
    assert _better(worse, fit, 0.03) is fit


def test_a_held_push_that_fits_a_damper_at_the_noise_tries_the_softer_starts():
    """A held foam contact (drawn-window sweep flight 269, e_s 0.109): the first start ran
    to a damper that fits within the noise, and the fit stopped there, before the softer
    starts (`fit_pulse`'s `softer`) it exists for. With the defaults' vehicle the damper
    reached ζ's bound and the pulse had no estimate; with the vehicle file, ζ 3.8 gave
    e_s 0.016 in [0.003, 0.064]. The softer start's spring fits better (χ² 39.2 against
    42.5) and holds the truth either way."""
    from inspectfly_logs.analysis.pulse_fit import OVERDAMPED_ZETA

    res = simulated(SWEEP_FLIGHTS["269-drawn"])
    truth = res.truth["surface"]["cor_surface"]
    own = res.scenario.vehicle
    defaults = user_vehicle(res)
    for vehicle, from_file in ((own, True), (defaults, False)):
        an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=from_file)
        (held,) = [p for p in an.pulses if p.pulse.held]
        assert held.fit is not None and held.fit.zeta < OVERDAMPED_ZETA
        assert held.cor_surface.ci[0] <= truth <= held.cor_surface.ci[1]


def test_the_level_before_a_touch_is_read_at_the_velocitys_lag_and_after_the_law_change(monkeypatch):
    """Sweep flight 198's second approach, no command. The velocity's level before a
    touch (`_velocity_level`, which a no-command fit's v⁻ is held to where they
    disagree) was read at lag 0 in the first pass: the 19 ms estimator's speed of 19 ms
    before, 0.005 m/s at the second touch for 0.022. And over 100 ms back, across the
    law change 28 ms before the third touch: 0.005 ± 0.002 m/s for 0.026, and the fit
    held to it ran its damping to the bound."""
    import inspectfly_logs.analysis.estimate as estimate

    calls = []
    level = estimate._velocity_level

    def recorded(vel, t_onset, lag, since):
        out = level(vel, t_onset, lag, since)
        calls.append((t_onset, lag, out))
        return out

    monkeypatch.setattr(estimate, "_velocity_level", recorded)
    _, an = _second_approach_of_198()
    second = [(lag, out) for t_onset, lag, out in calls if abs(t_onset - 8.17) < 0.005]
    third = [out for t_onset, _, out in calls if abs(t_onset - 8.414) < 0.003]
    assert second and all(lag > 0.01 for lag, _ in second)
    assert third and all(out is None for out in third)  # no samples since the law change set in
    assert not any("disagreed with the velocity" in n for p in an.pulses for n in p.notes)


def test_a_slow_soft_bounce_fits_the_disturbances_drift():
    """Drawn sweep flight 294 (foam, command logged): a 270 ms bounce under a slow
    random disturbance. Fitted as a constant, the drift over the pulse came out in the
    surface: `K_t` 416 in [387, 447] N/m for 530, `e_s` 0.122 ± 0.004 for 0.135."""
    res = simulated(SWEEP_FLIGHTS["294-drawn"])
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    est, surface = an.pulses[0], res.truth["surface"]
    lo, hi = est.k_contact.ci
    assert lo <= surface["contact_stiffness_n_per_m"] <= hi
    lo, hi = est.cor_surface.ci
    assert lo <= surface["cor_surface"] <= hi
    assert est.fit.disturbance_slope is not None


def test_a_pulse_the_model_does_not_fit_gives_no_numbers():
    """Drawn sweep flight 248: a held cardboard contact, no command, no vehicle file. The
    model's thrust cannot make it: the best fit's residual is 147 times the noise
    floor, with K_t 52 times the truth inside ±50% (its covariance scaled by χ²/ν). Such
    a fit is no estimate: K_t and e_s are null, and the reason says why (a held
    contact has no CoR anyway)."""

    res = simulated(SWEEP_FLIGHTS["248-drawn"])
    del res.flight.signals["command"]
    vehicle = user_vehicle(res)
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est = an.pulses[0]
    assert est.pulse.held
    for value in (est.k_contact, est.cor_surface):
        assert value.value is None and "does not fit this pulse" in value.reason
