"""The reference contact model (physics.md §2): pure numerics, no I/O.

A Kelvin–Voigt element that cannot pull, `F = max(0, K_t·δ + c_t·δ̇)`, with the tool
spring `K_u` and the surface `K_e` in series. The surface CoR `e_s` is the CoR of a
free collision of the vehicle with the surface under this model; it maps one-to-one
onto the damping ratio `ζ` (Schwager & Pöschel 2007, and its hyperbolic form for
`ζ ≥ 1`, derived the same way: separation where `δ̈ = 0`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .solvers import brentq


def series_stiffness(k_tool: float, k_surface: float) -> float:
    """`K_t` from `1/K_t = 1/K_u + 1/K_e`."""
    if math.isinf(k_surface):
        return k_tool
    return k_tool * k_surface / (k_tool + k_surface)


def surface_stiffness(k_tool: float, k_contact: float) -> float:
    """`K_e = K_u·K_t/(K_u − K_t)`; infinite when `K_t ≥ K_u` (not identifiable)."""
    if k_contact >= k_tool:
        return math.inf
    return k_tool * k_contact / (k_tool - k_contact)


def damping(zeta: float, k_contact: float, mass: float) -> float:
    """`c_t = 2·ζ·sqrt(K_t·m)`."""
    return 2.0 * zeta * math.sqrt(k_contact * mass)


def cor_from_zeta(zeta: float) -> float:
    """Free-collision CoR of the no-tension Kelvin–Voigt contact."""
    if zeta < 0:
        raise ValueError("damping ratio must be non-negative")
    if zeta == 0:
        return 1.0
    if abs(zeta - 1.0) < 1e-9:
        return math.exp(-2.0)
    if zeta < 1.0:
        s = math.sqrt(1.0 - zeta * zeta)
        return math.exp(-zeta / s * (math.pi - math.atan2(2.0 * zeta * s, 1.0 - 2.0 * zeta * zeta)))
    if zeta > 1e6:
        return 0.25 / (zeta * zeta)  # the large-ζ limit of the form below
    b = math.sqrt(zeta * zeta - 1.0)
    # (ζ + b)(ζ − b) = 1, so the ratio's log is 2·ln(ζ + b): stable for large ζ.
    return math.exp(-zeta / b * 2.0 * math.log(zeta + b))


def zeta_from_cor(cor: float) -> float:
    """Inverse of `cor_from_zeta` (monotone decreasing): a bracketed root solve."""
    if not 0.0 < cor <= 1.0:
        raise ValueError(f"a surface CoR must lie in (0, 1], not {cor}")
    if cor == 1.0:
        return 0.0
    log_zeta = brentq(lambda lz: cor_from_zeta(math.exp(lz)) - cor, math.log(1e-8), math.log(1e4), xtol=1e-14)
    return math.exp(log_zeta)


@dataclass(frozen=True)
class FreeCollision:
    """Closed-form free collision (no thrust, no drag) of mass `m` at speed `v`."""

    duration_s: float
    peak_force_n: float
    t_peak_s: float
    cor: float


def free_collision(k_contact: float, zeta: float, mass: float, speed: float) -> FreeCollision:
    """Duration, peak force and CoR of a free collision, from the closed-form motion."""
    w = math.sqrt(k_contact / mass)
    c = 2.0 * zeta * math.sqrt(k_contact * mass)
    if zeta < 1.0:
        wd = w * math.sqrt(1.0 - zeta * zeta)
        duration = (math.pi - math.atan2(2.0 * zeta * math.sqrt(1.0 - zeta * zeta), 1.0 - 2.0 * zeta**2)) / wd

        def pen(t: float) -> tuple[float, float]:
            e = math.exp(-zeta * w * t)
            return speed / wd * e * math.sin(wd * t), speed * e * (math.cos(wd * t) - zeta * w / wd * math.sin(wd * t))
    else:
        b = math.sqrt(max(zeta * zeta - 1.0, 1e-300))
        r1, r2 = -w * (zeta - b), -w * (zeta + b)
        duration = 2.0 * math.log(r2 / r1) / (r1 - r2) if zeta > 1.0 else 2.0 / w

        def pen(t: float) -> tuple[float, float]:
            if zeta == 1.0:
                e = math.exp(-w * t)
                return speed * t * e, speed * e * (1.0 - w * t)
            return (
                speed / (r1 - r2) * (math.exp(r1 * t) - math.exp(r2 * t)),
                speed / (r1 - r2) * (r1 * math.exp(r1 * t) - r2 * math.exp(r2 * t)),
            )

    def force(t: float) -> float:
        d, dd = pen(t)
        return k_contact * d + c * dd

    def force_rate(t: float) -> float:  # dF/dt, with m·δ̈ = −(c·δ̇ + K·δ)
        d, dd = pen(t)
        return k_contact * dd - c / mass * (c * dd + k_contact * d)

    # The force rises from c·v only where c²/m < K (ζ < ½), to its one peak inside.
    t_peak = 0.0
    if force_rate(0.0) > 0.0 > force_rate(duration):
        t_peak = brentq(force_rate, 0.0, duration, xtol=duration * 1e-12)
    return FreeCollision(duration, force(t_peak), t_peak, -pen(duration)[1] / speed)
