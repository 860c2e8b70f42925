"""The velocity fit, the log's velocity lag and the push before a touch (velocity_fit.py)."""

from dataclasses import replace

import numpy as np
import pytest
from analysis_helpers import SWEEP_FLIGHTS, sim_and_analyze, simulated, truth_pulse

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library


def _velocity(t: np.ndarray, push, mass: float):
    """A velocity signal from rest at t[0], the push integrated finely (no drag)."""
    from inspectfly_logs.flight import Signal

    fine = np.linspace(t[0], t[-1], 200001)
    v = np.concatenate([[0.0], np.cumsum(0.5 * (push(fine[1:]) + push(fine[:-1])) * np.diff(fine))]) / mass
    return Signal(np.round(t * 1e9).astype(np.int64), np.interp(t, fine, v), "", "velocity")


def test_the_push_before_a_touch_is_read_past_the_feed_forwards_tail():
    """As on sweep flight 235's third bounces: the touch before held 15 N of feed-forward
    until its impact window's end, 31 ms before this touch, and the thrust fell from
    there through the actuator lag to the approach law's 2 N. A line through the
    velocity gives the mean push over its span (here 9.0 N for 2.6 N); with the tail's
    own column, the push at the touch."""
    from inspectfly_logs.analysis.pulse_fit import VehicleModel
    from inspectfly_logs.analysis.velocity_fit import thrust_before

    vm = VehicleModel(mass=2.88, tool_stiffness=9.5e4, drag=0.0, actuator_lag=0.01)
    t_law, t_onset = 0.0, 0.031

    def push(x):
        return np.where(x < t_law, 15.0, 2.0 + 13.0 * np.exp(-(x - t_law) / vm.actuator_lag))

    vel = _velocity(np.arange(-0.1, 0.05, 1 / 186.0), push, vm.mass)
    at_touch = float(push(np.array(t_onset)))
    mean, sigma = thrust_before(vel, t_onset, t_law - 0.02, vm, 0.0, t_law)
    assert mean == pytest.approx(at_touch, abs=0.15) and sigma < 2.0  # the defaults' τ_a: ±40%
    _, known = thrust_before(vel, t_onset, t_law - 0.02, replace(vm, actuator_lag_sigma=0.15), 0.0, t_law)
    assert known < 0.6 * sigma
    line, _ = thrust_before(vel, t_onset, t_law - 0.02, vm, 0.0)
    assert line > at_touch + 3.0  # the mean over the span, the tail's in it
    steady, _ = thrust_before(vel, t_onset, t_law - 0.02, vm, 0.0, t_onset + 0.01)  # still in the window
    assert steady == pytest.approx(line)


def test_a_slow_velocity_estimator_still_tells_the_push_before_a_touch():
    """At 50 Hz there are three samples in the 60 ms before a touch, too few for a line:
    the line spans six of the estimator's intervals instead (sweep flight 45: no line,
    and a push of 8.8 N fitted for 0.7 N)."""
    from inspectfly_logs.analysis.pulse_fit import VehicleModel
    from inspectfly_logs.analysis.velocity_fit import thrust_before

    vm = VehicleModel(mass=2.0, tool_stiffness=2e4, drag=0.0, actuator_lag=0.01)
    vel = _velocity(np.arange(0.0, 1.0, 0.02), lambda x: np.full_like(x, 0.7), vm.mass)
    mean, sigma = thrust_before(vel, 0.9, 0.5, vm, 0.0)
    assert mean == pytest.approx(0.7, abs=0.01) and sigma < 0.05


def test_the_logs_velocity_lag_carries_its_uncertainty():
    """The pooled lag is an estimate: its σ (the pooled χ²'s curvature, never under the
    grid's step) is carried into v⁻ where the velocity drops fast after the touch."""
    from inspectfly_logs.analysis.estimate import estimate_pulse
    from inspectfly_logs.analysis.velocity_fit import VELOCITY_LAG_SIGMA_FLOOR_S, fit_velocity, pooled_velocity_lag

    spec = {"surface": {"material": "drywall"}, "flight": {"seed": 12},
            "controller": {"approaches": 2, "hits_per_approach": 2, "hover_between_s": 0.6},
            "sensors": {"velocity_lag_s": 0.015}}
    res, an = sim_and_analyze(spec)
    first = [estimate_pulse(an.flight, an.segmentation, i, an.model) for i in range(len(an.pulses))]
    pooled = pooled_velocity_lag(e.velocity_fit for e in first)  # over the first pass's lag grids
    assert pooled is not None and pooled.sigma >= VELOCITY_LAG_SIGMA_FLOOR_S
    assert abs(pooled.lag - 0.015) < 3 * pooled.sigma + 0.001
    est, vel = an.pulses[0], an.flight.get("velocity")
    args = (vel, est.fit, an.model, None, est.t_onset - 0.3, est.t_separation + 0.3, np.array([pooled.lag]))
    held, carried = fit_velocity(*args), fit_velocity(*args, lag_sigma=0.002)
    assert carried.v_in == held.v_in and carried.cov[0, 0] > held.cov[0, 0]


def _velocity_z(spec: dict, keep_command: bool = True) -> list[tuple[bool, float, float]]:
    """Each pulse's (held, velocity fit's v⁻ less the truth's in its σ, the fit's RMS residual)."""
    res = simulated(spec)
    if not keep_command:
        del res.flight.signals["command"]
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    out = []
    for est in an.pulses:
        truth = truth_pulse(res, est.t_onset)
        fit = est.velocity_fit
        if fit is not None and abs(truth["t_onset"] - est.t_onset) < 0.01:
            out.append((est.pulse.held, (fit.v_in - truth["approach_velocity_mps"]) / np.sqrt(fit.cov[0, 0]), fit.rms))
    return out


def test_a_held_contacts_velocity_fit_holds_the_contact_force():
    """A held contact's velocity was fitted with the contact force left out after the
    touch (its fit never separates) and over the whole contact: on cardboard with a
    command its v⁻ lay 18σ from the truth, RMS (validation log_019's held foam, 34σ).
    Now the force is in, as far as the force fit saw it."""
    held = []
    for seed in (0, 1, 2):
        spec = {"surface": {"material": "cardboard"}, "flight": {"seed": seed, "mode": "contact"},
                "disturbance": {"sigma_n": 0.12, "tau_s": 0.5}, "sensors": {"velocity_rate_hz": 200.0}}
        held += [(z, rms) for is_held, z, rms in _velocity_z(spec) if is_held]
    assert len(held) == 3
    assert all(abs(z) < 5.0 for z, _ in held)
    assert all(rms < 2 * 0.005 for _, rms in held)  # the model fits: the residual is the sensor's noise


def test_the_velocity_fit_carries_the_disturbances_drift():
    """The slow disturbance (σ 0.12 N, 0.5 s) drifts over the velocity fit's 0.3 s before
    and after a bounce; fitted as a constant, drywall bounces with a command had their v⁻
    4σ from the truth, RMS. With its drift (held to DISTURBANCE_PRIOR_N over the window)
    and the pulse's own lag's σ: 1.7σ."""
    z = []
    for seed in (0, 1, 2):
        spec = {"surface": {"material": "drywall"}, "flight": {"seed": seed},
                "disturbance": {"sigma_n": 0.12, "tau_s": 0.5}, "sensors": {"velocity_rate_hz": 200.0}}
        z += [zi for _, zi, _ in _velocity_z(spec)]
    assert len(z) == 3 and float(np.sqrt(np.mean(np.square(z)))) < 2.5


def test_a_pulses_own_velocity_lag_carries_its_uncertainty(monkeypatch):
    """With no log's lag (one pulse), the lag the pulse's own χ² picks is uncertain too,
    and its v⁻ carries that as it carries the log's: wider than with the lag taken as
    exact (three 200 Hz bounces of our simulator: v⁻ 1.3σ off, RMS, without it)."""
    from inspectfly_logs.analysis import velocity_fit
    from inspectfly_logs.analysis.velocity_fit import VELOCITY_LAGS, VelocityLag, best_lag, fit_velocity

    res, an = sim_and_analyze({"surface": {"material": "drywall"}, "flight": {"seed": 1}})
    est, vel = an.pulses[0], an.flight.get("velocity")
    args = (vel, est.fit, an.model, None, est.t_onset - 0.3, est.t_separation + 0.3, VELOCITY_LAGS)
    carried = fit_velocity(*args)
    monkeypatch.setattr(velocity_fit, "lag_of", lambda lags, chi2: VelocityLag(best_lag(lags, chi2), 0.0))
    exact = fit_velocity(*args)
    assert exact.v_in == carried.v_in and exact.lag == carried.lag
    assert carried.cov[0, 0] > 1.1 * exact.cov[0, 0]


def test_the_velocitys_approach_speed_leans_on_the_force_fit_it_is_given():
    """Drawn sweep flight 203 (cardboard, ζ 0.49, 281 Hz force, 82 Hz velocity, its
    vehicle file's controller replayed for the missing command). The damped touch's
    force steps to 43 N between two samples, and the fit put the touch 0.7 ms early, its
    impulse 3% high. The velocity fit takes that force as its known input, so the
    samples after the pulse gave a v⁻ 2% high too; counted as a measure independent of
    the force fit, it confirmed the fit's: v⁻ 5.6σ off, the CoR 3σ."""
    from inspectfly_logs.replay.replay import replayed_command

    res = simulated(SWEEP_FLIGHTS["203-drawn"])
    del res.flight.signals["command"]
    command, _ = replayed_command(res.flight, res.scenario.vehicle)
    res.flight.signals["replayed_command"] = command
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    est, tp = an.pulses[0], res.truth["pulses"][0]
    lo, hi = est.approach_velocity.ci
    assert lo <= tp["approach_velocity_mps"] <= hi
    lo, hi = est.cor.ci
    assert lo <= tp["cor"] <= hi and hi - lo < 0.05
    assert est.velocity_fit.beta > 0.3  # half the fit's Δv error reaches the velocity's v⁻


def test_a_velocity_window_from_after_the_touch_still_reads_v_minus_at_the_touch():
    """The window starts where the push before has settled, which may be after the touch
    (a touch soon after another's impact window). The grid then starts at the touch:
    from the window's start, v⁻'s row was negative and it was read off the grid's far end
    (here −0.074 m/s for 0.181)."""
    from inspectfly_logs.analysis.velocity_fit import fit_velocity

    spec = {"surface": {"material": "drywall"}, "flight": {"seed": 1}, "sensors": {"velocity_rate_hz": 1000.0}}
    res, an = sim_and_analyze(spec)
    est, vel = an.pulses[0], an.flight.get("velocity")
    v_in = truth_pulse(res, est.t_onset)["approach_velocity_mps"]
    lag = np.array([est.velocity_fit.lag])
    late = fit_velocity(vel, est.fit, an.model, None, est.fit.t0 + 0.002, est.t_separation + 0.3, lag)
    assert late is not None and abs(late.v_in - v_in) < 0.05 * v_in
