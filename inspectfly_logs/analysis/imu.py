"""The push an IMU saw, for the pulse fits' thrust where no command is logged.

physics.md §3: an IMU gives the net force directly. Wherever the contact force is off
(before a touch, after its separation) the momentum equation `m·v̇ = a + d − b·v` makes
`m·v̇ + b·v` the thrust's and the disturbance's push, which the fits otherwise read off
the velocity's slope (tens of times noisier at 100–200 Hz) or leave free. The IMU is
checked against the velocity first: over blocks of the flight the change of velocity
must be the IMU's integral (its sign, scale and bias taken from there: an IMU mounted
otherwise, or with gravity on the axis), else it is not used, and the report says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..flight import Signal
from .segment import Segmentation

IMU_BLOCK_S = 0.2  # the check's blocks: the velocity's change over one against the IMU's integral
IMU_CLEAR_S = 0.06  # a block's ends this far from any pulse (the velocity lags the touch)
IMU_MIN_BLOCKS = 6
IMU_SCALE_RANGE = (0.8, 1.25)  # |scale| outside: not an acceleration in m/s² along the normal
IMU_MIN_SIGNIFICANCE = 10.0  # the scale this many of its sigmas from 0
IMU_MAX_OFFSET_S = 0.03  # the IMU's clock against the force's: searched this far either way
# ... and moved, and said, where it is off by more: under it the estimate is the sensor
# filter's delay (0.3–1.6 ms at 100–500 Hz), half an averaging IMU's period and the
# push's own change at a touch (0.6 ms on our flights), none of them the IMU's clock
IMU_OFFSET_MOVED_S = 0.003
IMU_GUARD_S = 0.002  # a sample this near a pulse (beyond one IMU period) is not free of its force


@dataclass(frozen=True)
class SeenThrust:
    """The push `m·(scale·a + bias) + b·v` at the IMU's samples, N."""

    t: np.ndarray  # s
    push: np.ndarray  # N
    sigma: float  # one sample's noise, N
    period: float  # the IMU's sample interval, s
    scale: float  # the IMU's acceleration times this, plus bias, is the velocity's rate
    bias: float  # m/s²

    def between(self, t_lo: float, t_hi: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The samples clear of the force in (t_lo, t_hi): a period and a guard in."""
        edge = self.period + IMU_GUARD_S
        sel = (self.t > t_lo + edge) & (self.t < t_hi - edge)
        return (self.t[sel], self.push[sel]) if sel.any() else None


def seen_thrust(imu: Signal | None, vel: Signal | None, seg: Segmentation, mass: float, drag: float
                ) -> tuple[SeenThrust | None, str | None]:
    """The IMU's push, checked against the velocity; or None and why (None, None: no IMU)."""
    if imu is None or len(imu) < 10:
        return None, None
    if vel is None or len(vel) < 10:
        return None, "the IMU was not used: no velocity to check it against"
    ok = np.isfinite(imu.values)
    ti, ai = imu.t[ok], imu.values[ok]
    if ti.size < 10:
        return None, "the IMU was not used: too few finite samples"
    spans = np.array([(p.t_onset, p.t_separation) for p in seg.pulses], dtype=float).reshape(-1, 2)
    lo, hi = max(ti[0], vel.t[0]), min(ti[-1], vel.t[-1])
    edges = np.arange(lo, hi, IMU_BLOCK_S)
    edges = edges[~_near(edges, spans, IMU_CLEAR_S)]
    if edges.size < IMU_MIN_BLOCKS + 1:
        return None, "the IMU was not used: too short a log to check it against the velocity"
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (ai[1:] + ai[:-1]) * np.diff(ti))])
    integral = np.diff(np.interp(edges, ti, cum))
    dv = np.diff(np.interp(edges, vel.t, vel.values))
    length = np.diff(edges)
    design = np.column_stack([integral, length])
    coef, *_ = np.linalg.lstsq(design, dv, rcond=None)
    resid = dv - design @ coef
    dof = max(dv.size - 2, 1)
    cov = float(resid @ resid) / dof * np.linalg.pinv(design.T @ design)
    scale, bias = float(coef[0]), float(coef[1])
    sd_scale = math.sqrt(max(float(cov[0, 0]), 0.0))
    if not (abs(scale) > IMU_MIN_SIGNIFICANCE * sd_scale and IMU_SCALE_RANGE[0] <= abs(scale) <= IMU_SCALE_RANGE[1]):
        return None, (f"the IMU was not used: its integral does not follow the velocity's change (scale "
                      f"{scale:.2f} ± {sd_scale:.2f}, for ±1)")
    period = float(np.median(np.diff(ti)))
    net = mass * (scale * ai + bias)  # m·v̇: the net force along the normal
    # On the force's clock: the touches' −F/m in the IMU against the force (a stamp
    # offset, or an IMU that averages over its period, moves them)
    offset = _offset_at_touches(ti, net, seg, spans)
    note = None
    if offset is not None and abs(offset) > IMU_OFFSET_MOVED_S:
        ti = ti + offset
        note = (f"the IMU's times were {-offset * 1e3:+.1f} ms off the force's (its touches against the force's): "
                "moved onto it")
    free = ~_near(ti, spans, period + IMU_GUARD_S)
    d = np.diff(ai[free]) if free.sum() > 3 else np.diff(ai)
    sigma_a = 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0)
    push = net + drag * np.interp(ti, vel.t, vel.values)
    sigma = max(mass * abs(scale) * sigma_a, 1e-3)
    return SeenThrust(ti, push, sigma, period, scale, bias), note


def _offset_at_touches(ti: np.ndarray, net: np.ndarray, seg: Segmentation, spans: np.ndarray) -> float | None:
    """The shift δ that puts the IMU's samples on the force's clock (sample i at
    `ti + δ`): where the force is on, `m·a ≈ push − F`, so `m·a + F(t + δ)` is least at
    the right δ (searched over ±IMU_MAX_OFFSET_S). None where the touches do not show
    (the force explains under half of the IMU's variance around them at the best δ:
    a soft surface under a strong push); its times are then left as they are.
    `spans`: the pulses' (onset, separation)."""
    if not seg.pulses:
        return 0.0
    near = _near(ti, spans, IMU_MAX_OFFSET_S)
    if int(near.sum()) < 4:
        return 0.0
    t, f = seg.t, seg.force - float(np.median([p.baseline_n for p in seg.pulses]))
    shifts = np.arange(-IMU_MAX_OFFSET_S, IMU_MAX_OFFSET_S + 1e-9, 2.5e-4)
    tn, an = ti[near], net[near]
    cost = np.array([float(np.sum((an + np.interp(tn + d, t, f)) ** 2)) for d in shifts])
    k = int(np.argmin(cost))
    if cost[k] > 0.5 * float(np.sum((an - np.mean(an)) ** 2)):
        return None
    if 0 < k < shifts.size - 1:  # a parabola through the neighbours
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        curve = c0 - 2 * c1 + c2
        return float(shifts[k] + (0.5 * (c0 - c2) / curve if curve > 0 else 0.0) * 2.5e-4)
    return float(shifts[k])


def _near(t: np.ndarray, spans: np.ndarray, margin: float) -> np.ndarray:
    """Which of `t` lie within `margin` of a span (onset, separation) of `spans`."""
    if spans.size == 0:
        return np.zeros(t.size, bool)
    order = np.argsort(spans[:, 0])
    starts, ends = spans[order, 0] - margin, np.maximum.accumulate(spans[order, 1] + margin)
    k = np.searchsorted(starts, t, side="right") - 1
    return (k >= 0) & (t < ends[np.maximum(k, 0)])


__all__ = ["IMU_GUARD_S", "SeenThrust", "seen_thrust"]
