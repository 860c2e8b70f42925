"""The simulator against physics it must obey, with references computed here."""

from __future__ import annotations

import numpy as np
import pytest

from inspectfly_logs.core.contact import damping, zeta_from_cor
from inspectfly_logs.core.dynamics import N_STATE, ONE, A, AxisModel, D, ExactAxis, V, Y
from inspectfly_logs.sim import scenario_from_dict, simulate

M = 2.5


def free_collision_axis(k: float, e_s: float, speed: float = 0.2):
    """A bare axis (no thrust, no drag) flying into a wall; returns (axis, events)."""
    zeta = zeta_from_cor(e_s)
    model = AxisModel(M, 0.0, 0.0, k, damping(zeta, k, M), wall=0.0)
    axis = ExactAxis(model, 1e-3)
    z = np.zeros(N_STATE)
    z[ONE], z[Y], z[V] = 1.0, -2e-4, speed
    events = []
    t = 0.0
    for _ in range(2000):
        z, ev = axis.advance(t, z)
        t += 1e-3
        events += ev
        if any(e.kind == "separation" for e in events):
            break
    for _ in range(20):  # some free flight after the separation
        z, ev = axis.advance(t, z)
        t += 1e-3
        events += ev
    return axis, events, zeta


@pytest.mark.parametrize("k,e_s", [(4.5e4, 0.71), (4.9e4, 0.9), (9e3, 0.34), (1.4e3, 0.18), (1e3, 0.1)])
def test_free_collision_reproduces_surface_cor(k, e_s):
    _, events, _ = free_collision_axis(k, e_s)
    kinds = [e.kind for e in events]
    assert kinds == ["touch", "separation"], "one clean touch and one separation, no re-contact"
    v_in, v_out = events[0].z[V], events[1].z[V]
    assert -v_out / v_in == pytest.approx(e_s, rel=1e-7)


@pytest.mark.parametrize("k,e_s", [(4.5e4, 0.71), (9e3, 0.34)])
def test_duration_and_peak_force_against_closed_form(k, e_s):
    axis, events, zeta = free_collision_axis(k, e_s)
    v = 0.2
    w = np.sqrt(k / M)
    wd = w * np.sqrt(1 - zeta**2)
    c = 2 * zeta * np.sqrt(k * M)
    # Separation where K·δ + c·δ̇ = 0 for δ = v/ωd·e^(−ζωt)·sin(ωd·t), found independently.
    t = np.linspace(0, 4 * np.pi / wd, 400001)
    delta = v / wd * np.exp(-zeta * w * t) * np.sin(wd * t)
    ddelta = v * np.exp(-zeta * w * t) * (np.cos(wd * t) - zeta * w / wd * np.sin(wd * t))
    force = k * delta + c * ddelta
    end = np.argmax(force[1:] <= 0) + 1
    duration = t[end]
    peak = force[:end].max()
    touch, sep = events[0].t, events[1].t
    assert sep - touch == pytest.approx(duration, abs=2 * (t[1] - t[0]))
    grid = np.linspace(touch, sep, 20001)
    assert axis.trajectory.force_at(grid).max() == pytest.approx(peak, rel=1e-5)


def test_energy_never_increases_in_a_free_collision():
    axis, events, zeta = free_collision_axis(9e3, 0.34)
    grid = np.linspace(events[0].t - 1e-3, events[1].t + 5e-3, 5001)
    z, modes = axis.trajectory.state_at(grid)
    delta = np.where(modes == 1, z[:, Y] - 0.0, 0.0)
    energy = 0.5 * M * z[:, V] ** 2 + 0.5 * 9e3 * delta**2
    assert np.all(np.diff(energy) <= 1e-12)
    assert energy[-1] == pytest.approx(energy[0] * 0.34**2, rel=1e-6)


@pytest.fixture(scope="module")
def bouncing_flight():
    return simulate(scenario_from_dict({"surface": {"material": "wood"}, "flight": {"seed": 3}}))


def test_impulse_balance_over_an_impact(bouncing_flight):
    """∫F dt = m·(v⁻ − v⁺) + ∫(a + d − b·ẏ) dt, integrated densely from the exact motion."""
    res = bouncing_flight
    pulse = res.truth["pulses"][0]
    mass = res.truth["vehicle"]["operational_inertia_kg"]
    drag = res.scenario.vehicle.vehicle.drag_n_s_per_m
    grid = np.linspace(pulse["t_onset"], pulse["t_separation"], 200001)
    z, _ = res.normal.state_at(grid)
    force = res.normal.force_at(grid)
    j_force = np.trapezoid(force, grid)
    j_other = np.trapezoid(z[:, A] + z[:, D] - drag * z[:, V], grid)
    dv = pulse["approach_velocity_mps"] - pulse["rebound_velocity_mps"]
    assert j_force == pytest.approx(mass * dv + j_other, rel=1e-5)
    # The simulator's own exact impulses agree with the dense integration.
    assert pulse["impulse_n_s"] == pytest.approx(j_force, rel=1e-5)
    assert pulse["other_impulse_n_s"] == pytest.approx(j_other, rel=1e-4, abs=1e-7)


def test_truth_describes_a_bounce(bouncing_flight):
    truth = bouncing_flight.truth
    assert len(truth["impacts"]) == 1
    imp = truth["impacts"][0]
    assert imp["approach_velocity_mps"] > 0 > imp["rebound_velocity_mps"]
    assert 0 < imp["cor"] < 1
    assert [p["state"] for p in truth["phases"]] == ["hover", "approach", "impact", "retreat", "hover"]


def test_same_seed_same_flight_and_another_seed_differs():
    spec = {"surface": {"material": "cardboard"}, "flight": {"seed": 11}}
    a = simulate(scenario_from_dict(spec)).flight
    b = simulate(scenario_from_dict(spec)).flight
    c = simulate(scenario_from_dict({**spec, "flight": {"seed": 12}})).flight
    for role in a.signals:
        np.testing.assert_array_equal(a.signals[role].t_ns, b.signals[role].t_ns)
        np.testing.assert_array_equal(a.signals[role].values, b.signals[role].values)
    assert not np.array_equal(a.signals["force"].values[:100], c.signals["force"].values[:100])


def test_contact_mode_holds_a_force_on_a_soft_surface():
    res = simulate(scenario_from_dict({"surface": {"material": "cardboard"}, "flight": {"mode": "contact"}}))
    contacts = res.truth["contacts"]
    assert len(contacts) == 1
    assert contacts[0]["duration_s"] > 2.5
    assert contacts[0]["mean_force_n"] == pytest.approx(2.0, rel=0.1)
    assert any(p["held"] and p["cor"] is None for p in res.truth["pulses"])


def test_sensor_model_bias_rate_and_reversed_sign():
    res = simulate(scenario_from_dict({
        "surface": {"material": "wood"},
        "sensors": {"force_rate_hz": 250, "force_bias_n": 0.4, "force_noise_n": 0.0, "force_sign": -1},
    }))
    force = res.flight.signals["force"]
    assert force.rate_hz == pytest.approx(250, rel=1e-3)
    free = force.t < 1.0
    np.testing.assert_allclose(force.values[free], -0.4, atol=1e-9)
    assert force.values.min() < -10  # compression logged negative by a reversed sensor
    assert len(res.truth["pulses"]) == 1  # the controller itself read the force the right way


def test_a_sensor_that_quantises_drops_and_wanders():
    """Issue 10, item 2: the sweep's sensors as hard as the world's."""
    base = {"surface": {"material": "wood"}, "flight": {"seed": 5}}
    clean = simulate(scenario_from_dict(base)).flight.signals["force"]
    res = simulate(scenario_from_dict({**base, "sensors": {"force_quantum_n": 0.05, "force_drop_fraction": 0.02,
                                                           "force_bias_walk_n": 0.05}}))
    force = res.flight.signals["force"]
    np.testing.assert_allclose(force.values / 0.05, np.round(force.values / 0.05), atol=1e-9)
    assert 0.96 * len(clean) < len(force) < 0.995 * len(clean)
    gaps = np.diff(force.t_ns)
    assert gaps.max() >= 2 * np.median(gaps)  # a dropped sample leaves a gap, never a made-up one
    free = force.t < 1.0
    drift = np.ptp(np.convolve(force.values[free], np.ones(100) / 100, mode="valid"))
    assert drift > 0.02  # the bias wandered (clean: a constant bias under the noise)
    assert len(res.truth["pulses"]) == 1
