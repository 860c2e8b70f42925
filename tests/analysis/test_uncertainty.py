"""An interval whose actuator-lag part is bounded (uncertainty.py)."""

import numpy as np
import pytest


def test_the_defaults_actuator_lag_range_bounds_its_share_of_an_interval():
    """The defaults' τ_a is a range (5–20 ms): its share of an error is uniform, whose
    95% half-width is 1.65 of its σ, not 1.96. Mixed with a Gaussian, the interval
    holds 95% of the sum's draws."""
    from inspectfly_logs.analysis.uncertainty import Z95, Estimate, z95_bounded

    assert z95_bounded(0.0) == Z95
    assert z95_bounded(1.0) == pytest.approx(0.95 * np.sqrt(3.0), rel=1e-6)
    rng = np.random.default_rng(5)
    for share in (0.5, 0.8, 0.95):
        draws = (rng.normal(0.0, np.sqrt(1 - share**2), 400_000)
                 + rng.uniform(-np.sqrt(3.0) * share, np.sqrt(3.0) * share, 400_000))
        assert np.mean(np.abs(draws) <= z95_bounded(share)) == pytest.approx(0.95, abs=0.002)
    est = Estimate.normal(0.0, 2.0, "m", common=-1.6, bounded=True)
    assert est.ci[1] == pytest.approx(2.0 * z95_bounded(0.8)) and est.sigma == pytest.approx(2.0)
    assert Estimate.normal(0.0, 2.0, "m", common=-1.6).ci[1] == pytest.approx(2.0 * Z95)
