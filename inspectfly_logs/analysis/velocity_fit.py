"""The velocity samples around a pulse (physics.md §3): the vehicle's momentum equation
`m·v̇ = a + d − b·v − F` with the fitted force and the reconstructed thrust, fitted to
them for the velocity's level, a disturbance `d` and its drift (held to a prior) and
the estimator's lag (the log's, pooled over its pulses; else the pulse's own). The
velocity alone leaves the CoR about ±0.05 at 100 Hz and 5 mm/s; its v⁻ is what it
adds to the force fit's. Also the thrust before a touch, from the velocity's slope or
the IMU's push, for fits without a command."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..core.sensor import first_order
from ..flight import Signal
from .imu import IMU_GUARD_S, SeenThrust
from .pulse_fit import DISTURBANCE_PRIOR_N, PUSH_MODEL_N, PulseFit, Thrust, VehicleModel, fitted_step, normal_inverse


@dataclass
class VelocityFit:
    v_in: float
    v_out: float | None
    cov: np.ndarray  # of (v_in, v_out)
    lag: float
    disturbance: float
    rms: float
    n: int
    chi2: np.ndarray | None = None  # the fit's χ² at each of VELOCITY_LAGS (rss over the best's variance): pooled
    beta: float = 0.0  # v⁻'s move per unit of the force fit's Δv, its known input (fit_velocity)


def fit_velocity(vel: Signal, fit: PulseFit, vm: VehicleModel, thrust: Thrust | None,
                 t_lo: float, t_hi: float, lags: np.ndarray, lag_sigma: float = 0.0) -> VelocityFit | None:
    """The momentum equation fitted to the velocity samples (module doc), at the best of
    `lags`. `lag_sigma`: the uncertainty of a single given lag (the log's); over a grid,
    the chosen lag's own. Either is carried into v⁻ and v⁺."""
    t0 = fit.t0
    if thrust is None:
        # Without a command the thrust is the pulse fit's step, which holds only while the
        # controller is in `impact` (its impact window from the switch): the velocity is
        # fitted that far (at least to the separation), enough for its drop to place the
        # estimator's lag.
        t_sep = fit.t_separation if fit.t_separation is not None else t0
        t_exit = fit.t_exit if fit.t_exit is not None else (
            (fit.t_switch if fit.t_switch is not None else t0) + vm.impact_window)
        t_hi = min(t_hi, max(t_sep, t_exit))
    if fit.t_separation is not None and fit.t_separation <= t_hi:
        separated, t1 = True, fit.t_separation
    else:
        # The contact force acts to the window's end: as far as the fitted motion reaches
        # (validation log_019's held foam, with the force left out after the touch: v⁻ 34σ low).
        t_hi = min(t_hi, fit.trajectory.t_end)
        separated, t1 = False, t_hi
    h = 2e-4
    # The grid starts at the touch at the latest: v⁻ is read at its row `n_back`. (A
    # window from after the touch, a touch soon after a window's end whose push had not
    # yet settled, gave a negative row, and v⁻ was read off the grid's far end:
    # validation log_022's quick touches within its contacts.)
    n_back = max(int(math.ceil((t0 - t_lo) / h)), 0)
    n_fwd = int(math.ceil((t_hi - t0) / h))
    grid = t0 + h * np.arange(-n_back, n_fwd + 1)
    mid = grid[:-1] + 0.5 * h
    force = np.zeros(mid.size)
    inside = (mid >= t0) & (mid <= t1)
    if inside.any():
        force[inside] = fit.trajectory.force_at(mid[inside])
    applied = thrust.with_lag(fit.actuator_lag_s).at(mid) if thrust is not None else fitted_step(fit, mid)
    known = applied - force
    b, m = vm.drag, vm.mass
    rho = math.exp(-b * h / m)
    gain = (1 - rho) / b if b > 0 else h / m
    phi = rho ** np.arange(grid.size)
    # Responses of v, from rest at the grid start, to a constant disturbance, to its drift
    # (a ramp from the touch) and to the known input (thrust minus the fitted contact force).
    psi = np.concatenate([[0.0], first_order(np.ones(mid.size), rho, gain)])
    ramp = np.concatenate([[0.0], first_order(mid - t0, rho, gain)])
    w = np.concatenate([[0.0], first_order(known, rho, gain)])
    basis = np.column_stack([phi, psi, ramp])
    tv, vv = vel.t, vel.values
    sel = (tv - lags.max() >= grid[0]) & (tv - lags.min() <= grid[-1])
    tv, vv = tv[sel], vv[sel]
    if tv.size < 8:
        return None

    def design(lag: np.ndarray | float, columns: int = 3) -> tuple[np.ndarray, np.ndarray]:
        """The design (…, n, columns) and targets (…, n) at each lag."""
        tq = tv - np.asarray(lag, dtype=float)[..., None]
        X = np.stack([np.interp(tq, grid, basis[:, j]) for j in range(columns)], axis=-1)
        return X, vv - np.interp(tq, grid, w)

    # The lag: every lag's two-column least squares (level and constant disturbance) at
    # once, by its normal equations; their χ² curves are pooled over the log's pulses.
    X_all, y_all = design(lags, 2)
    xtx = np.einsum("lni,lnj->lij", X_all, X_all)
    xty = np.einsum("lni,ln->li", X_all, y_all)
    try:
        coefs = np.linalg.solve(xtx, xty[..., None])[..., 0]
        rss = np.einsum("ln,ln->l", y_all, y_all) - np.einsum("li,li->l", coefs, xty)
    except np.linalg.LinAlgError:
        rss = np.array([np.sum((y - X @ np.linalg.lstsq(X, y, rcond=None)[0]) ** 2) for X, y in zip(X_all, y_all)])
    rss = np.maximum(rss, 0.0)
    dof = max(tv.size - 3, 1)  # the level, the disturbance and the lag
    chi2 = rss / max(float(rss.min()) / dof, 1e-30)
    if lags.size > 1:
        # The pulse's own lag (no log's yet): its uncertainty is carried as the log's is
        # (three 200 Hz bounces of our simulator: v⁻ 1.3σ off, RMS, without it; 1.0σ with).
        own = lag_of(lags, chi2)
        lag, lag_sigma = own.lag, own.sigma
    else:
        lag = best_lag(lags, rss)
    X, y = design(lag, 2)
    resid = y - X @ np.linalg.lstsq(X, y, rcond=None)[0]
    s2 = float(resid @ resid / dof)
    # At that lag, v⁻ and v⁺ with the disturbance's drift too: a slow random process, it
    # drifts over the window as the held force fit's does, held to the same prior (a change
    # of DISTURBANCE_PRIOR_N over the window). Without it the validation flights' v⁻ lay
    # 3.3σ from the truth, RMS, with a command logged (1.8σ with it).
    drift = np.diag([0.0, 0.0, s2 * (float(grid[-1] - grid[0]) / DISTURBANCE_PRIOR_N) ** 2])

    def solve(at: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Xs, ys = design(at)
        normal = Xs.T @ Xs + drift
        return np.linalg.lstsq(normal, Xs.T @ ys, rcond=None)[0], normal, Xs

    coef, normal, xs = solve(lag)
    cov_p = normal_inverse(normal) * s2
    k0 = n_back
    g_in = basis[k0]
    v_in = float(g_in @ coef + w[k0])
    # The fitted contact force is this fit's known input, so its v⁻ is not independent
    # of the force fit's: an impulse fitted too large lowers the velocity the samples
    # after the pulse are given, and the level that meets them rises. beta: v⁻'s move
    # per unit of the force fit's Δv (its contact force scaled), for `_apparent_cor`.
    # Only under a known thrust (logged or replayed): without one the fitted thrust's
    # levels are an input too, traded against the force, and the force's scale alone
    # does not say how v⁻ leans on the fit (with it there, the drawn sweep's CoR p95
    # with neither a command nor a vehicle file 0.039 → 0.049).
    beta = 0.0
    if thrust is not None:
        w_force = np.concatenate([[0.0], first_order(-force, rho, gain)])  # the force's part of w
        dv_force = -float(np.interp(t1, grid, w_force))
        if dv_force > 0:
            dcoef = np.linalg.lstsq(normal, xs.T @ -np.interp(tv - lag, grid, w_force), rcond=None)[0]
            beta = float(g_in @ dcoef) / dv_force
    if separated and thrust is not None:
        g_out = np.array([np.interp(t1, grid, basis[:, j]) for j in range(basis.shape[1])])
        v_out = float(g_out @ coef + np.interp(t1, grid, w))
        G = np.vstack([g_in, g_out])
    else:
        v_out = None
        G = g_in[None, :]
    cov = G @ cov_p @ G.T
    if lag_sigma > 0:
        # v⁻ (and v⁺) where the velocity drops fast move with the lag: its uncertainty
        # adds, along the same direction for both
        moved = []
        # (inside the lags searched: a flat χ² curve's σ can reach past them, where the
        # velocity's samples fall off the grid and tell nothing)
        for shifted in np.clip((lag - lag_sigma, lag + lag_sigma), VELOCITY_LAGS[0], VELOCITY_LAGS[-1]):
            cs, _, _ = solve(float(shifted))
            moved.append(G @ cs + (np.array([w[k0], np.interp(t1, grid, w)])[: G.shape[0]]))
        shift = 0.5 * (moved[1] - moved[0])
        cov = cov + np.outer(shift, shift)
    return VelocityFit(v_in, v_out, cov, lag, float(coef[1]), math.sqrt(s2), int(tv.size), chi2, beta)


# The estimator's lags searched, s. Below zero too: against a force on its receive times
# (a Float64 has no stamp), a stamped velocity leads by the force's receive lag, 2–8 ms.
VELOCITY_LAGS = np.arange(-0.010, 0.0405, 0.0005)


def best_lag(lags: np.ndarray, cost: np.ndarray) -> float:
    """The grid's minimum, refined by a parabola through its neighbours."""
    i = int(np.argmin(cost))
    lag = float(lags[i])
    if 0 < i < lags.size - 1:
        a, b, c = cost[i - 1], cost[i], cost[i + 1]
        denom = a - 2 * b + c
        if denom > 0:
            lag += 0.5 * (a - c) / denom * (lags[1] - lags[0])
    return lag


VELOCITY_LAG_SIGMA_FLOOR_S = 0.0005  # the grid's step: the pooled lag is not known better


@dataclass(frozen=True)
class VelocityLag:
    lag: float
    sigma: float  # from the pooled χ²'s curvature (Δχ² = 1), never under the floor


def pooled_velocity_lag(fits: Iterable[VelocityFit | None]) -> VelocityLag | None:
    """The velocity estimator's lag is the log's, not an impact's (issue 10, item 4):
    the lag whose χ², summed over every pulse's velocity fit, is least, with its
    uncertainty. None with fewer than two fits."""
    curves = [f.chi2 for f in fits if f is not None and f.chi2 is not None and f.chi2.size == VELOCITY_LAGS.size]
    if len(curves) < 2:
        return None
    return lag_of(VELOCITY_LAGS, np.sum(curves, axis=0))


def lag_of(lags: np.ndarray, chi2: np.ndarray) -> VelocityLag:
    """The lag at the least of a χ² curve over an even grid, its σ from the curvature."""
    i, step = int(np.argmin(chi2)), float(lags[1] - lags[0])
    sigma = 4.0 * step  # at the grid's edge, or flat: a few steps
    if 0 < i < chi2.size - 1 and (curvature := chi2[i - 1] - 2 * chi2[i] + chi2[i + 1]) > 0:
        sigma = step * math.sqrt(2.0 / curvature)
    return VelocityLag(best_lag(lags, chi2), max(sigma, VELOCITY_LAG_SIGMA_FLOOR_S))


def _line(t: np.ndarray, v: np.ndarray, at: float, *more: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A line through (t, v): its (level at `at`, slope), and the coefficients of `more`
    columns, with their covariance."""
    A_ = np.column_stack([np.ones_like(t), t - at, *more])
    coef, *_ = np.linalg.lstsq(A_, v, rcond=None)
    resid = v - A_ @ coef
    s2 = float(resid @ resid / max(t.size - A_.shape[1], 1))
    return coef, normal_inverse(A_.T @ A_) * s2


def line_at(t: np.ndarray, v: np.ndarray, at: float) -> tuple[float, float] | None:
    if t.size < 2:
        return None
    coef, cov = _line(t, v, at)
    return float(coef[0]), math.sqrt(max(float(cov[0, 0]), 0.0))


THRUST_BEFORE_S = 0.06  # the velocity this long before a touch tells the thrust then
THRUST_BEFORE_MIN_SAMPLES = 6
THRUST_BEFORE_MARGIN_S = 0.002  # ... ending this long before it
THRUST_SETTLED_LAGS = 3.0  # a law change's thrust transient, e^-3 = 5% left this many τ_a after it


def thrust_before(vel: Signal | None, t_onset: float, t_free: float, vm: VehicleModel,
                  lag: float, t_law: float | None = None) -> tuple[float, float] | None:
    """The thrust at the touch, from the momentum equation before it: `a₀ = m·v̇ + b·v`
    from a line through the velocity over the last THRUST_BEFORE_S (not before
    `t_free`, the previous pulse's end; the velocity taken `lag` back), with its sigma;
    None where too few samples. Soon after another touch the approach law is still
    catching up (on our flights 1.2 N against drag·v⁻ = 0.02 N), and the pulse's own
    samples barely tell it; the law eases as the speed comes up, so the line ends at
    the touch.

    `t_law`: when the previous touch's impact feed-forward ended. The thrust then falls
    to the next law's through the actuator lag: `u = a + w·e^{-(t - t_law)/τ_a}`. Where
    that tail reaches into the span, it is fitted with the line (its `w`, a third
    column): a line alone gives the mean push over the span, and the tail lifts that far
    above the push at the touch (sweep flight 235's sixth pulse: 6.6 N for 3.0 N, and
    `e_s` 0.81 for 0.89 outside its interval; with the tail, 3.1 ± 1.3 N)."""
    if vel is None or len(vel) < 2:
        return None
    # A slow estimator (50 Hz) has too few samples in THRUST_BEFORE_S: its line spans
    # THRUST_BEFORE_MIN_SAMPLES of them (sweep flight 45: no line, and a push of 8.8 N
    # fitted for 0.7 N)
    span = max(THRUST_BEFORE_S, (THRUST_BEFORE_MIN_SAMPLES + 0.5) * float(np.median(np.diff(vel.t))))
    lo = max(t_onset - span, t_free + 0.01)
    tv = vel.t - lag
    sel = (tv >= lo) & (tv <= t_onset - THRUST_BEFORE_MARGIN_S)
    if int(sel.sum()) < THRUST_BEFORE_MIN_SAMPLES:
        return None
    ts, vs = tv[sel], vel.values[sel]
    if t_law is None or not (ts[0] - THRUST_SETTLED_LAGS * vm.actuator_lag < t_law < t_onset):
        coef, cov = _line(ts, vs, t_onset)
        grad = np.array([vm.drag, vm.mass])
        return float(grad @ coef), math.sqrt(max(float(grad @ cov @ grad), 0.0))
    # The tail's shape is τ_a's: the push at the touch at τ_a, and its spread over τ_a's
    # own uncertainty (its sigma in ln) added.
    (mean, var), low, high = (
        _push_after_tail(ts, vs, t_onset, t_law, vm, vm.actuator_lag * math.exp(k * vm.actuator_lag_sigma))
        for k in (0.0, -1.0, 1.0))
    return mean, math.sqrt(var + (0.5 * (high[0] - low[0])) ** 2)


PUSH_LINE_S = 0.025  # the push at a touch: a line through the IMU's samples this long before it


def imu_push_before(seen: SeenThrust, t_lo: float, t_at: float) -> tuple[float, float] | None:
    """`thrust_before` from the IMU: the push at `t_at` from a line through its last
    samples in (t_lo, t_at) (over PUSH_LINE_S, or four samples; at least three), with its
    sigma: the residuals', never under the IMU's own noise's (so scaled by the line's
    misfit where the push curves: a law catching up after a bounce), and PUSH_MODEL_N."""
    got = seen.between(max(t_lo, t_at - max(PUSH_LINE_S, 4 * seen.period) - seen.period - IMU_GUARD_S), t_at)
    if got is None or got[0].size < 3:
        return None
    ts, ps = got
    coef, cov = _line(ts, ps, t_at)
    x = ts - t_at
    noise = seen.sigma**2 * float(np.sum(x**2) / (x.size * np.sum(x**2) - np.sum(x) ** 2))  # σ²·(AᵀA)⁻¹₀₀
    return float(coef[0]), math.hypot(math.sqrt(max(float(cov[0, 0]), noise)), PUSH_MODEL_N)


def _push_after_tail(ts: np.ndarray, vs: np.ndarray, t_onset: float, t_law: float, vm: VehicleModel,
                     tau: float) -> tuple[float, float]:
    """`thrust_before`'s push at the touch, and its variance, where the feed-forward's
    tail `w·e^{-(t - t_law)/τ}` is in the span: `v = v(t_onset) + slope·(t - t_onset)
    + w/m·(H(t) - H(t_onset))`, H' the tail's shape (1 before `t_law`)."""
    def tail_integral(x: np.ndarray) -> np.ndarray:
        return np.where(x < t_law, x, t_law + tau * (1.0 - np.exp(-np.maximum(x - t_law, 0.0) / tau)))

    coef, cov = _line(ts, vs, t_onset, tail_integral(ts) - tail_integral(np.array(t_onset)))
    grad = np.array([vm.drag, vm.mass, vm.mass * math.exp(-(t_onset - t_law) / tau)])
    return float(grad @ coef), max(float(grad @ cov @ grad), 0.0)
