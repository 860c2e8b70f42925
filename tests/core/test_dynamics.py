"""The closed-form motion equals the matrix exponential it stands in for."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from inspectfly_logs.core.contact import damping
from inspectfly_logs.core.dynamics import (
    N_STATE,
    ONE,
    AxisModel,
    ExactAxis,
    ModalMotion,
    ModalTangent,
    Mode,
    S,
    V,
    Y,
    mode_matrix,
    mode_matrix_derivatives,
    moved_transitions,
    moved_yv,
)


@pytest.mark.parametrize("mode", [Mode.CONTACT, Mode.FREE])
@pytest.mark.parametrize("k", [1e3, 1e5, 1e7])
@pytest.mark.parametrize("lag", [0.01, 0.0])
def test_the_closed_form_state_is_the_exponentials(mode, k, lag):
    axis = AxisModel(2.5, 0.4, lag, k, damping(0.3, k, 2.5), wall=0.0)
    matrix = mode_matrix(axis, mode)
    z = np.random.default_rng(7).normal(size=N_STATE)
    z[ONE] = 1.0
    taus = np.array([1e-6, 3e-4, 2e-3, 2e-2])
    closed = ModalMotion(matrix).states(z, taus)
    assert closed is not None
    exact = np.array([expm(matrix * tau) @ z for tau in taus])
    np.testing.assert_allclose(closed, exact, rtol=1e-11, atol=1e-11 * np.abs(exact).max())


def test_a_mode_without_a_closed_form_says_so():
    """Free and without drag, v integrates the thrust: y is an integral of an integral."""
    matrix = mode_matrix(AxisModel(2.5, 0.0, 0.01, 1e5, damping(0.3, 1e5, 2.5), wall=0.0), Mode.FREE)
    assert ModalMotion(matrix).states(np.ones(N_STATE), np.array([1e-3])) is None


def test_an_odd_step_through_a_touch_is_the_same_either_way():
    """ExactAxis's odd-length steps (closed form where it has one) find the touch and the
    state the exponential gives."""
    axis = AxisModel(2.5, 0.4, 0.01, 2e4, damping(0.3, 2e4, 2.5), wall=0.0)
    z = np.zeros(N_STATE)
    z[ONE], z[Y], z[V], z[S] = 1.0, -2e-4, 0.2, 0.0
    stepper = ExactAxis(axis, dt=2e-3, substeps=4, root_tol=1e-13)
    end, events = stepper.advance(0.0, z.copy(), step=1.7e-3)
    touch = 2e-4 / 0.2  # nearly: the drag barely slows it over 1 ms
    assert [e.kind for e in events] == ["touch"]
    assert events[0].t == pytest.approx(touch, rel=1e-3)
    free, contact = mode_matrix(axis, Mode.FREE), mode_matrix(axis, Mode.CONTACT)
    at_touch = expm(free * events[0].t) @ z
    at_touch[S] = at_touch[Y]
    np.testing.assert_allclose(events[0].z, at_touch, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(end, expm(contact * (1.7e-3 - events[0].t)) @ at_touch, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mode", [Mode.CONTACT, Mode.FREE])
@pytest.mark.parametrize("k", [1e3, 1e7])
def test_the_closed_form_transition_matrix_is_the_exponential(mode, k):
    """The matrix the fits carry a state's derivatives with (ModalMotion.transition)."""
    matrix = mode_matrix(AxisModel(2.5, 0.4, 0.01, k, damping(0.3, k, 2.5), wall=0.0), mode)
    for tau in (1e-6, 2e-3, 2e-2):
        exact = expm(matrix * tau)
        np.testing.assert_allclose(ModalMotion(matrix).transition(tau), exact, rtol=1e-11,
                                   atol=1e-11 * np.abs(exact).max())


@pytest.mark.parametrize("k", [1e3, 1e5, 1e7])
@pytest.mark.parametrize("zeta", [0.05, 0.3, 3.0])
def test_the_motions_derivatives_by_its_matrix_are_the_exponentials(k, zeta):
    """`∂Φ(τ)` by K_t, c_t and τ_a (the fits' Jacobian columns by them) is the corner
    block of the exponential of `[[M, ∂M], [0, M]]` (Van Loan's), and the samples'
    (∂y, ∂v) are its rows applied to each sample's own state."""
    axis = AxisModel(2.5, 0.4, 0.01, k, damping(zeta, k, 2.5), wall=0.0)
    matrix = mode_matrix(axis, Mode.CONTACT)
    derivatives = mode_matrix_derivatives(axis, Mode.CONTACT)
    modal = ModalMotion(matrix)
    tangents = [ModalTangent(modal, d) for d in derivatives]
    rng = np.random.default_rng(3)
    z0 = rng.normal(size=(4, N_STATE))
    z0[:, ONE] = 1.0
    taus = np.array([0.0, 1e-6, 2e-3, 2e-2])
    yv = moved_yv(tangents, z0, taus)
    for tau_i, tau in enumerate(taus):
        moved = moved_transitions(tangents, tau)
        for i, d in enumerate(derivatives):
            block = np.block([[matrix, d], [np.zeros_like(matrix), matrix]])
            exact = expm(block * tau)[:N_STATE, N_STATE:]
            floor = 1e-15 * np.abs(d).max()  # at τ = 0 the exact block is 0: rounding about it
            np.testing.assert_allclose(moved[i], exact, rtol=1e-8, atol=1e-9 * np.abs(exact).max() + floor)
            np.testing.assert_allclose(yv[i, tau_i], (exact @ z0[tau_i])[[Y, V]], rtol=1e-8,
                                       atol=1e-9 * np.abs(exact @ z0[tau_i]).max() + floor)
