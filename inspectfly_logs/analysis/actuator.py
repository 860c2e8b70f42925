"""The command's clock and the actuator lag τ_a from the log itself: the command, the
force and the velocity.

A command logged without a header stamp (or beside a force without one) carries only
its receive time, which trails the force's by a few ms of its own: the thrust the
fits see comes that much late, a delay no first-order τ_a makes up. The controller
tells the offset (physics.md §4): it switches to `impact`, and its command steps, at
its first tick after a force sample above F_on. So at every impact the step trails
that sample by 0 to one tick; pooled, the impacts bound the command's offset.

A pulse barely tells τ_a (its fit holds it to the vehicle's value), yet it moves every
CoR by up to a few hundredths: the thrust's share of Δv goes through it. Over a flight
it is plain to see: the vehicle's velocity follows `Λ·v̇ = a − F − b·v + d`, with `a`
the logged command through the first-order lag. Integrated on a fine grid and
compared with the velocity signal (at the log's pooled velocity lag), τ_a is the lag
whose residual is least, once each short window's slow part (the disturbance, and the
integration's constant) is taken out. Pure numerics on a Flight's signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..flight import Signal
from .pulse_fit import MAX_ACTUATOR_LAG_S, MIN_ACTUATOR_LAG_S, Thrust, VehicleModel
from .segment import Segmentation

LAGS_S = np.arange(0.002, 0.0405, 0.001)  # the grid searched: physics.md's 5–20 ms and beyond
GRID_S = 1e-3  # the integration's step
WINDOW_S = 0.3  # a window's slow part (a quadratic in time) is the disturbance's, not the lag's
AROUND_S = (2.0, 1.0)  # each impact's stretch: the approach before it, the rebound after
MAX_STRETCHES = 30  # a long log's impacts, evenly chosen: the cost stays bounded
MIN_SAMPLES = 200  # velocity samples needed over all stretches
# The log's τ_a is off by more than its χ² curvature says: the velocity estimator is no
# pure delay, and the disturbance no quadratic over a window. The error is common to a
# log's windows (their scatter, a sandwich estimate, is two thirds of the curvature's σ,
# median), so it is the model's misfit, added in quadrature. On our sweep's 129 flights
# with a measured τ_a (ln τ_a off by 0.08 median, 0.30 at p95) the curvature's σ alone
# held the truth 0.84 of the time (RMS z 1.56); with the 15% floor it had, 0.99 (RMS
# 0.80); with 0.08 added, 0.95 (RMS 0.97), and on the drawn sweep's 117 0.97 (0.95).
# The validation flights' seven measured lags: RMS z 0.99 with it (1.56 without).
MISFIT_SIGMA_LN = 0.08


STEP_WINDOW_S = 0.02  # either side of the F_on crossing, where the command's step is sought ...
STEP_WINDOW_SHARE = 0.4  # ... and within this share of the impact window (its end steps too)
STEP_BEFORE_S = 0.3  # the command's ordinary changes, before the window (an earlier impact's steps
STEP_ORDINARY_PERCENTILE = 90.0  # among them are left out by a percentile) ...
STEP_OVER_ORDINARY = 5.0  # ... and a step is this many times larger


@dataclass(frozen=True)
class CommandOffset:
    offset_s: float  # the command's times less the force's clock
    sigma_s: float
    impacts: int  # the impacts whose steps agree


def _step_delays(command: Signal, seg: Segmentation, vm: VehicleModel) -> list[float]:
    """Per impact: its command step's time less that of its first force sample above F_on."""
    tc, u = command.t, command.values.astype(np.float64)
    window = min(STEP_WINDOW_S, STEP_WINDOW_SHARE * vm.impact_window)
    out = []
    for imp in seg.impacts:
        p = imp.pulses[0]
        above = np.nonzero(seg.corrected[p.i0 : p.i1 + 1] > vm.force_on)[0]
        if above.size == 0:
            continue
        t_on = float(seg.t[p.i0 + above[0]])
        lo, hi = np.searchsorted(tc, [t_on - window, t_on + window])
        b0 = np.searchsorted(tc, t_on - window - STEP_BEFORE_S)
        if hi - lo < 3 or lo - b0 < 10:
            continue
        du = np.abs(np.diff(u[lo:hi]))
        j = int(np.argmax(du))
        if du[j] <= STEP_OVER_ORDINARY * float(np.percentile(np.abs(np.diff(u[b0:lo])), STEP_ORDINARY_PERCENTILE)):
            continue  # no step stands out from the command's own changes
        out.append(float(tc[lo + j + 1]) - t_on)
    return out


def command_offset(command: Signal, seg: Segmentation, vm: VehicleModel) -> CommandOffset | None:
    """The command's clock less the force's, from its steps at the impacts (each trails
    its force sample by 0 to one command period): the middle of the offsets all the steps
    allow, 0 where that is one of them; None where no step shows."""
    if len(command) < 2:
        return None
    period = float(np.median(np.diff(command.t)))
    sample = float(np.median(np.diff(seg.t))) if seg.t.size > 1 else period
    return clock_offset(_step_delays(command, seg, vm), period, sample)


def clock_offset(delays: list[float], period: float, sample: float) -> CommandOffset | None:
    """A clock's offset from the force's, from the delays of what the controller did
    at its first tick after a force sample (each delay is the offset plus 0 to one
    controller `period`): the middle of the offsets all the delays allow, 0 where that
    is one of them; None without a delay."""
    if not delays:
        return None
    d = np.sort(np.array(delays))
    # The most delays that agree within a period (and a force sample: the crossing itself
    # may differ by one); an impact whose largest change was another's is left out.
    counts = np.searchsorted(d, d + period + sample, side="right") - np.arange(d.size)
    k = int(np.argmax(counts))
    agree = d[k : k + counts[k]]
    lo, hi = float(agree[-1]) - period, float(agree[0])  # the offset lies in (lo, hi]
    offset = 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)  # 0: the clocks agree as far as the steps tell
    return CommandOffset(offset, max(hi - lo, sample) / math.sqrt(12.0), int(agree.size))


@dataclass(frozen=True)
class LagEstimate:
    lag_s: float
    sigma_ln: float  # of ln τ_a, from the residual's curvature (correlation allowed for)
    samples: int


def _stretches(seg: Segmentation, t_lo: float, t_hi: float) -> list[tuple[float, float]]:
    onsets = [imp.pulses[0].t_onset for imp in seg.impacts]
    if len(onsets) > MAX_STRETCHES:
        onsets = [onsets[int(k)] for k in np.linspace(0, len(onsets) - 1, MAX_STRETCHES)]
    spans: list[list[float]] = []
    for t in onsets:
        lo, hi = max(t - AROUND_S[0], t_lo), min(t + AROUND_S[1], t_hi)
        if hi - lo < 4 * WINDOW_S:
            continue
        if spans and lo <= spans[-1][1]:
            spans[-1][1] = hi
        else:
            spans.append([lo, hi])
    return [(a, b) for a, b in spans]


def _residual_projector(tv: np.ndarray, windows: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per window: its samples and the matrix that removes a quadratic in time."""
    out = []
    for w in np.unique(windows):
        idx = np.nonzero(windows == w)[0]
        if idx.size < 8:
            continue
        x = tv[idx] - tv[idx].mean()
        design = np.column_stack([np.ones_like(x), x, x * x])
        q, _ = np.linalg.qr(design)
        out.append((idx, np.eye(idx.size) - q @ q.T))
    return out


def actuator_lag_from_log(command: Signal | None, velocity: Signal | None, seg: Segmentation,
                          vm: VehicleModel, velocity_lag: float) -> LagEstimate | None:
    """τ_a with its uncertainty, or None where the log cannot tell it (no command or
    velocity, too little flight, or a least residual at the grid's edge)."""
    if command is None or velocity is None or len(command) < 10 or len(velocity) < 10 or not seg.impacts:
        return None
    t_lo = max(float(command.t[0]), float(velocity.t[0]), float(seg.t[0])) + 0.1
    t_hi = min(float(command.t[-1]), float(velocity.t[-1]), float(seg.t[-1])) - 0.1
    tf, force = seg.t, seg.corrected
    chi = np.zeros(LAGS_S.size)
    n_total, rho_num, rho_den = 0, 0.0, 0.0
    best_resid: list[np.ndarray] = []
    for lo, hi in _stretches(seg, t_lo, t_hi):
        grid = np.arange(lo, hi, GRID_S)
        tv = velocity.t - velocity_lag  # where each velocity sample really belongs
        keep = (tv > lo + 0.05) & (tv < hi - 0.05)
        tv, vv = tv[keep], velocity.values[keep].astype(np.float64)
        if tv.size < 16:
            continue
        projectors = _residual_projector(tv, np.floor((tv - lo) / WINDOW_S).astype(np.int64))
        if not projectors:
            continue
        push = np.interp(grid, tf, force) + vm.drag * np.interp(grid, tv, vv)
        resid = np.empty((tv.size, LAGS_S.size))
        for k, lag in enumerate(LAGS_S):
            thrust = Thrust(command, float(lag), lo, hi).at(grid)
            acc = (thrust - push) / vm.mass
            speed = np.concatenate([[0.0], np.cumsum(0.5 * (acc[1:] + acc[:-1]) * GRID_S)])
            resid[:, k] = vv - np.interp(tv, grid, speed)
        for idx, proj in projectors:
            r = proj @ resid[idx]
            chi += np.sum(r * r, axis=0)
            n_total += idx.size - 3
            best_resid.append(r)
    if n_total < MIN_SAMPLES:
        return None
    k = int(np.argmin(chi))
    if k == 0 or k == LAGS_S.size - 1:
        return None  # no interior least: the log does not tell it
    # The residuals are correlated (the velocity estimator's filter, the model's misfit):
    # their lag-one correlation shrinks the samples to their effective number.
    for r in best_resid:
        col = r[:, k]
        rho_num += float(col[1:] @ col[:-1])
        rho_den += float(col @ col)
    rho = min(max(rho_num / rho_den if rho_den > 0 else 0.0, 0.0), 0.95)
    var = chi[k] / n_total  # the residual's variance at the least
    scale = (1.0 - rho) / (1.0 + rho) / var  # χ² per unit of summed squares, effective samples
    x = np.log(LAGS_S[k - 1 : k + 2])
    y = chi[k - 1 : k + 2] * scale
    a, b, _ = np.polyfit(x, y, 2)  # χ² ≈ a·(ln τ)² + b·ln τ + c
    if not a > 0:
        return None
    ln_lag = -b / (2 * a)
    if not math.log(LAGS_S[k - 1]) <= ln_lag <= math.log(LAGS_S[k + 1]):
        ln_lag = math.log(LAGS_S[k])
    lag = min(max(math.exp(ln_lag), MIN_ACTUATOR_LAG_S), MAX_ACTUATOR_LAG_S)
    return LagEstimate(lag, math.sqrt(1.0 / a), n_total)


def combined_lag(prior_lag: float, prior_sigma_ln: float, measured: LagEstimate) -> tuple[float, float]:
    """The prior's ln τ_a and the log's, by inverse variance; the log's with its model's
    misfit (`MISFIT_SIGMA_LN`) added to its curvature's σ."""
    s_m = math.hypot(measured.sigma_ln, MISFIT_SIGMA_LN)
    w_p, w_m = 1.0 / prior_sigma_ln**2, 1.0 / s_m**2
    ln_lag = (w_p * math.log(prior_lag) + w_m * math.log(measured.lag_s)) / (w_p + w_m)
    return math.exp(ln_lag), math.sqrt(1.0 / (w_p + w_m))
