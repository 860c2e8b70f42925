"""The whole-pulse fit: its touch, its thrust's starts, its derivatives against the flown model (pulse_fit.py)."""

from dataclasses import replace

import numpy as np
import pytest
from analysis_helpers import SWEEP_FLIGHTS, foam_250, simulated, truth_pulse, user_vehicle

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library


def test_a_touch_on_its_intervals_earlier_end_is_looked_for_before_it():
    """Drawn-window sweep flight 215: concrete chatter (1 cm/s touches under a 2 N push)
    through a 365 Hz filter at 1.5 kHz. A small pulse's first clear sample comes late, and
    the starts' sample intervals end a sample or two before it: fits at the noise stopped
    with the touch on their interval's earlier end, 0.4–0.5 of a sample late, and made
    up for it with a faster v⁻ and more damping. Now the interval before is fitted too,
    from that fit."""
    res = simulated(SWEEP_FLIGHTS["215-drawn"])
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library())
    period = 1.0 / SWEEP_FLIGHTS["215-drawn"]["sensors"]["force_rate_hz"]
    e_s = res.truth["surface"]["cor_surface"]
    for onset, e_s_before in ((3.741, 0.8948), (9.107, 0.8999)):
        est = next(p for p in an.pulses if abs(p.t_onset - onset) < 0.002)
        truth = truth_pulse(res, onset)
        assert abs(est.fit.t0 - truth["t_onset"]) < 0.15 * period  # (0.48 and 0.38 of a sample late)
        assert abs(est.cor_surface.value - e_s) < abs(e_s_before - e_s) - 0.005


def test_the_impact_window_is_read_off_the_logged_state():
    """Its exit less its entry: the state topic's own delay cancels."""
    from inspectfly_logs.analysis.pulse_fit import impact_window
    from inspectfly_logs.flight import Signal

    t = np.arange(0.0, 1.0, 0.002) + 0.006  # a 6 ms delay on every message
    codes = np.where((t >= 0.506) & (t < 0.626), 2, 1)
    state = Signal(np.round(t * 1e9).astype(np.int64), codes, "", "state")
    assert impact_window(state, 0.502, 0.03) == pytest.approx(0.12, abs=1e-9)
    assert impact_window(state, 0.2, 0.03) == 0.03  # no entry near that onset: the vehicle's
    assert impact_window(None, 0.502, 0.03) == 0.03


def test_the_state_after_the_impact_window_is_the_one_the_controller_ran():
    """The logged state a tick and a half after `impact` ends: a `contact` without a task
    time lasts one tick before `retreat` (physics.md §4), and the retreat law is the one
    that pushes."""
    from inspectfly_logs.analysis.pulse_fit import impact_exit
    from inspectfly_logs.flight import ControllerState, Signal

    t = np.arange(0.0, 1.5, 0.002)

    def states(contact_until: float) -> Signal:
        codes = np.select([t < 1.0, t < 1.03, t < contact_until], [1, 2, 3], 4)
        return Signal(np.rint(t * 1e9).astype(np.int64), codes.astype(np.uint8), "", "state")

    window, after = impact_exit(states(1.032), 1.0, 0.002)
    assert window == pytest.approx(0.03, abs=1e-9) and after == ControllerState.RETREAT
    assert impact_exit(states(1.4), 1.0, 0.002)[1] == ControllerState.CONTACT
    assert impact_exit(states(1.4), 0.5, 0.002) is None  # no impact near that onset
    ended = states(1.032)
    ended = Signal(ended.t_ns[ended.t < 1.031], ended.values[ended.t < 1.031], "", "state")
    assert impact_exit(ended, 1.0, 0.002)[1] is None  # the log ends on the one tick of `contact`


def test_a_parameter_with_a_small_scale_keeps_its_variance():
    """The fits' parameters span twenty decades. On the raw normal matrix the
    pseudo-inverse cut a direction that was only small, not lost, and gave it no
    variance; with each parameter's scale taken out it is the inverse."""
    from inspectfly_logs.analysis.pulse_fit import normal_inverse

    rng = np.random.default_rng(4)
    jac = rng.normal(size=(40, 4)) * np.array([1e-2, 1.0, 3e4, 1e9])
    jac[:, 1] += 0.999 * jac[:, 0] * 1e2  # two parameters nearly, not wholly, alike
    normal = jac.T @ jac
    exact = np.linalg.inv(normal)
    assert np.allclose(np.diag(normal_inverse(normal)), np.diag(exact), rtol=1e-6)
    assert np.diag(np.linalg.pinv(normal))[0] < 1e-3 * exact[0, 0]  # what the raw pseudo-inverse gave
    lost = normal.copy()
    lost[3, :] = lost[:, 3] = 0.0  # a parameter with no effect at all keeps none
    assert normal_inverse(lost)[3, 3] == 0.0


def test_a_push_is_tried_once_from_the_best_start(monkeypatch):
    """Where no start from no push reaches the noise, one more start, with the push,
    from the best of them (four, one from each, cost a contact log's analysis half as
    much again: 16.5 s against 11 s for one validation log). Sweep flight 248's
    contact-mode feed-forward is still found
    (`test_without_a_command_the_contact_law_follows_the_window`)."""
    from inspectfly_logs.analysis import estimate, pulse_fit

    fits: list[list[float]] = []
    real_fit, real_lsq = estimate.fit_pulse, pulse_fit.least_squares

    def fit_pulse(*args, **kw):
        fits.append([])
        return real_fit(*args, **kw)

    def least_squares(fun, x0, *args, **kw):
        fits[-1].append(float(x0[5]))  # the start's push: the thrust the step tends to
        return real_lsq(fun, x0, *args, **kw)

    monkeypatch.setattr(estimate, "fit_pulse", fit_pulse)
    monkeypatch.setattr(pulse_fit, "least_squares", least_squares)
    monkeypatch.setenv("INSPECTFLY_JOBS", "1")  # the fits in this process, where the probe sees them
    res = simulated(SWEEP_FLIGHTS["248"])
    del res.flight.signals["command"]
    vehicle = res.scenario.vehicle
    vehicle = replace(vehicle, vehicle=replace(vehicle.vehicle, actuator_lag_s=0.01))
    analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    u_max = vehicle.controller.max_force_n
    pushed = [starts for starts in fits if len(starts) > 1 and any(x > 0.5 * u_max for x in starts)]
    assert pushed  # this flight's held pulse needs it
    for starts in pushed:
        assert len(starts) == 5 and [x > 0.5 * u_max for x in starts] == [False] * 4 + [True]


@pytest.mark.parametrize("flight, command", [("248", False), ("48", True), ("9", True), ("37", False),
                                             ("foam-250", False), ("foam-250-no-velocity", False)])
def test_the_fits_jacobian_is_its_residuals_derivative(monkeypatch, flight, command):
    """The fit's Jacobian takes its tangent parameters' columns (v⁻, the touch time t0,
    the thrust's or the disturbance's levels, the disturbance's drift) from the
    derivatives the flight carries, the filter's from the same flight: each equals the
    forward difference of the residuals (scipy's '2-point'), under the contact law
    without a command (248), with a surface still relaxing (48: t0 moves its
    deformation, and the logged thrust keeps its times), a held contact's drift (9: t0
    moves the drift's steps) and a push before the touch (37). t0's column also moves
    the touch's force step through the sensor's filter, and every column moves the
    separation, a node of the filter's grid (48, 37); each of those parts, left out,
    fails a case here. After the window of a 250 Hz foam pulse the approach law feeds
    back the logged velocity (`foam-250`): a₂'s column carries it; with no velocity
    logged, the model's, whose derivatives it carries too (`foam-250-no-velocity`); the law itself is
    chosen by the measured force (by the model's, flight 37's fit sat on the choice:
    its residuals jumped between x and x + 1e-8·v⁻). Where a fit's filter is so fast
    that t0's step is held under its τ, scipy's step is no reference for that column:
    the next test checks it."""
    from scipy.optimize._numdiff import approx_derivative

    from inspectfly_logs.analysis import pulse_fit

    real = pulse_fit.least_squares
    checked: list[float] = []
    sample = 0.0  # the force's sample interval

    def comparing(fun, x0, jac, bounds, **kwargs):
        res = real(fun, x0, jac, bounds, **kwargs)
        given = jac(res.x)

        numeric = approx_derivative(lambda x: fun(x, tangents=False), res.x, method="2-point", bounds=bounds)
        scale = np.abs(numeric).max(axis=0) + 1e-12
        miss = np.abs(given - numeric).max(axis=0) / scale
        t0, lo, hi = float(res.x[3]), float(bounds[0][3]), float(bounds[1][3])
        if pulse_fit._forward_step(t0, lo, hi, pulse_fit.TOUCH_STEP_SHARE * res.x[pulse_fit.FILTER_X] * sample) != (
                pulse_fit._forward_step(t0, lo, hi)):
            miss[3] = 0.0  # t0's step held under the filter's τ: against a finer difference (the test below)
        checked.append(float(miss.max()))
        return res

    monkeypatch.setattr(pulse_fit, "least_squares", comparing)
    monkeypatch.setenv("INSPECTFLY_JOBS", "1")  # the fits in this process, where the probe sees them
    res = simulated(SWEEP_FLIGHTS[flight] if flight in SWEEP_FLIGHTS else foam_250(3))
    sample = float(np.median(np.diff(res.flight.signals["force"].t)))
    if not command:
        res.flight.signals.pop("command")
    if flight.endswith("no-velocity"):
        res.flight.signals.pop("velocity")
    analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=command)
    # 2e-4: the differences' own error, a step times the second derivative, is 1e-4 of
    # t0's column on one of flight 37's fits (linear in the step: 8e-6 at a tenth of it),
    # whose touch meets a filter of a twentieth of a sample; a part left out is 1e-3 or more.
    assert checked and max(checked) < 2e-4


def fine_touch_column(fun, x: np.ndarray, bounds) -> np.ndarray:
    """The residuals' derivative by the touch time t0 (x[3]) over ±1e-11·t0 (one side at
    a bound of its sample interval): far under any filter's τ a fit reaches."""
    step = 1e-11 * max(1.0, abs(float(x[3])))
    up, down = x.copy(), x.copy()
    if x[3] + step <= bounds[1][3]:
        up[3] += step
    if x[3] - step >= bounds[0][3]:
        down[3] -= step
    return (fun(up, tangents=False) - fun(down, tangents=False)) / (up[3] - down[3])


def test_the_touchs_column_holds_where_the_filter_is_faster_than_a_difference_step(monkeypatch):
    """t0's column differences the touch's force step through the sensor's filter on one
    flight. Against a fit's filter gone to almost nothing (τ/h ~ 1e-4: τ under a µs) a
    step of √ε·t0 (0.16 µs at 10 s) is not small, the answer e^{−(t−t0)/τ} far from
    linear across it, and scipy's '2-point' difference (the test above) errs the same
    way. Against a central difference over 1e-11·t0 every fit's column holds to 2% on
    sweep flight 85 without a command (concrete; up to 51% off with the √ε step)."""
    from inspectfly_logs.analysis import pulse_fit

    real = pulse_fit.least_squares
    errors: list[float] = []

    def comparing(fun, x0, jac, bounds, **kwargs):
        res = real(fun, x0, jac, bounds, **kwargs)
        fine = fine_touch_column(fun, res.x, bounds)
        errors.append(float(np.linalg.norm(jac(res.x)[:, 3] - fine) / np.linalg.norm(fine)))
        return res

    monkeypatch.setattr(pulse_fit, "least_squares", comparing)
    monkeypatch.setenv("INSPECTFLY_JOBS", "1")  # the fits in this process, where the probe sees them
    res = simulated(SWEEP_FLIGHTS["85"])
    res.flight.signals.pop("command")
    analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=False)
    assert len(errors) >= 10 and max(errors) < 0.02, sorted(errors)[-5:]


@pytest.mark.parametrize("flight, command", [("248", False), ("48", True)])
def test_the_fits_land_where_scipys_least_squares_lands(monkeypatch, flight, command):
    """`core.solvers.least_squares` stands in for scipy's (whose import cost a median
    log more than its analysis): the flight's estimates are the same with either, to
    a hundredth of their intervals. (Not each start's fit: the two SVDs differ in their
    last bits, and a fit's path can part there. On flight 248 one start's of 11 ends
    in another minimum, its cost 3% apart; the best of the starts is the same.)"""
    import scipy.optimize

    from inspectfly_logs.analysis import pulse_fit

    def with_scipy(fun, x0, jac, bounds, **kwargs):
        return scipy.optimize.least_squares(fun, x0, jac=jac, bounds=bounds, x_scale="jac", **kwargs)

    res = simulated(SWEEP_FLIGHTS[flight])
    if not command:
        res.flight.signals.pop("command")
    ours = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=command)
    monkeypatch.setattr(pulse_fit, "least_squares", with_scipy)
    theirs = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=command)
    compared = 0
    for a, b in zip(ours.pulses, theirs.pulses, strict=True):
        for name in ("cor", "cor_surface", "k_contact", "approach_velocity"):
            ea, eb = getattr(a, name), getattr(b, name)
            assert (ea.value is None) == (eb.value is None), name
            if ea.value is not None and ea.ci is not None and eb.ci is not None:
                width = ea.ci[1] - ea.ci[0]
                assert abs(ea.value - eb.value) <= 0.01 * width, (name, ea, eb)
                assert max(abs(ea.ci[0] - eb.ci[0]), abs(ea.ci[1] - eb.ci[1])) <= 0.01 * width, (name, ea, eb)
                compared += 1
    assert compared >= 3


def test_a_fits_residuals_have_no_kink_where_its_separation_passes_a_filter_node(monkeypatch):
    """The sensor filter's grid breaks at the separation, the force's corner: left
    between two nodes, the line across it bent the residuals wherever a parameter moved
    the separation past one. At the optimum of this flight's filtered fits (drawn-window
    sweep flight 215, concrete, no command) the residuals' slope along ln K_t changed
    by up to 20% within 3e-7 of it (27% as the sweep delivers it), and fits stopped
    there; now by under 1e-4."""
    from inspectfly_logs.analysis import pulse_fit

    real = pulse_fit.least_squares
    bends: list[float] = []

    def probing(fun, x0, jac, bounds, **kwargs):
        res = real(fun, x0, jac, bounds, **kwargs)
        if res.x[pulse_fit.FILTER_X] > 0.05:  # a filter of a twentieth of a sample or more
            h = 1e-7
            along = np.array([fun(res.x + k * h * np.eye(res.x.size)[0], tangents=False) for k in range(-3, 4)])
            slopes = np.diff(along, axis=0) / h
            bends.append(float(np.abs(np.diff(slopes, axis=0)).max() / np.abs(slopes).max()))
        return res

    monkeypatch.setattr(pulse_fit, "least_squares", probing)
    monkeypatch.setenv("INSPECTFLY_JOBS", "1")  # the fits in this process, where the probe sees them
    res = simulated(SWEEP_FLIGHTS["215-drawn"])
    del res.flight.signals["command"]
    analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=True)
    assert len(bends) >= 20
    assert max(bends) < 1e-4


@pytest.mark.parametrize("irregular", [False, True])
def test_the_logged_thrusts_move_with_the_actuator_lag_is_its_derivative(irregular):
    """`Thrust.lag_derivative` (the fits' ln τ_a column starts from it) equals the central
    difference of the thrust through a lag a little longer and shorter, on regular
    ticks (the recurrence in one call) and on jittered ones."""
    import math

    from inspectfly_logs.analysis.pulse_fit import Thrust
    from inspectfly_logs.flight import Signal

    rng = np.random.default_rng(5)
    t = np.arange(0.0, 0.5, 0.002)
    if irregular:
        t = np.sort(t + rng.uniform(0.0, 1e-3, t.size))
    thrust = Thrust(Signal((t * 1e9).astype(np.int64), rng.normal(size=t.size), "N", "u"), 0.012, 0.1, 0.4)
    h = 1e-6
    for at in (0.2013, 0.3, 0.35555):
        up, down = (float(thrust.with_lag(0.012 * math.exp(s * h)).at(at)[0]) for s in (1, -1))
        assert thrust.lag_derivative(at) == pytest.approx((up - down) / (2 * h), rel=1e-7, abs=1e-9)


@pytest.mark.parametrize(("flight", "command"), [("48", True), ("9", True), ("248", False), ("37", False)])
def test_the_impulses_and_velocity_changes_derivatives_are_the_flights(monkeypatch, flight, command):
    """The impulse's and Δv's uncertainties come from their derivatives by the fit's
    parameters: from the state's at the separation (its time moving with them) or at the
    window's end, that one flight carries; else by forward differences, a flight a
    parameter. Both give the same figures, with a surface still relaxing (48), a held
    contact (9), under the contact law without a command (248) and a push before the
    touch (37, whose flights touch again: the differences there). The differences were
    once taken from a flight to another end than theirs: a held contact's separation
    at the window's end, found on another grid, gave its Δv a σ of 1.1 m/s (flight 9)."""
    from inspectfly_logs.core.dynamics import Trajectory

    def figures() -> list[np.ndarray]:
        res = simulated(SWEEP_FLIGHTS[flight])
        if not command:
            res.flight.signals.pop("command")
        an = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=command)
        fits = [p.fit for p in an.pulses if p.fit is not None]
        assert fits
        return [np.concatenate([[f.impulse_sigma], f.dv_cov.ravel(), f.dv_lag]) for f in fits]

    carried = figures()
    monkeypatch.setattr(Trajectory, "end_tangents", lambda self: None)
    monkeypatch.setattr(Trajectory, "separation_tangents", property(lambda self: None, lambda self, value: None),
                        raising=False)
    differenced = figures()
    assert len(carried) == len(differenced)
    for a, b in zip(carried, differenced):
        np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-9)


def test_the_sensor_filters_reach_is_what_the_samples_allow():
    """Sweep flight 12 (drywall, 267 Hz, no filter, no command, no vehicle file). At a
    small constant the filter's first-order effect is a delay, the touch's own, and the
    linearised χ² along that line is nearly flat: the filter's σ came out 730 samples,
    and `K_t` [1e-17, 3e26] N/m, `e_s` [0, 1] for a fit within 0.5% and 0.02 of the
    truth. The filter and a delay differ at second order, which the samples see."""
    from inspectfly_logs.analysis.pulse_fit import FILTER_X

    res = simulated(SWEEP_FLIGHTS["12"])
    del res.flight.signals["command"]
    vehicle = user_vehicle(res)
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=False)
    est, surface = an.pulses[0], res.truth["surface"]
    assert est.fit.lowpass_tau_s * 267.2 < 0.1  # no filter, and the fit says so
    assert np.sqrt(est.fit.cov[FILTER_X, FILTER_X]) < 0.5  # samples
    lo, hi = est.k_contact.ci
    assert lo <= surface["contact_stiffness_n_per_m"] <= hi and hi / lo < 1.5
    lo, hi = est.cor_surface.ci
    assert lo <= surface["cor_surface"] <= hi and hi - lo < 0.3
