"""A figure with its 95% interval, or absent with its reason (physics.md §3: every
estimate carries its uncertainty). The actuator lag's part of an error is shared by a
flight's pulses and, from the defaults' range, bounded: both are carried here so an
interval over many pulses neither averages it down nor takes it as Gaussian."""

from __future__ import annotations

import math
from dataclasses import dataclass

Z95 = 1.959963984540054


def z95_bounded(share: float) -> float:
    """The 95% half-width, in standard deviations, of an error that is a Gaussian plus
    a uniform holding `share` of its standard deviation.

    The actuator lag from the defaults is a range (physics.md: 5–20 ms), so its part of
    an estimate's error is bounded: uniform over ±√3 of its σ, whose 95% half-width is
    1.65 σ, not 1.96. Taken as Gaussian, an interval where that part dominates could not
    miss (on our sweep's flights with neither a command nor a vehicle file the truth lay
    within 1.67 σ of the defaults' τ_a in 102 of 102)."""
    share = min(max(share, 0.0), 1.0)
    a = math.sqrt(3.0) * share  # the uniform's half-range
    own = math.sqrt(max(1.0 - share * share, 0.0))  # the Gaussian's σ
    if a < 1e-6:
        return Z95
    if own < 1e-6:
        return 0.95 * a

    def g(x: float) -> float:  # ∫Φ = xΦ(x) + φ(x)
        return x * 0.5 * math.erfc(-x / math.sqrt(2.0)) + math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)

    def inside(h: float) -> float:  # P(|N(0, own²) + U(−a, a)| ≤ h)
        return own / (2.0 * a) * (g((h + a) / own) - g((h - a) / own) - g((a - h) / own) + g((-h - a) / own))

    lo, hi = 0.95 * a, Z95  # the pure uniform's and the pure Gaussian's: the answer lies between
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(mid) < 0.95 else (lo, mid)
    return 0.5 * (lo + hi)


@dataclass
class Estimate:
    """A number with its 95% interval and method, or absent with a reason."""

    value: float | None
    ci: tuple[float, float] | None = None
    method: str = ""
    reason: str | None = None
    # The signed part of the sigma (in the interval's scale: log for K) that every pulse of
    # the flight shares (the actuator lag's): it does not average down over pulses.
    common: float = 0.0
    bounded: bool = False  # ... and it is the defaults' τ_a range's: uniform (z95_bounded)
    z95: float = Z95  # the interval's half-width in sigmas

    @classmethod
    def absent(cls, reason: str) -> Estimate:
        return cls(None, None, "", reason)

    @classmethod
    def normal(cls, value: float, sigma: float, method: str, common: float = 0.0, bounded: bool = False
               ) -> Estimate:
        if not (math.isfinite(value) and math.isfinite(sigma)):
            return cls.absent(f"{method}: not finite")
        z = half_sigmas(sigma, common, bounded)
        return cls(float(value), (float(value - z * sigma), float(value + z * sigma)), method, common=common,
                   bounded=bounded, z95=z)

    @property
    def sigma(self) -> float | None:
        if self.value is None or self.ci is None:
            return None
        return (self.ci[1] - self.ci[0]) / (2 * self.z95)


def half_sigmas(sigma: float, common: float, bounded: bool) -> float:
    """A 95% interval's half-width in sigmas: Z95, or less where `common` is bounded."""
    return z95_bounded(abs(common) / sigma) if bounded and sigma > 0 else Z95
