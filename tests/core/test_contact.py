import math

import pytest

from inspectfly_logs.core.contact import (
    cor_from_zeta,
    free_collision,
    series_stiffness,
    surface_stiffness,
    zeta_from_cor,
)


def test_series_and_inverse():
    k_t = series_stiffness(5e4, 2e5)
    assert k_t == pytest.approx(4e4)
    assert surface_stiffness(5e4, k_t) == pytest.approx(2e5)
    assert math.isinf(surface_stiffness(5e4, 5e4))


def test_cor_map_matches_physics_reference_and_is_monotone():
    # physics.md: the correct map gives zeta 0.52 at e = 0.29.
    assert zeta_from_cor(0.29) == pytest.approx(0.515, abs=0.005)
    zetas = [0.01 * 1.2**i for i in range(40)]
    cors = [cor_from_zeta(z) for z in zetas]
    assert all(a > b for a, b in zip(cors, cors[1:]))
    # Continuous across zeta = 1 (underdamped and hyperbolic branches).
    assert cor_from_zeta(1 - 1e-7) == pytest.approx(cor_from_zeta(1 + 1e-7), rel=1e-5)
    for e in (0.95, 0.7, 0.3, 0.12, 0.05):
        assert cor_from_zeta(zeta_from_cor(e)) == pytest.approx(e, rel=1e-10)


def test_free_collision_closed_form_cor_agrees_with_map():
    for zeta in (0.05, 0.3, 0.8, 1.5):
        fc = free_collision(4e4, zeta, 2.5, 0.2)
        assert fc.cor == pytest.approx(cor_from_zeta(zeta), rel=1e-9)
        assert fc.duration_s > 0 and fc.peak_force_n > 0


def test_a_free_collisions_peak_is_its_forces_maximum():
    """The peak is where dF/dt = 0 inside the pulse (ζ < ½), else the touch's c·v."""
    import math

    import numpy as np

    k, m, v = 4e4, 2.5, 0.2
    for zeta in (0.0, 0.05, 0.3, 0.49, 0.5, 0.8, 1.0, 3.0):
        fc = free_collision(k, zeta, m, v)
        w, c = math.sqrt(k / m), 2.0 * zeta * math.sqrt(k * m)
        t = np.linspace(0.0, fc.duration_s, 200001)
        if zeta < 1.0:
            wd = w * math.sqrt(1.0 - zeta * zeta)
            e = np.exp(-zeta * w * t)
            d, dd = v / wd * e * np.sin(wd * t), v * e * (np.cos(wd * t) - zeta * w / wd * np.sin(wd * t))
        else:
            b = math.sqrt(zeta * zeta - 1.0) if zeta > 1.0 else 0.0
            if zeta == 1.0:
                d, dd = v * t * np.exp(-w * t), v * np.exp(-w * t) * (1.0 - w * t)
            else:
                r1, r2 = -w * (zeta - b), -w * (zeta + b)
                d = v / (r1 - r2) * (np.exp(r1 * t) - np.exp(r2 * t))
                dd = v / (r1 - r2) * (r1 * np.exp(r1 * t) - r2 * np.exp(r2 * t))
        force = k * d + c * dd
        assert fc.peak_force_n == pytest.approx(force.max(), rel=1e-9)
        assert fc.t_peak_s == pytest.approx(t[np.argmax(force)], abs=2 * fc.duration_s / 200000)
        assert (fc.t_peak_s == 0.0) == (zeta >= 0.5)

