"""The IMU's push (analysis/imu.py): checked against the velocity, and what the pulse
fits take from it where no command is logged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from analysis_helpers import user_vehicle

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.analysis.estimate import AFTER_TOUCH_S
from inspectfly_logs.analysis.imu import seen_thrust
from inspectfly_logs.analysis.segment import SegmentParams, segment
from inspectfly_logs.analysis.velocity_fit import imu_push_before
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.core.dynamics import V
from inspectfly_logs.flight import Signal
from inspectfly_logs.sim import scenario_from_dict, simulate

BOUNCES = {"surface": {"material": "drywall"}, "flight": {"seed": 11}, "vehicle": {"actuator_lag_s": 0.015},
           "controller": {"approaches": 2, "hits_per_approach": 3},
           "sensors": {"imu_rate_hz": 250.0, "velocity_rate_hz": 50.0}}


def _without(flight, *roles):
    return dataclasses.replace(flight, signals={k: v for k, v in flight.signals.items() if k not in roles})


@pytest.fixture(scope="module")
def bounces():
    return simulate(scenario_from_dict(BOUNCES))


def test_the_simulated_imu_is_the_motions_acceleration():
    res = simulate(scenario_from_dict({"sensors": {"imu_rate_hz": 200.0, "imu_noise_mps2": 0.0}}))
    imu = res.flight.signals["imu"]
    t = imu.t[5:-5]
    h = 1e-5
    rate = (res.normal.state_at(t + h)[0][:, V] - res.normal.state_at(t - h)[0][:, V]) / (2 * h)
    assert np.max(np.abs(rate - imu.values[5:-5])) < 1e-4
    assert abs(imu.rate_hz - 200.0) < 1.0
    # without a rate there is no IMU, and the flight is the one it always was
    plain = simulate(scenario_from_dict({}))
    assert "imu" not in plain.flight.signals
    assert np.array_equal(plain.flight.signals["force"].values, res.flight.signals["force"].values)


def test_the_push_is_checked_against_the_velocity_and_takes_the_imus_sign_and_bias(bounces):
    flight = bounces.flight
    seg = segment(flight, SegmentParams())
    mass, drag = bounces.scenario.vehicle.vehicle.mass_kg, bounces.scenario.vehicle.vehicle.drag_n_s_per_m
    seen, note = seen_thrust(flight.get("imu"), flight.get("velocity"), seg, mass, drag)
    assert note is None and seen is not None
    assert abs(seen.scale - 1.0) < 0.05 and abs(seen.bias) < 0.05
    # mounted the other way round, with gravity on the axis: the same push
    imu = flight.signals["imu"]
    flipped = Signal(imu.t_ns, -imu.values + 9.81, imu.unit, imu.selector)
    other, note = seen_thrust(flipped, flight.get("velocity"), seg, mass, drag)
    assert note is None and other is not None
    assert abs(other.scale + 1.0) < 0.05
    assert np.allclose(other.push, seen.push, atol=0.05)
    # noise that does not follow the velocity is not used, and the note says why
    rng = np.random.default_rng(0)
    noise = Signal(imu.t_ns, rng.normal(0.0, 0.5, len(imu)), imu.unit, imu.selector)
    none, note = seen_thrust(noise, flight.get("velocity"), seg, mass, drag)
    assert none is None and "not used" in note


def test_the_push_before_a_touch_is_the_thrust_the_controller_gave(bounces):
    """At each touch after a bounce, the IMU's push (a line through its last samples)
    against the truth's thrust then (the lagged command plus the disturbance), and its
    sigma an honest one."""
    flight = bounces.flight
    seg = segment(flight, SegmentParams())
    v = bounces.scenario.vehicle.vehicle
    seen, _ = seen_thrust(flight.get("imu"), flight.get("velocity"), seg, v.mass_kg, v.drag_n_s_per_m)
    z = []
    for before, pulse in zip(seg.pulses, seg.pulses[1:]):
        got = imu_push_before(seen, before.t_separation, pulse.t_onset)
        if got is None:
            continue
        from inspectfly_logs.core.dynamics import A, D

        state = bounces.normal.state_at(pulse.t_onset - 1e-4)[0][0]
        z.append((got[0] - (state[A] + state[D])) / got[1])
    assert len(z) >= 3
    assert np.sqrt(np.mean(np.square(z))) < 2.5


def test_without_a_command_the_imu_holds_the_push_after_a_bounce(bounces):
    """The touches soon after a bounce, without a command or a vehicle file, with the IMU
    and without: with it, e_s no worse and its intervals narrower. The push before each
    touch is seen, not read off a 50 Hz velocity's slope (mavros' rate; validation
    log_008's bounces: e_s intervals 0.22 wide, 0.03 with its IMU)."""
    flight = _without(bounces.flight, "command")
    vehicle = user_vehicle(bounces)
    library = load_library()
    truth = bounces.truth["surface"]["cor_surface"]
    with_imu = analyze_flight(flight, vehicle, library, vehicle_from_file=False)
    without = analyze_flight(_without(flight, "imu"), vehicle, library, vehicle_from_file=False)
    assert with_imu.model.imu_push is not None and without.model.imu_push is None
    assert any("IMU" in w for w in with_imu.warnings)

    def bounce_errors(an):  # the touches soon after another's separation (estimate.AFTER_TOUCH_S)
        out = [(abs(p.cor_surface.value - truth), p.cor_surface.ci[1] - p.cor_surface.ci[0])
               for before, p in zip(an.pulses, an.pulses[1:])
               if p.t_onset - before.pulse.t_separation <= AFTER_TOUCH_S and p.cor_surface.value is not None]
        return np.array(out)

    seen, blind = bounce_errors(with_imu), bounce_errors(without)
    assert len(seen) >= 2 and len(seen) == len(blind)
    assert np.median(seen[:, 0]) <= np.median(blind[:, 0]) + 0.002
    assert np.median(seen[:, 1]) < np.median(blind[:, 1])


def test_an_imu_on_a_clock_of_its_own_is_moved_onto_the_forces(bounces):
    """Stamped 8 ms late (or 12 ms early: a `Float64` force's receive times), the IMU's
    touches (−F/m) say so: moved onto the force's clock, and the report says by how
    much; left there, the push before a touch would take in the touch's own force."""
    flight = bounces.flight
    seg = segment(flight, SegmentParams())
    v = bounces.scenario.vehicle.vehicle
    imu = flight.signals["imu"]
    on_clock, note = seen_thrust(imu, flight.get("velocity"), seg, v.mass_kg, v.drag_n_s_per_m)
    assert note is None
    for shift in (0.008, -0.012):
        late = Signal(imu.t_ns + int(shift * 1e9), imu.values, imu.unit, imu.selector)
        moved, note = seen_thrust(late, flight.get("velocity"), seg, v.mass_kg, v.drag_n_s_per_m)
        assert moved is not None and note is not None and "moved onto it" in note
        assert abs(moved.t[0] - on_clock.t[0]) < 0.001
    # 2 ms is left as it is: a sensor filter's delay looks like it
    near = Signal(imu.t_ns + 2_000_000, imu.values, imu.unit, imu.selector)
    kept, note = seen_thrust(near, flight.get("velocity"), seg, v.mass_kg, v.drag_n_s_per_m)
    assert kept is not None and note is None and abs(kept.t[0] - on_clock.t[0] - 0.002) < 1e-9
