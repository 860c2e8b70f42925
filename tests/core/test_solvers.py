"""The analysis's own solvers (`core.solvers`) against scipy's, which they stand in for."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from inspectfly_logs.core import solvers


def _damped_cosine(rng: np.random.Generator, outside: bool):
    """A bounded fit of a decaying cosine; with `outside`, the truth's offset lies past
    its bound, so the fit ends on the bound (the reflective steps' case)."""
    t = np.linspace(0.0, 3.0, 40)
    truth = rng.uniform([0.5, 0.2, -1.0, 0.1], [3.0, 3.0, 1.0, 2.0])
    if outside:
        truth[2] = rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.0)
    y = truth[0] * np.exp(-truth[1] * t) * np.cos(truth[3] * t) + truth[2] + 0.01 * rng.standard_normal(t.size)

    def fun(p: np.ndarray) -> np.ndarray:
        return p[0] * np.exp(-p[1] * t) * np.cos(p[3] * t) + p[2] - y

    def jac(p: np.ndarray) -> np.ndarray:
        e, c = np.exp(-p[1] * t), np.cos(p[3] * t)
        return np.stack([e * c, -t * p[0] * e * c, np.ones_like(t), -p[0] * e * t * np.sin(p[3] * t)], axis=1)

    lb, ub = [0.1, 0.0, -0.5, 0.05], [2.0, 5.0, 0.5, 3.0]
    return fun, jac, lb, ub, rng.uniform(lb, ub)


@pytest.mark.parametrize("outside", [False, True])
def test_the_least_squares_steps_are_scipys_trust_region_reflective(outside: bool) -> None:
    """Step for step scipy's `least_squares(method='trf', x_scale='jac')`: the same
    number of evaluations, the same stop, the same point to the SVD's last bits."""
    rng = np.random.default_rng(7)
    on_bound = 0
    for _ in range(60):
        fun, jac, lb, ub, x0 = _damped_cosine(rng, outside)
        ref = scipy.optimize.least_squares(fun, x0, jac=jac, bounds=(lb, ub), x_scale="jac", max_nfev=150,
                                           xtol=1e-10, ftol=1e-6)
        ours = solvers.least_squares(fun, x0, jac, (lb, ub), max_nfev=150, xtol=1e-10, ftol=1e-6)
        assert (ours.nfev, ours.njev, ours.status) == (ref.nfev, ref.njev, ref.status)
        np.testing.assert_allclose(ours.x, ref.x, rtol=0, atol=1e-12)
        assert ours.cost == pytest.approx(ref.cost, rel=1e-12)
        np.testing.assert_allclose(ours.fun, ref.fun, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ours.jac, ref.jac, rtol=1e-12, atol=1e-12)
        on_bound += bool(np.any(np.isclose(ours.x, lb, atol=1e-6) | np.isclose(ours.x, ub, atol=1e-6)))
    assert on_bound >= 20  # the reflective steps ran


def test_least_squares_refuses_what_scipy_refuses() -> None:
    fun, jac, lb, ub, x0 = _damped_cosine(np.random.default_rng(1), False)
    with pytest.raises(ValueError, match="outside its bounds"):
        solvers.least_squares(fun, np.array(ub) + 1.0, jac, (lb, ub))
    with pytest.raises(ValueError, match="finite"):
        solvers.least_squares(fun, x0, jac, (lb, [np.inf] * 4))
    with pytest.raises(ValueError, match="not finite"):
        solvers.least_squares(lambda p: np.full(40, np.nan), x0, jac, (lb, ub))


def test_brentq_is_scipys_to_the_bit() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        c, k = rng.uniform(-3.0, 3.0), rng.uniform(0.01, 1.0)

        def f(x: float, c: float = c, k: float = k) -> float:
            return math.tanh(x - c) + k * (x - c) ** 3

        for xtol, rtol in ((1e-14, 1e-14), (2e-12, 4 * solvers.EPS), (1e-3, 1e-10)):
            assert solvers.brentq(f, -5.0, 5.0, xtol, rtol) == scipy.optimize.brentq(f, -5.0, 5.0, xtol=xtol,
                                                                                     rtol=rtol)
    with pytest.raises(ValueError, match="different signs"):
        solvers.brentq(lambda x: x * x + 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        solvers.brentq(lambda x: math.nan if x > 0.5 else x - 0.7, 0.0, 1.0)
    with pytest.raises(RuntimeError, match="no convergence"):
        solvers.brentq(lambda x: math.exp(x) - 1.5, 0.0, 1.0, xtol=1e-300, rtol=4 * solvers.EPS, maxiter=3)


def test_expm_is_scipys_on_every_pade_degree_and_in_a_batch() -> None:
    """1-norms from 1e-4 (degree 3) to 300 (degree 13 and 6 squarings)."""
    rng = np.random.default_rng(5)
    mats = [rng.standard_normal((9, 9)) * 10.0**p for p in np.linspace(-5.0, 1.5, 40)]
    norms = [np.abs(m).sum(axis=0).max() for m in mats]
    assert min(norms) < 0.015 and max(norms) > 100.0
    for m in mats:
        ref = scipy.linalg.expm(m)
        np.testing.assert_allclose(solvers.expm(m), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    stack = np.stack(mats).reshape(4, 10, 9, 9)
    singles = np.stack([solvers.expm(m) for m in mats]).reshape(stack.shape)
    np.testing.assert_allclose(solvers.expm(stack), singles, rtol=1e-14, atol=1e-14 * np.abs(singles).max())
    assert np.array_equal(solvers.expm(np.zeros((3, 3))), np.eye(3))


def test_the_quadratic_along_a_line_is_the_models() -> None:
    """The trust-region model ½·pᵀ(JᵀJ + diag)p + gᵀp along p = s0 + s·t, which picks
    between a step cut at a bound, its reflection and the gradient's step."""
    rng = np.random.default_rng(2)
    J, g, s, s0, diag = rng.standard_normal((12, 4)), *rng.standard_normal((3, 4)), rng.uniform(0.5, 2.0, 4)
    a, b, c = solvers._quadratic_along(J, g, s, diag, s0=s0)
    for t in (-1.3, 0.0, 0.4, 2.0):
        p = s0 + s * t
        assert a * t * t + b * t + c == pytest.approx(solvers._quadratic(J, g, p, diag), rel=1e-12)
        assert 0.5 * p @ (J.T @ J + np.diag(diag)) @ p + g @ p == pytest.approx(solvers._quadratic(J, g, p, diag),
                                                                                rel=1e-12)
