"""The hybrid controller per state and transition, Λ, and the rotor allocation."""

import numpy as np
import pytest

from inspectfly_logs.config.params import ControllerParams
from inspectfly_logs.core.control import (
    APPROACH,
    CONTACT,
    HOVER,
    IMPACT,
    RETREAT,
    HybridController,
    allocation_matrix,
    operational_inertia,
    rotor_speeds,
)

P = ControllerParams(hover_time_s=0.01, hits_per_approach=2, contact_time_s=0.1)
DT = 1.0 / P.rate_hz


def run(ctrl, t0, n, force, velocity, position=0.0):
    out = []
    for k in range(n):
        t = t0 + k * DT
        out.append(ctrl.tick(t, force(t) if callable(force) else force, velocity, position))
    return out


def at_approach():
    c = HybridController(P, 2.5)
    run(c, 0.0, 10, 0.0, 0.0)
    assert c.state == APPROACH
    return c


def test_hover_then_approach_with_velocity_pd():
    c = HybridController(P, 2.5)
    state, u = c.tick(0.0, 0.0, 0.0, 0.0)
    assert state == HOVER and u == 0.0
    out = run(c, DT, 10, 0.0, 0.05)
    assert out[-1][0] == APPROACH
    # First tick in the state: no derivative, u = K_pv·(v_ref − v).
    first = next(u for s, u in out if s == APPROACH)
    assert first == pytest.approx(P.kp_velocity * (P.approach_velocity_mps - 0.05))


def test_impact_feed_forward_then_bounce_back_to_approach():
    c = at_approach()
    t = 0.2
    state, u = c.tick(t, 5.0, 0.2, 0.1)
    assert state == IMPACT
    expected = P.impact_gain * 2.5 * (1 + P.expected_cor) * 0.2 / P.impact_window_s
    assert u == pytest.approx(min(expected, P.max_force_n))
    # The force is gone by the end of the window: a bounce, hits left, so approach.
    out = run(c, t + DT, int(P.impact_window_s / DT) + 1, 0.0, -0.1, 0.1)
    states = [s for s, _ in out]
    assert IMPACT in states and states[-1] == APPROACH


def test_second_bounce_with_no_hits_left_retreats():
    c = at_approach()
    c.tick(0.2, 5.0, 0.2, 0.1)
    run(c, 0.2 + DT, 16, 0.0, -0.1, 0.1)
    assert c.state == APPROACH
    c.tick(0.3, 5.0, 0.1, 0.1)
    assert c.state == IMPACT
    run(c, 0.3 + DT, 16, 0.0, -0.1, 0.1)
    assert c.state == RETREAT


def test_contact_force_pi_and_loss_of_contact():
    c = at_approach()
    c.tick(0.2, 5.0, 0.2, 0.1)
    out = run(c, 0.2 + DT, 16, 1.0, 0.0, 0.1)
    states = [s for s, _ in out]
    # The 30 ms window ends on the 15th tick after entering impact.
    assert states.index(CONTACT) == int(round(P.impact_window_s / DT)) - 1
    first = out[states.index(CONTACT)][1]
    ef = P.desired_force_n - 1.0
    assert first == pytest.approx(P.desired_force_n + P.kp_force * ef + P.ki_force * ef * DT)  # I restarts at 0
    # The force drops below F_off: after loss_time_s, back to approach (a hit is left).
    out = run(c, 0.2 + 17 * DT, int(P.loss_time_s / DT) + 2, 0.0, 0.0, 0.1)
    states = [s for s, _ in out]
    assert states[0] == CONTACT and states[-1] == APPROACH


def test_contact_time_ends_in_retreat_and_clearance_in_hover():
    c = at_approach()
    c.tick(0.2, 5.0, 0.2, 0.1)
    run(c, 0.2 + DT, 16, 2.0, 0.0, 0.1)
    out = run(c, 0.2 + 17 * DT, int(P.contact_time_s / DT) + 2, 2.0, 0.0, 0.1)
    assert out[-1][0] == RETREAT
    state, u = c.tick(1.0, 0.0, -0.2, 0.1 - P.clearance_m - 0.01)
    assert state == HOVER


def test_tare_from_the_first_tenth_of_a_second():
    c = HybridController(P, 2.5)
    for k in range(100):
        c.add_force_sample(k * 1e-3, 0.3)
    assert c.tare(0.05) == 0.0 and c.tare(0.1) == pytest.approx(0.3)


def test_operational_inertia():
    assert operational_inertia(2.5, (0.03, 0.03, 0.05), (0.0, 0.45, 0.0)) == pytest.approx(2.5)
    lam = operational_inertia(2.5, (0.03, 0.03, 0.05), (0.1, 0.45, 0.0))
    # Offset 0.1 m along x: r×n = 0.1·e_z, so 1/Λ = 1/M + 0.01/I_z.
    assert lam == pytest.approx(1 / (1 / 2.5 + 0.01 / 0.05))


def test_allocation_columns_by_hand_and_rank():
    cf, cq, d, a = 1e-5, 1.6e-7, 0.3, np.deg2rad(25)
    m = allocation_matrix(25.0, cf, cq, d)
    # Rotor 1: φ = 0, canted +α about x: n = (0, −sin α, cos α); r = (d, 0, 0).
    n1 = np.array([0.0, -np.sin(a), np.cos(a)])
    tau1 = cf * np.array([0.0, -d * np.cos(a), -d * np.sin(a)]) + cq * n1
    np.testing.assert_allclose(m[:, 0], np.concatenate([cf * n1, tau1]), atol=1e-15)
    # Rotor 2: φ = 60°, canted −α, spinning the other way.
    phi = np.deg2rad(60)
    n2 = np.array([-np.sin(a) * np.sin(phi), np.sin(a) * np.cos(phi), np.cos(a)])
    r2 = d * np.array([np.cos(phi), np.sin(phi), 0.0])
    np.testing.assert_allclose(m[:, 1], np.concatenate([cf * n2, cf * np.cross(r2, n2) - cq * n2]), atol=1e-15)
    assert np.linalg.matrix_rank(m) == 6
    assert np.linalg.matrix_rank(allocation_matrix(0.0, cf, cq, d)) < 6  # upright rotors cannot push sideways


def test_allocation_reproduces_a_commanded_wrench():
    m = allocation_matrix(25.0, 1e-5, 1.6e-7, 0.3)
    wrench = np.array([0.5, 3.0, 2.5 * 9.81, 0.01, -0.02, 0.0])
    omega2, speeds = rotor_speeds(wrench, m)
    assert np.all(omega2 > 0)
    np.testing.assert_allclose(m @ omega2[0], wrench, rtol=1e-10, atol=1e-12)
    assert np.all(np.isfinite(speeds))
