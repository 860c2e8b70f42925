"""Which material a surface is, and how sure: the estimates against the library.

Each material is a box in (`e_s`, log `K_e`), its surfaces spread evenly over it.
The likelihood of a material is the chance of the estimate given a surface drawn
from its box: the estimate's density averaged over the box (`K_e` as a one-sided
constraint when only a lower bound is known); with a uniform prior over the
materials these give a probability per material. (The chance that the truth lies
in the box instead would favour wide boxes: an estimate that tells nothing would be
named the widest material.) A surface further than `UNKNOWN_SIGMAS` from every box
is `unknown`, rather than forced into a label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..config.materials import Material
from .estimate import SurfaceEstimate

UNKNOWN_SIGMAS = 4.0
COR_SIGMA_FLOOR = 0.01  # the model's own error on e_s, beyond the fit's
LOG_K_SIGMA_FLOOR = 0.10


@dataclass
class Classification:
    material: str | None  # a library name, "unknown", or None without an estimate
    confidence: float | None
    probabilities: dict[str, float]
    distance_sigmas: dict[str, float]
    basis: str


def _sf(x: float) -> float:
    """The standard normal's upper tail (math's erfc: scipy.stats costs 0.4 s to import)."""
    return 0.5 * math.erfc(x / math.sqrt(2.0))


def _box(value: float, sigma: float, lo: float, hi: float) -> tuple[float, float]:
    """(the estimate's density averaged over [lo, hi], distance from the box in sigmas)."""
    a, b = (lo - value) / sigma, (hi - value) / sigma
    # from the nearer tail, so that a box far out keeps its small probability
    p = _sf(a) - _sf(b) if a > 0 else _sf(-b) - _sf(-a)
    d = 0.0 if lo <= value <= hi else min(abs(value - lo), abs(value - hi)) / sigma
    return max(p / max(hi - lo, 1e-12), 1e-300), d


def _above(bound: float, sigma: float, lo: float, hi: float) -> tuple[float, float]:
    """(the chance that a surface drawn evenly from [lo, hi] lies above `bound`, known
    to ±sigma; distance in sigmas): the mean of Φ((x − bound)/σ) over the box, whose
    integral is σ·(uΦ(u) + φ(u))."""
    def g(x: float) -> float:
        u = (x - bound) / sigma
        return u * (1.0 - _sf(u)) + math.exp(-0.5 * u * u) / math.sqrt(2.0 * math.pi)

    p = sigma * (g(hi) - g(lo)) / max(hi - lo, 1e-12)
    return max(p, 1e-300), max((bound - hi) / sigma, 0.0)


def classify(surface: SurfaceEstimate, library: dict[str, Material]) -> Classification:
    es = surface.cor_surface
    if es.value is None:
        return Classification(None, None, {}, {}, "no surface CoR estimate")
    s_e = math.hypot(es.sigma or 0.0, COR_SIGMA_FLOOR)
    k = surface.k_surface
    basis = ["e_s"]
    lk: float | None = None
    s_k = LOG_K_SIGMA_FLOOR
    if k.value is not None and k.ci is not None:
        lk = math.log(k.value)
        s_k = math.hypot((math.log(k.ci[1]) - math.log(k.ci[0])) / (2 * k.z95), LOG_K_SIGMA_FLOOR)
        basis.append("K_e")
    elif surface.k_surface_lower is not None:
        basis.append("K_e ≥ lower bound")
    like, dist = {}, {}
    for name, mat in library.items():
        p_e, d_e = _box(es.value, s_e, *mat.cor_range)
        if lk is not None:
            p_k, d_k = _box(lk, s_k, math.log(mat.stiffness_range[0]), math.log(mat.stiffness_range[1]))
        elif surface.k_surface_lower is not None:
            p_k, d_k = _above(math.log(surface.k_surface_lower), LOG_K_SIGMA_FLOOR,
                              math.log(mat.stiffness_range[0]), math.log(mat.stiffness_range[1]))
        else:
            p_k, d_k = 1.0, 0.0
        like[name] = p_e * p_k
        dist[name] = math.hypot(d_e, d_k)
    total = sum(like.values())
    probs = {n: v / total for n, v in like.items()}
    best = max(probs, key=lambda n: probs[n])
    if min(dist.values()) > UNKNOWN_SIGMAS:
        nearest = min(dist, key=lambda n: dist[n])
        return Classification("unknown", None, probs, dist,
                              f"{' and '.join(basis)}; {dist[nearest]:.1f} σ from the nearest ({nearest})")
    return Classification(best, probs[best], probs, dist, " and ".join(basis))
