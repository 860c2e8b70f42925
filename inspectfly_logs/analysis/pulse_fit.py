"""The whole-pulse fit (physics.md §3): the no-tension Kelvin–Voigt model (contact.py)
flown exactly (dynamics.py) from the touch, with the applied thrust reconstructed from
the logged command through the actuator lag, fitted to the bias-corrected force samples
by non-linear least squares: `K_t`, `ζ`, `v⁻`, the onset time and the actuator lag τ_a
(held to the vehicle's) free.

Without a command the thrust is the controller's (physics.md §4) as levels to fit: a₀
until it switches to `impact` (drag·v⁻ after a steady approach; soon after another
touch fitted, held to the velocity's slope before it, or to the IMU's push where one is
logged: imu.py), a₁ for its impact window (the IMU's samples after the separation, rows
of it), and after it, where the pulse outlasts the window, the law the controller runs
next: `contact`'s force PI toward a fitted F_d (held to the vehicle's) while the force
is on and the task has a contact time (the measured force above F_off at the window's
end), else the approach or retreat law, a level a₂ and its feedback −K_pv on the
velocity; the gains of either, uncertain, carried into the covariance. It gives `K_t`,
the surface CoR `e_s = e(ζ)`, the separation and the impulse, with their covariance.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np

from ..core.contact import damping
from ..core.dynamics import (
    JF,
    N_STATE,
    ONE,
    A,
    AxisModel,
    D,
    ExactAxis,
    ModalMotion,
    ModalTangent,
    Mode,
    S,
    Trajectory,
    U,
    V,
    Y,
    mode_matrix,
    mode_matrix_derivatives,
    moved_transitions,
    picoseconds,
    piece_index,
)
from ..core.sensor import LowpassGrid, first_order
from ..core.solvers import LeastSquaresResult, brentq, expm, least_squares
from ..flight import ControllerState, Signal
from .imu import SeenThrust
from .segment import Pulse, Segmentation

HELD_FIT_WINDOW_S = 0.15
LAG_PARAM = 6  # ln τ_a's place in _fly's parameters (the fit's last: fitted, held to its prior)
BEFORE_PARAM = 7  # without a command: the thrust before the switch, a₀ (after ln τ_a; drag·v⁻ unless fitted)
AFTER_PARAM = 8  # ... and after the impact window, a₂ (the thrust holds a₁ to the window's end unless fitted)
GAIN_PARAM = 9  # ... and the approach law's velocity gain's offset there, g: u = a₂ + (g − K_pv)·(v − v(exit)) + …
FORCE_GAIN_PARAMS = (10, 11)  # ... or the contact law's gains' offsets from the vehicle's (ΔK_pf, ΔK_if)
ZETA_BOUNDS = (1e-3, 8.0)  # the fit's damping ratio is searched inside these
OVERDAMPED_ZETA = 2.0  # no library surface lies above it (e_s < 0.01): without a command, a damper
MIN_ACTUATOR_LAG_S, MAX_ACTUATOR_LAG_S = 1e-3, 0.05
STRAINED_LAG_SIGMAS = 3.0  # a fit's τ_a this many of its prior's sigmas off: the model misfits (fit_pulse)
PUSH_START = 0.9  # of u_max: the last starting point of a fit's thrust without a command
ACTUATOR_LAG_SIGMA_LN = math.log(20.0 / 5.0) / math.sqrt(12.0)  # τ_a from defaults: log-uniform on 5–20 ms (physics.md)
ACTUATOR_LAG_SIGMA_LN_FILE = 0.15  # τ_a from the user's vehicle file: a specification, ±15%
FORCE_GAIN_SIGMA_FILE = 0.15  # the contact law's gains from the vehicle file, relative (without one: ±100%)
MAX_LOWPASS_TAU_SAMPLES = 20.0  # a 100 Hz filter on a 2 kHz sensor is τ ≈ 3 samples
LOWPASS_SUBSTEPS = (2, 16)  # the model force is linear between nodes 1/2 to 1/16 of a sample apart (core/sensor.py)


def lowpass_substeps(samples: int, peak_n: float, sigma_n: float) -> int:
    """Nodes a sample for the low-pass's input, so that its linear interpolation misses
    the pulse by under a tenth of the noise. A pulse is about half a sine of `samples`
    samples; linear between nodes `π/(n·S)` of a half-period apart, it misses by
    `peak·(π/(n·S))²/8`. (Two a sample missed a 15-sample concrete pulse of 60 N by
    0.1 N, and the fit paid for it with the filter's constant, 10–30% low, and the
    damping: `e_s` +0.02 on the validation flights.)"""
    need = math.pi / max(samples, 1) * math.sqrt(max(peak_n, 0.0) / (0.8 * max(sigma_n, 1e-3)))
    return int(min(max(math.ceil(need), LOWPASS_SUBSTEPS[0]), LOWPASS_SUBSTEPS[1]))


DISTURBANCE_PRIOR_N = 0.1  # a small slow force (wind, downwash): the prior on a pulse's disturbance
MAX_DISTURBANCE_SLOPE = 20.0  # N/s: the disturbance drifting over a pulse's fit, bounded ...
PUSH_MODEL_N = 0.1  # what a no-command fit's push, constant from the touch, misses of the IMU's (N)


@dataclass(frozen=True)
class VehicleModel:
    mass: float  # the operational-space inertia Λ along the normal
    tool_stiffness: float
    drag: float
    actuator_lag: float
    max_force: float = 15.0  # the controller's u_max: bounds a fitted thrust
    force_on: float = 0.8  # the controller's F_on: above it, it switches to `impact`
    actuator_lag_sigma: float = ACTUATOR_LAG_SIGMA_LN  # of ln τ_a: the prior the fit's τ_a is held to
    controller_rate: float = 500.0  # its ticks, Hz
    impact_window: float = 0.03  # T_imp: how long it holds its impact feed-forward, s
    velocity_gain: float = 8.0  # K_pv of its approach and retreat laws, N per m/s
    velocity_gain_sigma: float = 8.0  # ... how far it may be off (the defaults': wholly)
    velocity_gain_d: float = 0.2  # K_dv of those laws, on the error filtered over τ_d, N·s²/m
    velocity_derivative_filter: float = 0.02  # τ_d, s
    approach_velocity: float = 0.2  # v_ref of the approach law, m/s ...
    retreat_velocity: float = -0.2  # ... and of the retreat law
    reference_velocity_sigma: float = 1.0  # ... how far either may be off, relative (the defaults': wholly)
    next_state: ControllerState | None = None  # a pulse's: the state the log says followed its impact window
    force_off: float = 0.4  # F_off: above it at the window's end, the controller enters `contact` ...
    contact_time: float = 3.0  # ... for its task time (0: it retreats at once)
    desired_force: float = 2.0  # F_d of its contact law: without a command the fit finds it, held to this
    desired_force_sigma: float = 2.0  # ... this loosely (the defaults': wholly)
    force_gains: tuple[float, float] = (0.1, 3.0)  # (K_pf, K_if) of its contact law
    force_gains_sigma: tuple[float, float] = (0.1, 3.0)  # ... how far they may be off (the defaults': wholly)
    imu_push: SeenThrust | None = None  # the log's IMU's push where the force is off (imu.py; used without a command)


class Thrust:
    """The applied thrust `a(t)`: the command (held) through the actuator lag. `logged`:
    the log's own command on the force's clock (else the vehicle file's controller
    replayed, or a command whose offset from the force was measured: fit_pulse)."""

    def __init__(self, command: Signal, lag: float, t_lo: float, t_hi: float, logged: bool = True) -> None:
        self.logged = logged
        t, u = command.t, command.values.astype(np.float64)
        lo = max(int(np.searchsorted(t, t_lo - 10 * lag - 0.05)) - 1, 0)  # the lag's sensitivity moves it by 0.1%
        hi = min(int(np.searchsorted(t, t_hi)) + 1, t.size)
        self._lagged: dict[float, Thrust] = {}
        self._set(t[lo:hi], u[lo:hi], lag)

    def with_lag(self, lag: float) -> Thrust:
        """The same commands through another actuator lag (for the lag's sensitivity), kept."""
        if lag == self.lag:
            return self
        other = self._lagged.get(lag)
        if other is None:
            if len(self._lagged) > 64:
                self._lagged.clear()
            other = self._lagged[lag] = Thrust.__new__(Thrust)
            other._lagged, other.logged = {}, self.logged
            other._set(self.tk, self.uk, lag)
        return other

    def _set(self, tk: np.ndarray, uk: np.ndarray, lag: float) -> None:
        self.tk, self.uk = tk, uk
        self.lag = lag
        ak = np.empty_like(self.uk)
        if self.uk.size:
            ak[0] = self.uk[0]
            if lag > 0:
                rho = np.exp(-np.diff(self.tk) / lag)
                if rho.size and np.ptp(rho) < 1e-12:  # regular ticks: the recurrence in one call
                    r = float(rho[0])
                    ak[1:] = first_order(self.uk[:-1], r, 1.0 - r, r * self.uk[0])
                else:
                    for k in range(1, ak.size):
                        ak[k] = self.uk[k - 1] + (ak[k - 1] - self.uk[k - 1]) * rho[k - 1]
            else:
                ak[1:] = self.uk[:-1]
        self.ak = ak
        self._dak: np.ndarray | None = None  # d ak / d ln τ_a, when first asked (`lag_derivative`)
        self.period = float(np.median(np.diff(self.tk))) if self.tk.size > 1 else 2e-3

    def lag_derivative(self, t: float) -> float:
        """`∂a(t)/∂ln τ_a`, the commands keeping their times: at the ticks
        `∂a_k = ρ·∂a_{k−1} + (a_{k−1} − u_{k−1})·ρ·Δ/τ_a` (ρ = e^{−Δ/τ_a}), and between them
        `a = u_k + (a_k − u_k)·e^{−δ/τ_a}` moves by `(∂a_k + (a_k − u_k)·δ/τ_a)·e^{−δ/τ_a}`."""
        lag = self.lag
        if lag <= 0 or self.uk.size == 0:
            return 0.0
        if self._dak is None:
            dak = np.zeros_like(self.ak)
            if self.uk.size > 1:
                gaps = np.diff(self.tk) / lag
                rho = np.exp(-gaps)
                drive = (self.ak[:-1] - self.uk[:-1]) * gaps
                if np.ptp(rho) < 1e-12:  # regular ticks: the recurrence in one call
                    dak[1:] = first_order(drive, float(rho[0]), float(rho[0]))
                else:
                    for k in range(1, dak.size):
                        dak[k] = rho[k - 1] * (dak[k - 1] + drive[k - 1])
            self._dak = dak
        k = int(self._index(np.array([t]))[0])
        delta = (t - float(self.tk[k])) / lag
        return float((self._dak[k] + (self.ak[k] - self.uk[k]) * delta) * math.exp(-delta))

    def _index(self, t: np.ndarray) -> np.ndarray:
        return piece_index(self.tk, t)

    def command(self, t: np.ndarray | float) -> np.ndarray:
        return self.uk[self._index(np.atleast_1d(t))]

    def at(self, t: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = self._index(t)
        if self.lag <= 0:
            return self.uk[k]
        return self.uk[k] + (self.ak[k] - self.uk[k]) * np.exp(-(t - self.tk[k]) / self.lag)

    def breaks(self, t0: float, t1: float) -> np.ndarray:
        return self.tk[(self.tk > t0) & (self.tk < t1)]


@dataclass(kw_only=True)
class PulseFit:
    k_contact: float
    zeta: float
    v_in: float
    t0: float
    lowpass_tau_s: float  # the sensor's low-pass time constant, fitted (0: none)
    lowpass_substeps: int  # the low-pass's input nodes a sample (lowpass_substeps)
    preload: tuple[float, float, float] | None  # no command logged: the thrust's levels (a₀, a₁, a₂)
    t_switch: float | None  # no command logged: when the command stepped (the controller's `impact`)
    t_exit: float | None  # ... and when it stepped again to a₂ (the impact window's end), if fitted
    before_free: bool  # a₀ fitted (else drag·v⁻)
    a0_prior: tuple[float, float] | None  # ... held to this (mean, sigma)
    v_prior: tuple[float, float] | None  # v⁻ held to the velocity's level (mean, sigma): it is in v_in already
    actuator_lag_s: float  # τ_a as the pulse fitted it, held to the vehicle's (its prior)
    disturbance_slope: float | None  # with the thrust known: the disturbance's drift over the pulse, N/s
    cov: np.ndarray  # of `params`, ln τ_a last
    t_separation: float | None
    v_out: float | None
    impulse: float
    impulse_sigma: float
    dv_cov: np.ndarray  # covariance of (v_in, Δv = v_in − v_out) from the fit, the actuator lag's part included
    dv_noise_cov: np.ndarray  # ... from the samples' noise alone
    dv_lag: np.ndarray  # d(v_in, Δv)/d ln τ_a: the actuator lag's common part (σ: `lag_sigma`)
    lag_sigma: float  # of the fitted ln τ_a
    lag_bounded: bool  # ... which is the defaults' range (5–20 ms), untold by the pulse: bounded, not Gaussian
    dv_gain: np.ndarray  # (v_in, Δv) moved by each unknown gain of the law after the window at 1σ (rows)
    rms_n: float
    n: int
    trajectory: Trajectory
    params: np.ndarray  # the fitted x (fit_pulse's theta), ln τ_a last: a warm start for another fit
    alternative: Alternative | None = None  # the fit not chosen, where the samples hardly chose (_better)
    strain_scale: float = 1.0  # the factor `cov` was scaled by, its τ_a strained past its prior (fit_pulse)

    @property
    def separated(self) -> bool:
        return self.t_separation is not None


@dataclass(frozen=True)
class Alternative:
    """A fit with one thrust level more or less than the one chosen: its Akaike weight
    and where it put (ln K, ln ζ) and (v⁻, Δv)."""
    weight: float
    params: np.ndarray  # (ln K, ln ζ)
    dv: np.ndarray  # (v⁻, Δv); Δv NaN where it did not separate

    @classmethod
    def of(cls, fit: PulseFit, weight: float) -> Alternative:
        return cls(weight, fit.params[:2].copy(), _velocities(fit))


def _velocities(fit: PulseFit) -> np.ndarray:
    """(v⁻, Δv) of a fit; Δv NaN where it did not separate."""
    return np.array([fit.v_in, fit.v_in - fit.v_out if fit.v_out is not None else math.nan])


def with_alternative(fit: PulseFit, alt: Alternative | None) -> PulseFit:
    """`fit` with the variance of the model choice: the other fit's weight times its
    squared shift from `fit`, in (ln K, ln ζ) and (v⁻, Δv), added to `fit`'s own.
    Burnham & Anderson's unconditional variance also weighs in the other fit's own
    variance; where one more level leaves K_t undetermined that made intervals 40×
    wide (validation log_008, log_022), so only the shift is taken. Kept on the fit,
    so that a fit again from it (another actuator or velocity lag) is widened alike."""
    if alt is None:
        return fit
    w = alt.weight
    d = alt.params - fit.params[:2]
    cov = fit.cov.copy()
    cov[:2, :2] += w * np.outer(d, d)
    d_dv = alt.dv - _velocities(fit)
    d_dv[~np.isfinite(d_dv)] = 0.0
    return replace(fit, cov=cov, alternative=alt, dv_cov=fit.dv_cov + w * np.outer(d_dv, d_dv),
                   dv_noise_cov=fit.dv_noise_cov + w * np.outer(d_dv, d_dv))


SUBSTEPS = 4  # separation searched on a grid of a quarter step, then refined to ROOT_TOL_S
_SUBSTEP_FRACTIONS = np.arange(1, SUBSTEPS + 1) / SUBSTEPS
# The touch's and separation's roots: the separation is a node of the sensor filter's
# grid, so its error is the residuals' (1e-10 s was 1e-4 N on a stiff pulse's slope);
# the transitions are taken to the picosecond.
ROOT_TOL_S = 1e-12
T0_PARAM = 3  # the touch time's place in _fly's parameters (and in fit_pulse's x)
# _fly's parameters that move the contact mode's matrix: ln K_t, ln ζ, ln τ_a
MATRIX_PARAMS = (0, 1, LAG_PARAM)
# _fly's parameters whose derivatives a flight carries: v⁻ and the levels (the motion is
# linear in them), the touch time t0 (the motion from a later start), and the matrix's
TANGENT_PARAMS = (0, 1, 2, T0_PARAM, 5, LAG_PARAM, BEFORE_PARAM, AFTER_PARAM)
# The touch's column differences the force's step through the sensor's filter on one
# flight: over a step of √ε·t0 (0.16 µs at 10 s) against a filter of τ under a µs (a fit
# whose filter went to nothing, τ/h → 0) the step's answer e^{−(t−t0)/τ} is far from
# linear, and the column came out 11% off at the first sample after a touch within a few
# τ of it (validation log_018's touch at 10.836 s: its fit crawled 150 flights unconverged,
# the cost's gap falling a few percent a step). So the step is held to this share of τ.
TOUCH_STEP_SHARE = 1e-3
TOUCH_PINNED = 1e-3  # a fitted touch this close to an end of its sample interval (a share of it) sits on it
FILTER_X = 4  # the sensor's low-pass constant's place in fit_pulse's x (τ/h), which _fly does not see


def _fly(theta: np.ndarray, vm: VehicleModel, thrust: Thrust | None, t_end: float,
         t_switch: float | None = None, t_exit: float | None = None,
         relaxing: tuple[float, float, float] | None = None,
         tangents: tuple[int, ...] = (), after_law: str = "approach",
         seen_velocity: tuple[np.ndarray, np.ndarray] | None = None
         ) -> tuple[Trajectory, float | None, float | None]:
    """The contact model flown from the touch; returns its trajectory and (t_sep, v_sep).

    `relaxing` (t_sep, |v_sep|, its σ): the touch before separated then, at that speed, and
    the surface is still coming back from it (physics.md §3: its deformation, c_t·|v_sep|/K_t
    at the separation, relaxes as exp(−K_t·t/c_t)): the touch meets it deformed by s₀,
    and the force begins at K_t·s₀ + c_t·v⁻.

    `tangents` (of TANGENT_PARAMS): the motion's derivatives by them are carried along
    (`Trajectory.carry_tangents`): the states are linear in v⁻ and the levels, so their
    derivatives move with the same transition matrices; so does t0's, from `−M·z₀` plus
    what of z₀ moves with t0 (the motion's own rate at the touch, taken back: the
    inputs after it keep their times). ln K_t, ln ζ and ln τ_a (MATRIX_PARAMS) move the
    contact mode's matrix: their derivatives also gain `∂Φ·z` a step (ModalTangent),
    and start from what the touch's state owes them (the surface's deformation left,
    relaxing at c_t/K_t; the logged thrust through the lag). The contact force is
    continuous at the separation, so moving it adds nothing (after it the force and its
    derivatives are 0). Where the flight touches again after it, a law's feedback runs
    from the touch, or the contact mode has no closed form, `traj.tangents_ok` is False.

    Until the separation the motion is the contact mode's closed form, evaluated at a
    run of steps at once (ModalMotion): one run while the thrust's command holds (all of
    it without a logged command), one a command otherwise. After it, the free motion
    (and any new touch) is stepped exactly by ExactAxis."""
    k, zeta, v_in, t0 = math.exp(theta[0]), math.exp(theta[1]), theta[2], theta[3]
    if len(theta) > LAG_PARAM:  # another actuator lag than the vehicle's (its sensitivity)
        lag = math.exp(theta[LAG_PARAM])
        vm = replace(vm, actuator_lag=lag)
        thrust = thrust.with_lag(lag) if thrust is not None else None
    step = thrust.period if thrust is not None else 1e-3
    tick = 1.0 / vm.controller_rate
    model, matrices, contact = _contact_model(vm, k, zeta)
    traj = Trajectory(model, matrices)
    col = {q: c for c, q in enumerate(tangents)}
    dz = np.zeros((N_STATE, len(tangents)))  # d z / d theta[tangents]
    # the matrix's parameters among them: their derivatives are driven by the motion too
    moving = [q for q in MATRIX_PARAMS if q in col]
    moved_by = contact.tangents() if moving else {}
    if moved_by is None:  # no closed form (a repeated eigenvalue): no tangents this flight
        traj.tangents_ok, moving, moved_by = False, [], {}
    m_cols, m_rows = [col[q] for q in moving], [MATRIX_PARAMS.index(q) for q in moving]
    if tangents:
        traj.carry_tangents(len(tangents), {col[q]: moved_by[q] for q in moving})
    z = np.zeros(N_STATE)
    z[ONE], z[V] = 1.0, v_in
    if 2 in col:
        dz[V, col[2]] = 1.0
    moved = np.zeros(N_STATE)  # what of the touch's state moves with t0 (the t0 tangent's start, `−M·z₀` besides)
    if relaxing is not None:
        z[Y] = z[S] = deformation_left(k, model.c_contact, t0, relaxing)
        if t0 > relaxing[0]:
            moved[Y] = moved[S] = -z[Y] * k / model.c_contact  # its relaxation, exp(−K_t·t/c_t)
        # ... its relaxation time c_t/K_t = 2ζ·sqrt(m/K_t): d ln/d ln K_t = −1/2, d ln/d ln ζ = 1
        by_relax = z[Y] * (1.0 + max(t0 - relaxing[0], 0.0) * k / model.c_contact)
        for q, d_ln_relax in ((0, -0.5), (1, 1.0)):
            if q in moving:
                dz[Y, col[q]] = dz[S, col[q]] = by_relax * d_ln_relax
    exit_ = math.inf
    if thrust is not None:
        z[A], z[U] = float(thrust.at(t0)[0]), float(thrust.command(t0)[0])
        moved[A] = (z[U] - z[A]) / thrust.lag if thrust.lag > 0 else 0.0  # the logged thrust keeps its times
        if LAG_PARAM in moving:
            dz[A, col[LAG_PARAM]] = thrust.lag_derivative(t0)
        breaks = thrust.breaks(t0, t_end)
    else:
        # No command logged: the command holds the steady approach's (drag·v⁻; a following
        # pulse's a₀, fitted) until the controller switches to its impact feed-forward at
        # `t_switch` (it saw the force pass F_on), then steps to a₁, reached through the
        # actuator lag.
        # With `t_exit` (the window's end, T_imp later) the controller's next law takes
        # over, at its ticks (physics.md §4), `after_law` (fit_pulse's: the logged
        # state's, else the measured force's): `contact`, its force PI toward F_d (theta's AFTER_PARAM), or
        # the approach or retreat law, a₂ there (AFTER_PARAM) and its velocity feedback
        # −K_pv + g (GAIN_PARAM) from the velocity at the window's end.
        z[A] = z[U] = vm.drag * v_in if len(theta) <= BEFORE_PARAM else theta[BEFORE_PARAM]
        if len(theta) <= BEFORE_PARAM and 2 in col:
            dz[A, col[2]] = dz[U, col[2]] = vm.drag
        elif BEFORE_PARAM in col:
            dz[A, col[BEFORE_PARAM]] = dz[U, col[BEFORE_PARAM]] = 1.0
        switch = t0 if t_switch is None else max(t_switch, t0)
        exit_ = t_exit if t_exit is not None and len(theta) > AFTER_PARAM else math.inf
        breaks = np.arange(t0 + step, min(t_end, exit_), step)
        if exit_ < t_end:
            breaks = np.append(breaks, exit_ + tick * np.arange(1, int((t_end - exit_) / tick) + 1))
        for at in (switch, exit_):
            if t0 < at < t_end:
                breaks = np.sort(np.append(breaks, at))
        breaks = breaks[breaks < t_end]
    slope, drifting = 0.0, thrust is not None and len(theta) > BEFORE_PARAM  # the disturbance's drift, fitted
    if thrust is not None:
        z[D] = theta[5]  # the fitted disturbance at the touch ...
        if 5 in col:
            dz[D, col[5]] = 1.0
        slope = float(theta[BEFORE_PARAM]) if len(theta) > BEFORE_PARAM else 0.0  # ... drifting (N/s)
    points = np.concatenate([[t0], breaks, [t_end]])
    dcommands = np.zeros((points.size, len(tangents)))  # the commands' derivatives
    if thrust is not None:
        commands = thrust.command(points)
    else:
        commands = np.where(points < switch, z[U], theta[5])
        dcommands[:] = np.where((points < switch)[:, None], dz[U], _unit(col, 5))
        if exit_ < t_end:
            commands = np.where(points < exit_, commands, theta[AFTER_PARAM])
            dcommands = np.where((points < exit_)[:, None], dcommands, _unit(col, AFTER_PARAM))
    traj._modal = contact.modal  # the force at the samples comes from the same closed form
    extra = theta[GAIN_PARAM:] if thrust is None else ()
    gain, d_kp, d_ki = (float(extra[q]) if len(extra) > q else 0.0 for q in range(3))
    k_pf, k_if = vm.force_gains[0] + d_kp, vm.force_gains[1] + d_ki
    traj.law = None  # after the window: "contact" or "approach" (physics.md §4)
    dsteps = np.zeros(points.size, dtype=bool)  # where the commands' derivatives change (a run ends there too)
    if tangents:
        dsteps[1:] = np.any(dcommands[1:] != dcommands[:-1], axis=1)
    d_after = _unit(col, AFTER_PARAM)
    # The approach (or retreat) law's du/dv: −K_pv (physics.md §4), the fit's g its offset.
    # It acts on the velocity the controller saw (`seen_velocity`, the log's, held at
    # each tick: its estimator's lag and noise as flown); none logged, on the model's.
    feedback = gain - vm.velocity_gain if thrust is None else 0.0
    v_exit, dv_exit = 0.0, np.zeros(len(tangents))

    def seen(at: float) -> float:
        assert seen_velocity is not None
        times, values = seen_velocity
        return float(values[max(int(np.searchsorted(times, at, side="right")) - 1, 0)])

    alpha = tick / (vm.velocity_derivative_filter + tick)
    e_f, de_f = 0.0, np.zeros(len(tangents))
    integral = 0.0
    dintegral = np.zeros(len(tangents))
    if gain or d_kp or d_ki:
        traj.tangents_ok = False  # a law's gains (their sensitivities): derivatives not carried
    i, n = 0, points.size - 1
    # Where a run under one command must end: the command or its derivatives change, or
    # the window ends (the laws after it rewrite only the commands they reach, and a run
    # is merged only before them).
    ends = np.flatnonzero((commands[1:n] != commands[: n - 1]) | dsteps[1:n]
                          | ((points[1:n] < exit_) != (points[: n - 1] < exit_))) + 1
    while i < n:  # contact: runs of steps under one command
        j = i + 1
        if points[i] >= exit_ and traj.law is None:
            traj.law = after_law
            if seen_velocity is None:
                v_exit, dv_exit = float(z[V]), dz[V].copy()
            else:
                v_exit = seen(float(points[i]))
        if traj.law == "contact":
            # Each tick's command from the state at its start: I ← I + e·Δt, then
            # u = F_d + K_pf·e + K_if·I with e = F_d − F.
            force = float(model.k_contact * (z[Y] - (model.wall or 0.0)) + model.c_contact * z[V])
            error = theta[AFTER_PARAM] - max(force, 0.0)
            integral += error * float(points[j] - points[i])
            raw = theta[AFTER_PARAM] + k_pf * error + k_if * integral
            z[U] = min(max(raw, -vm.max_force), vm.max_force)
            commands[i] = z[U]
            if tangents:
                dforce = (model.k_contact * dz[Y] + model.c_contact * dz[V]
                          + _force_law_own(moved_by, z, moving, m_cols, len(tangents)))
                derror = d_after - (dforce if force > 0 else 0.0)
                dintegral = dintegral + derror * float(points[j] - points[i])
                dz[U] = d_after + k_pf * derror + k_if * dintegral if abs(raw) < vm.max_force else 0.0
                dcommands[i] = dz[U]
        elif traj.law == "approach" and feedback:
            # Its velocity feedback, each tick, and the derivative of its filtered error
            # (e_f restarts at the error on entering: its change from there, `e_f`).
            err = -(seen(float(points[i])) - v_exit) if seen_velocity is not None else -(float(z[V]) - v_exit)
            previous, e_f = e_f, e_f + alpha * (err - e_f)
            z[U] = commands[i] - feedback * err + vm.velocity_gain_d * (e_f - previous) / tick
            commands[i] = z[U]
            if tangents:
                derr = -(dz[V] - dv_exit) if seen_velocity is None else np.zeros(len(tangents))
                dprevious, de_f = de_f, de_f + alpha * (derr - de_f)
                dz[U] = dcommands[i] - feedback * derr + vm.velocity_gain_d * (de_f - dprevious) / tick
                dcommands[i] = dz[U]
        else:
            if not drifting:
                after = int(np.searchsorted(ends, i, side="right"))
                j = int(ends[after]) if after < ends.size else n
            z[U] = commands[i]
            dz[U] = dcommands[i]
        if drifting:  # held over each command's step at its middle's value (its derivative even at 0)
            z[D] = theta[5] + slope * (0.5 * float(points[i] + points[j]) - t0)
            if BEFORE_PARAM in col:
                dz[D, col[BEFORE_PARAM]] = 0.5 * float(points[i] + points[j]) - t0
            if T0_PARAM in col:
                dz[D, col[T0_PARAM]] = -slope * (0.5 if i == 0 else 1.0)
        if i == 0 and T0_PARAM in col:  # the motion from a later start, under the first step's command
            moved[D] = dz[D, col[T0_PARAM]]
            dz[:, col[T0_PARAM]] = moved - contact.matrix @ z
            if traj.law is not None:
                traj.tangents_ok = False  # a law's feedback from the touch: not carried
        traj.append(float(points[i]), Mode.CONTACT, z, dz)
        length = float(points[j] - points[i])
        if j == i + 1 and (phi := contact.step_without_separation(z, length)) is not None:
            # a logged command's step: most are, and most stay in contact
            z, dz, i = phi @ z, _carried(phi, z, dz, contact, length, m_cols, m_rows), j
            continue
        root = contact.separation(z, points[i : j + 1] - points[i])
        if root is None:
            phi = contact.transition(length)
            z, dz, i = phi @ z, _carried(phi, z, dz, contact, length, m_cols, m_rows), j
            continue
        phi = contact.transition(root)
        if tangents:  # the state at the separation, which moves: K_t·y + c_t·v stays 0 there
            moved_dz = _carried(phi, z, dz, contact, root, m_cols, m_rows)
            z = phi @ z
            rate = contact.matrix @ z
            shift = -(contact.sep_row @ moved_dz + _force_law_own(moved_by, z, moving, m_cols, len(tangents)))
            traj.separation_tangents = moved_dz + np.outer(rate, shift / float(contact.sep_row @ rate))
        else:
            z = phi @ z
        t_sep = float(points[i]) + root
        v_sep = float(z[V])
        traj.append(t_sep, Mode.FREE, z)
        # The free motion from here, stepped exactly (a new touch is found too).
        axis = contact.free_axis(step)
        axis.mode, axis.trajectory = Mode.FREE, traj
        seg = int(np.searchsorted(points, t_sep, side="right")) - 1
        bounds = [t_sep, *points[seg + 1 : n].tolist(), float(points[n])]
        held = commands[seg:n].tolist()
        if traj.law == "contact" or feedback:  # the free flight's commands held at the last the feedback gave
            held = [h if p < exit_ else float(z[U]) for h, p in zip(held, points[seg:n])]
        k = 0
        while k < len(held):  # runs under one command, on a grid no coarser than a quarter step
            m = k + 1
            while m < len(held) and held[m] == held[k]:
                m += 1
            a, b = bounds[k], bounds[m]
            z[U] = held[k]
            if b - a > 1e-15:
                axis.substeps = max(SUBSTEPS, math.ceil(SUBSTEPS * (b - a) / step - 1e-9))
                z, events = axis.advance(a, z, step=b - a)
                if events:
                    traj.tangents_ok = False  # it touched again: that touch's time moves with the parameters
            k = m
        traj.append(float(points[n]), axis.mode, z)
        return traj, t_sep, v_sep
    traj.append(float(points[n]), Mode.CONTACT, z, dz)
    return traj, None, None


def _approach_level(vm: VehicleModel, seen: tuple[np.ndarray, np.ndarray] | None,
                    t_exit: float | None) -> tuple[float, float] | None:
    """The approach or retreat law's first command after the window (mean, sigma), where
    the log says which (`vm.next_state`) and what velocity the controller saw:
    `K_pv·(v_ref − v)` (physics.md §4; its derivative term starts at 0), the slow
    disturbance on it. Free, that level traded with K_t and v⁻ on soft pulses that
    outlast the window (250 Hz foam without a command: 1 N off, the CoR 4σ off)."""
    if seen is None or t_exit is None or vm.next_state not in (ControllerState.APPROACH, ControllerState.RETREAT):
        return None
    v_ref = vm.approach_velocity if vm.next_state == ControllerState.APPROACH else vm.retreat_velocity
    times, values = seen
    v = float(values[max(int(np.searchsorted(times, t_exit, side="right")) - 1, 0)])
    mean = vm.velocity_gain * (v_ref - v)
    sigma = math.sqrt((vm.velocity_gain_sigma * (v_ref - v)) ** 2
                      + (vm.velocity_gain * vm.reference_velocity_sigma * v_ref) ** 2 + DISTURBANCE_PRIOR_N**2)
    return mean, sigma


def _force_law_own(moved_by: dict[int, ModalTangent], z: np.ndarray, moving: list[int], m_cols: list[int],
                   k: int) -> np.ndarray:
    """The contact force's derivatives at a fixed state (k tangents): the J_F row of
    each matrix parameter's derivative (the contact force is J_F's integrand), as
    `Trajectory.force_at` takes it: `K_t·y + c_t·v/2` by ln K_t, `c_t·v` by ln ζ."""
    out = np.zeros(k)
    for q, c_q in zip(moving, m_cols):
        out[c_q] = float(moved_by[q].dmatrix[JF] @ z)
    return out


def _carried(phi: np.ndarray, z: np.ndarray, dz: np.ndarray, contact: _ContactRun, length: float,
             m_cols: list[int], m_rows: list[int]) -> np.ndarray:
    """The state's derivatives `length` on: `Φ·∂z`, and where a parameter moves the
    matrix (`m_cols`, MATRIX_PARAMS' `m_rows`), `∂Φ·z` besides."""
    out = phi @ dz
    if m_cols:
        out[:, m_cols] += (contact.tangent_transitions(length)[m_rows] @ z).T
    return out


def _unit(col: dict[int, int], q: int) -> np.ndarray:
    """The derivatives of parameter q itself, by the tangent parameters `col`."""
    out = np.zeros(len(col))
    if q in col:
        out[col[q]] = 1.0
    return out


_MODELS: dict[tuple, tuple] = {}  # the last few (K_t, ζ)'s model: a Jacobian's steps in v⁻, t0, β reuse it


def deformation_left(k: float, c: float, t0: float, relaxing: tuple[float, float, float]) -> float:
    """The surface's deformation at a touch at t0, left from the separation `relaxing`."""
    t_sep, speed, _ = relaxing
    relax = c / k
    return relax * speed * math.exp(-max(t0 - t_sep, 0.0) / relax)


def _contact_model(vm: VehicleModel, k: float, zeta: float) -> tuple[AxisModel, tuple, _ContactRun]:
    key = (vm.mass, vm.drag, vm.actuator_lag, k, zeta)
    hit = _MODELS.get(key)
    if hit is None:
        if len(_MODELS) >= 16:
            _MODELS.clear()
        model = AxisModel(vm.mass, vm.drag, vm.actuator_lag, k, damping(zeta, k, vm.mass), wall=0.0)
        matrices = (mode_matrix(model, Mode.FREE), mode_matrix(model, Mode.CONTACT))
        hit = _MODELS[key] = (model, matrices, _ContactRun(matrices[Mode.CONTACT], model))
    return hit


class _ContactRun:
    """The contact mode from a state: where it separates within a run of steps (the
    separation function `K_t·y + c_t·v` on each step's quarter grid, then refined), and
    the state after a time."""

    def __init__(self, matrix: np.ndarray, model: AxisModel) -> None:
        self.matrix, self.model = matrix, model
        self.modal = ModalMotion(matrix)
        self._phi: dict[int, np.ndarray] = {}
        self._free: dict[float, ExactAxis] = {}
        self._steps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._tangents: dict[int, ModalTangent] | None = None
        self._dphi: dict[int, np.ndarray] = {}
        m = model
        self.sep_row = np.zeros(N_STATE)  # the separation function as a row on the state
        self.sep_row[Y], self.sep_row[V] = m.k_contact, m.c_contact
        self.sep_row[ONE] = -m.k_contact * (m.wall or 0.0)
        self._sep_weights = np.array([m.k_contact, m.c_contact, 0.0])  # ... on the modal motion's (y, v, a)

    def step_without_separation(self, z: np.ndarray, length: float) -> np.ndarray | None:
        """The transition matrix one step on, where the separation function keeps its
        sign on the step's quarter grid from z (as `separation` searches it); None where
        it may not (then `separation` finds the root). Kept by the step's length, where
        `separation` builds its function afresh."""
        key = picoseconds(length)
        kept = self._steps.get(key)
        if kept is None:
            if len(self._steps) > 256:
                self._steps.clear()
            taus = (key * 1e-12) * np.arange(SUBSTEPS + 1) / SUBSTEPS
            phis = self.modal.transitions(taus)
            if phis is None:
                phis = expm(self.matrix[None] * taus[:, None, None])
            kept = self._steps[key] = (np.einsum("j,qjk->qk", self.sep_row, phis), phis[-1])
        rows, phi = kept
        values = (rows @ z).tolist()  # a handful: Python's comparisons are faster than numpy's here
        if any(a > 0.0 and b <= 0.0 for a, b in zip(values[:-1], values[1:])):
            return None
        return phi

    def _separation_function(self, z: np.ndarray):
        """`τ ↦ K_t·(y − y_w) + c_t·v` from `z`, for arrays of τ."""
        m = self.model
        if self.modal.ok:
            level, w = self.modal.combination(z, self._sep_weights)
            level -= m.k_contact * (m.wall or 0.0)
            lam = self.modal.lam
            return lambda taus: level + (np.exp(np.multiply.outer(taus, lam)) @ w).real

        def by_expm(taus: np.ndarray) -> np.ndarray:
            states = expm(self.matrix[None] * np.atleast_1d(taus)[:, None, None]) @ z
            return m.k_contact * (states[:, Y] - m.wall) + m.c_contact * states[:, V]

        return by_expm

    def separation(self, z: np.ndarray, offsets: np.ndarray) -> float | None:
        """The first separation after the run's start, `offsets` its step boundaries."""
        lengths = np.diff(offsets)
        taus = np.concatenate([[0.0], (offsets[:-1, None] + lengths[:, None] * _SUBSTEP_FRACTIONS[None, :]).ravel()])
        sep = self._separation_function(z)
        values = sep(taus)
        hits = np.nonzero((values[:-1] > 0.0) & (values[1:] <= 0.0))[0]
        if hits.size == 0:
            return None
        j = int(hits[0])
        return float(brentq(lambda tau: float(sep(np.array([tau]))[0]), float(taus[j]), float(taus[j + 1]),
                            xtol=ROOT_TOL_S, rtol=1e-14))

    def tangents(self) -> dict[int, ModalTangent] | None:
        """How the contact's motion moves with ln K_t, ln ζ and ln τ_a (by _fly's
        MATRIX_PARAMS; c_t = 2ζ·sqrt(K_t·m) moves with the first two), where the mode has
        a closed form; None where it has not."""
        if self._tangents is None and self.modal.ok and self.modal.integrable:
            m = self.model
            d_k, d_c, d_lag = mode_matrix_derivatives(m, Mode.CONTACT)
            by = (m.k_contact * d_k + 0.5 * m.c_contact * d_c, m.c_contact * d_c, m.lag * d_lag)
            self._tangents = {q: ModalTangent(self.modal, d) for q, d in zip(MATRIX_PARAMS, by)}
        return self._tangents

    def tangent_transitions(self, tau: float) -> np.ndarray:
        """`∂Φ(τ)` by each of MATRIX_PARAMS (3, 9, 9), kept by the length (`transition`'s key)."""
        key = picoseconds(tau)
        kept = self._dphi.get(key)
        if kept is None:
            if len(self._dphi) > 256:
                self._dphi.clear()
            tangents = self.tangents()
            assert tangents is not None
            kept = self._dphi[key] = moved_transitions([tangents[q] for q in MATRIX_PARAMS], key * 1e-12)
        return kept

    def free_axis(self, step: float) -> ExactAxis:
        """The free motion's stepper (its transition matrices kept for the next flight)."""
        axis = self._free.get(step)
        if axis is None:
            axis = self._free[step] = ExactAxis(self.model, dt=step, substeps=SUBSTEPS, root_tol=ROOT_TOL_S)
        return axis

    def transition(self, tau: float) -> np.ndarray:
        """The transition matrix over `tau` (a separation's root, a run of steps): in
        closed form where the mode allows it, as an exponential otherwise (0.05–1.5 ms
        each, a new one for every root)."""
        key = picoseconds(tau)
        closed = self.modal.transition(key * 1e-12)
        if closed is not None:
            return closed
        phi = self._phi.get(key)
        if phi is None:
            phi = self._phi[key] = expm(self.matrix * (key * 1e-12))
        return phi


def fit_pulse(t: np.ndarray, f: np.ndarray, sigma: float, pulse: Pulse, lo: int, hi: int,
              vm: VehicleModel, thrust: Thrust | None, warm: PulseFit | None = None,
              follows: bool = False, window: float | None = None,
              a0_prior: tuple[float, float] | None = None,
              v_prior: tuple[float, float] | None = None,
              relaxing: tuple[float, float, float] | None = None,
              seen_velocity: Signal | None = None,
              seen_push: tuple[np.ndarray, np.ndarray] | None = None) -> PulseFit | None:
    """Whole-pulse least-squares fit of the contact model (module doc). `warm`: the same
    pulse's fit at another actuator lag, or with fewer thrust levels free, the one start
    (its touch's sample interval kept). `relaxing`: the surface still deformed by the
    touch before (`_fly`). Without a command:

    - `follows`: the thrust before the switch is fitted too (a₀): soon after another
      touch it is the controller's push (that touch's feed-forward, or the approach law
      catching up), not the steady approach's drag·v⁻, and held to drag·v⁻ such a
      pulse's damping came out tens of σ off on our contact-mode flights. `a0_prior`
      (mean, sigma; `thrust_before`) holds it to what the velocity before says.
    - `window`: the controller's impact window T_imp; the thrust after it (a₂, from the
      switch plus T_imp) is fitted too. A pulse that outlasts the window is pushed by
      the contact law from there: held to a₁, soft surfaces' K_t came out 30–50% off.
    - `v_prior` (mean, sigma): v⁻ held to the velocity's level (`_held_to_velocity`).
    - `seen_velocity`: the logged velocity, which the approach law after the window
      feeds back (`_fly`).
    - `seen_push` (times, N): the IMU's push after the separation, inside the impact
      window (`_imu_seen`): rows of the thrust's a₁ reached through τ_a from a₀ (only
      where a₀ is fitted), at `vm.imu_push.sigma` each with the model's miss shared."""
    i0 = pulse.i0
    if i0 < 2:
        return None
    j1 = pulse.i1 + 3 if not pulse.held else int(np.searchsorted(t, pulse.t_onset + HELD_FIT_WINDOW_S))
    sel = slice(max(lo, i0 - 3), min(hi, j1, f.size - 1) + 1)
    tt, ff = t[sel], f[sel]
    if tt.size < 4:
        return None
    before = float(f[sel.start - 1]) if sel.start > 0 else 0.0
    t_before = float(t[sel.start - 1]) if sel.start > 0 else float(2 * tt[0] - tt[1])
    h = float(np.median(np.diff(tt)))  # the filter's constant is fitted in samples
    t_switch = impact_switch(t, f, pulse, vm) if thrust is None else None
    lag_prior = math.log(min(max(vm.actuator_lag, MIN_ACTUATOR_LAG_S), MAX_ACTUATOR_LAG_S))
    lag_sigma = max(vm.actuator_lag_sigma, 1e-3)
    s = max(sigma, 1e-3)

    before_free = follows and thrust is None
    t_exit = t_switch + window if thrust is None and t_switch is not None and window is not None else None
    after_free = t_exit is not None
    n_fit = 6 + before_free + after_free
    # With the thrust known, the disturbance, a slow random process, drifts over a long
    # pulse; fitted as a constant, e_s and K_t came out tight and off: a held contact
    # over its 0.15 s window (our sweep's held pulses with a command held the truth 0.90
    # of the time, 0.98 with the disturbance switched off), and a soft surface's slow
    # bounce (drawn sweep flight 294's foam, 270 ms: K_t 416 in [387, 447] for 530). Its
    # slope is fitted too, held to the prior's change over HELD_FIT_WINDOW_S, which a
    # short stiff pulse hardly sees.
    slope_free = thrust is not None
    # The law after the window, as the controller chose it: `contact` where the measured
    # force (its last sample by then) is still above F_off. Chosen from the model's force
    # instead, the fit's optimum could sit on the choice (a jump in the residuals), and a
    # low-passed sensor's force, which the controller saw, is not the model's.
    # The logged state, where there is one, says it.
    on_at_exit = t_exit is not None and vm.contact_time > 0 and (
        float(f[max(int(np.searchsorted(t, t_exit, side="right")) - 1, 0)]) > vm.force_off)
    if vm.next_state in (ControllerState.CONTACT, ControllerState.APPROACH, ControllerState.RETREAT):
        on_at_exit = vm.next_state == ControllerState.CONTACT
    after_law = "contact" if on_at_exit else "approach"
    seen = None  # the velocity the controller saw, its finite samples
    if seen_velocity is not None and (finite := np.isfinite(seen_velocity.values)).any():
        seen = (seen_velocity.t[finite], seen_velocity.values[finite])
    a2_prior = _approach_level(vm, seen, t_exit) if after_free and not on_at_exit else None
    # a₂'s start: the contact law's F_d, or the approach law's level
    a2_start = vm.desired_force if on_at_exit else a2_prior[0] if a2_prior is not None else 0.0

    def fly(theta_: np.ndarray, to: float, tangents: tuple[int, ...] = (),
            relaxing: tuple[float, float, float] | None = relaxing) -> tuple[Trajectory, float | None, float | None]:
        """_fly to `to`, as this pulse's controller flew (its switch, window and law)."""
        return _fly(theta_, vm, thrust, to, t_switch, t_exit, relaxing, tangents, after_law, seen)

    def theta(x: np.ndarray) -> np.ndarray:
        """_fly's parameters from the fit's x = (ln K, ln ζ, v⁻, t0, τ/h, a₁ or d[, a₀][, a₂][, d's slope], ln τ_a)."""
        if thrust is not None:  # x's slope (before ln τ_a) goes after it, at _fly's BEFORE_PARAM
            return np.concatenate([x[:6], x[7:8], x[6:7]]) if slope_free else x
        a0 = x[6] if before_free else vm.drag * x[2]
        return np.concatenate([x[:6], [x[n_fit], a0], x[n_fit - 1 : n_fit] if after_free else []])

    def resid(x: np.ndarray, tangents: bool = True) -> np.ndarray:
        """Residuals of x (theta's), then the priors' (`priors`). With `tangents`, the
        samples' derivatives by x's linear parameters are kept for `jacobian`."""
        linear = theta_map(x.size)[1] if tangents else ()
        traj, _, _ = fly(theta(x), t_end, linear)
        sensed, refilter = _sensed_tangents(traj, tt, x[3], x[4] * h, before, t_before, substeps)
        out = np.concatenate([(sensed[:, 0] - ff) / s, priors(x, traj.law), push_rows(x)])
        flown.update(x=x.copy(), traj=traj, r=out, linear=linear, refilter=refilter,
                     dsensed=sensed[:, 1:] / s if linear and traj.tangents_ok else None)
        return out

    def priors(x: np.ndarray, law: str | None) -> np.ndarray:
        """The priors' rows: the disturbance's or a₀'s, and τ_a's. τ_a is fitted, held to
        the vehicle's: a pulse tells it a little (the thrust's rise against the
        contact's), and held fixed at a wrong value it biased K_t and ζ by more than
        their intervals on our flights with the defaults' 10 ms."""
        priors = [(x[-1] - lag_prior) / lag_sigma]  # ln τ_a, x's last
        if thrust is not None and not pulse.held:
            priors.append(x[5] / DISTURBANCE_PRIOR_N)
        if slope_free:  # ... and held to a change of the disturbance prior's size over the window
            priors.append(x[6] * HELD_FIT_WINDOW_S / DISTURBANCE_PRIOR_N)
        if before_free and a0_prior is not None:
            priors.append((x[6] - a0_prior[0]) / max(a0_prior[1], 1e-3))
        if v_prior is not None:
            priors.append((x[2] - v_prior[0]) / max(v_prior[1], 1e-6))
        if after_free:  # the contact law's F_d held to the vehicle's, or the approach law's level (else a row of 0)
            if law == "contact":
                priors.append((x[n_fit - 1] - vm.desired_force) / max(vm.desired_force_sigma, 1e-3))
            else:
                priors.append((x[n_fit - 1] - a2_prior[0]) / a2_prior[1] if a2_prior is not None else 0.0)
        return np.array(priors)

    if thrust is not None or not before_free or seen_push is None or seen_push[0].size == 0:
        # (only with a₀ fitted: the rows see the push's way from it, which drag·v⁻ may miss)
        seen_push = None
    # each row's noise, and the model's miss (the disturbance's drift) common to them all:
    # a variance n·σ_m² each gives their mean σ_m² (drawn sweep flight 198: 14 rows over
    # 115 ms held a₁ to 0.04 N, and a CoR 2σ off at a third of its interval)
    push_sigma = (math.sqrt(vm.imu_push.sigma**2 + seen_push[0].size * PUSH_MODEL_N**2)
                  if seen_push is not None and vm.imu_push is not None else 1.0)

    def push_rows(x: np.ndarray) -> np.ndarray:
        """The IMU's push after the separation against the model's thrust: a₀ (drag·v⁻
        unless fitted) until the switch, then a₁ reached through τ_a."""
        if seen_push is None:
            return np.empty(0)
        a0 = x[6] if before_free else vm.drag * x[2]
        switch = x[3] if t_switch is None else max(t_switch, x[3])
        gone = np.exp(-np.maximum(seen_push[0] - switch, 0.0) / math.exp(x[-1]))
        return (seen_push[1] - (x[5] + (a0 - x[5]) * gone)) / push_sigma

    flown: dict[str, Any] = {}  # resid's last x, its flight and residuals

    def weighted_residuals(x: np.ndarray, scale: float) -> np.ndarray:
        """The covariance's residuals at x: the samples' over their Birge scale, the priors' but τ_a's."""
        r = resid(x, tangents=False)
        return np.concatenate([r[: tt.size] / math.sqrt(scale), r[tt.size + 1 :]])

    def jacobian(x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        """resid's Jacobian. The tangent parameters' columns (ln K_t, ln ζ, v⁻, t0, the
        thrust's or the disturbance's levels, ln τ_a) from the derivatives the flight at
        x carried; the filter's from that flight too (the filter acts on its force alone,
        and a flight is most of an evaluation's cost), and so is the part of t0's that
        moves the touch's force step through the filter; the others (the laws' gains,
        and all where the flight's tangents do not hold) by forward differences with
        scipy's steps ('2-point'). The matrix's three were once differenced too: three
        more flights an evaluation."""
        if "x" not in flown or not np.array_equal(flown["x"], x) or not flown["linear"]:
            resid(x)
        r0, traj, dsensed, linear, refilter = (flown[k] for k in ("r", "traj", "dsensed", "linear", "refilter"))
        jac = np.empty((r0.size, x.size))
        dtheta, _, analytic = theta_map(x.size)
        for i in range(x.size):
            if dsensed is not None and i in analytic:
                unit = np.zeros(x.size)
                unit[i] = 1.0
                jac[: tt.size, i] = dsensed @ dtheta[i, list(linear)]
                here = priors(x, traj.law)
                jac[tt.size : tt.size + here.size, i] = priors(x + unit, traj.law) - here  # linear: exact
                if seen_push is not None:  # (not linear in ln τ_a)
                    d = 1e-6 * max(abs(float(x[i])), 1.0)
                    jac[tt.size + here.size :, i] = (push_rows(x + d * unit) - push_rows(x)) / d
                if i == T0_PARAM:  # the force's step at the touch, moved on the same flight
                    step = _forward_step(float(x[i]), float(lb[i]), float(ub[i]), TOUCH_STEP_SHARE * x[FILTER_X] * h)
                    sensed = _sensed(traj, tt, x[i] + step, x[FILTER_X] * h, before, t_before, substeps)
                    jac[: tt.size, i] += ((sensed - ff) / s - r0[: tt.size]) / step
                continue
            step = _forward_step(float(x[i]), float(lb[i]), float(ub[i]))
            if i == FILTER_X:
                jac[:, i] = 0.0  # no prior holds the filter's constant
                tau = (x[FILTER_X] + step) * h
                sensed = (refilter(tau) if refilter is not None and tau > 0.0
                          else _sensed(traj, tt, x[3], tau, before, t_before, substeps))
                jac[: tt.size, i] = ((sensed - ff) / s - r0[: tt.size]) / step
                continue
            xp = x.copy()
            xp[i] += step
            jac[:, i] = (resid(xp, tangents=False) - r0) / step
        flown.update(x=x.copy(), traj=traj, r=r0, linear=linear, dsensed=dsensed, refilter=refilter)
        return jac

    def theta_map(size: int) -> tuple[np.ndarray, tuple[int, ...], frozenset[int]]:
        """d theta / d x (theta(x) is linear in x: a reordering, and a₀ = drag·v⁻ held),
        theta's tangent parameters (TANGENT_PARAMS it has), and the x whose columns they
        give (those that move only them), once a fit."""
        if "dtheta" not in flown:
            dtheta = np.array([theta(np.eye(size)[i]) for i in range(size)])
            linear = tuple(q for q in TANGENT_PARAMS if q < dtheta.shape[1])
            analytic = frozenset(i for i in range(size) if set(np.flatnonzero(dtheta[i])) <= set(linear))
            flown["dtheta"] = (dtheta, linear, analytic)
        return flown["dtheta"]

    t_end = float(tt[-1]) + 1e-6
    # Initial guesses from the pulse's duration and peak.
    peak_i = int(np.argmax(ff))
    if pulse.held:
        period = 2.0 * max(float(tt[peak_i]) - pulse.t_onset, 2e-3)
    else:
        period = max(pulse.duration_s, 2e-3)
    k0 = vm.mass * (math.pi / period) ** 2
    substeps = lowpass_substeps(int(round(period / h)), float(ff[peak_i]), s)

    def peak_speed(k: float) -> float:
        """The v⁻ a collision at stiffness k needs for the pulse's peak (F_pk ≈ v⁻·√(K·m))."""
        return max(float(ff[peak_i]) / math.sqrt(k * vm.mass), 0.02)

    v0 = peak_speed(k0)
    if v_prior is not None:  # the peak of a collision at v⁻ is about v⁻·√(K·m): K from the velocity's v⁻
        v0 = max(v_prior[0], 1e-3)
        k0 = min(max(float(ff[peak_i]) ** 2 / (vm.mass * v0**2), 10.0), 1e8)
    # The touch lies in one of the sample intervals before the first sample clearly
    # above the noise (the baseline-crossing boundary may hold noise samples): each
    # start holds it to one of the last two, and `earlier` goes on back from a fit
    # stopped on its interval's earlier end.
    clear = np.nonzero(f[i0 : pulse.i1 + 1] > max(4.0 * sigma, 0.1))[0]
    j = i0 + (int(clear[0]) if clear.size else 0)
    best: tuple[float, np.ndarray, LeastSquaresResult] | None = None
    starts = [(k_back, zeta0, 0.0, k0, v0) for k_back in (1, 2) for zeta0 in (0.25, 0.6)]
    best_start: tuple[int, float, float, float] | None = None

    def softer() -> Iterator[tuple[int, float, float, float, float]]:
        """A held contact whose force peaks at the touch (a damped surface: foam) tells
        no period by its peak, and from that 2 ms stiffness the fit stopped at a stiff
        damper (ζ ≈ 5, K_t 20–145 times the truth's on our sweeps' held foam contacts,
        at intervals under 1%). Where the best start went there: a contact whose
        half-period is the fitted window, the softest the window can tell."""
        if pulse.held and warm is None and best is not None and math.exp(best[1][1]) > OVERDAMPED_ZETA:
            k_soft = vm.mass * (math.pi / max(float(tt[-1]) - pulse.t_onset, 2e-3)) ** 2
            v_soft = v0 if v_prior is not None else peak_speed(k_soft)
            yield from ((1, zeta0, 0.0, k_soft, v_soft) for zeta0 in (0.25, 0.6))

    def pushed() -> Iterator[tuple[int, float, float, float, float]]:
        """Without a command, where the starts from no push fit poorly: a push near u_max
        from the best of them. A contact-mode feed-forward (k_vf ≈ 1) saturates, and from
        no push the fit stopped at a slack, damped contact (K_t a sixth of the truth's)."""
        if thrust is None and warm is None and best_start is not None:
            k_back, zeta0, k_start, v_start = best_start
            yield (k_back, zeta0, PUSH_START * vm.max_force, k_start, v_start)

    k_warm = j - max(int(np.searchsorted(t, warm.t0, side="right")) - 1, 0) if warm is not None else 0
    if warm is not None and 1 <= k_warm <= j and (warm.before_free <= before_free) and (
            (warm.t_exit is not None) <= after_free):
        starts = [(k_warm, warm.zeta, 0.0, k0, v0)]
        start = list(warm.params[:6])  # the levels it did not fit start where it held them
        if before_free:
            start.append(float(warm.params[6]) if warm.before_free else vm.drag * warm.v_in)
        if after_free:
            start.append(float(warm.params[-2]) if warm.t_exit is not None else a2_start)
        if slope_free:
            start.append(warm.disturbance_slope or 0.0)
        start.append(float(warm.params[-1]))
    else:
        warm = None
    skip_to: int | None = None  # a good fit's touch on its interval's earlier end: the interval it came from

    def earlier() -> Iterator[tuple[int, float, float, float, float]]:
        """A fit at the noise whose touch sits on the earlier end of its sample interval:
        the touch lies before it (the starts' intervals end a sample or two before the
        first sample clearly above the noise, which a low-passed sensor's small pulse
        reaches later). The interval before, from that fit, while each is better and
        pinned again. Stopped at the bound, the fit made up for the late touch with a
        faster v⁻ and more damping (drawn sweep flight 215's concrete chatter, 365 Hz
        filter: the touch 0.1–0.8 ms late on all 28 bounces, `e_s` 0.02 low)."""
        tried = 0
        while skip_to is not None and skip_to > tried and j - skip_to - 1 >= sel.start and best is not None:
            tried = skip_to
            xb = best[1]
            yield (skip_to + 1, math.exp(xb[1]), float(xb[5]) if thrust is None else 0.0, math.exp(xb[0]),
                   float(xb[2]))

    for k_back, zeta0, push, k_start, v_start in itertools.chain(starts, pushed(), softer(), earlier()):
        if j - k_back < 0 or j - k_back + 1 >= t.size:
            continue
        if skip_to is not None and k_back <= skip_to:
            continue  # (the same interval or a later one: the touch would sit on its bound again)
        t_lo, t_hi = float(t[j - k_back]), float(t[j - k_back + 1])
        # x = (ln K, ln ζ, v⁻, t0, τ/h of the sensor's low-pass [, thrust or disturbance]);
        # τ/h rather than a per-sample factor: the model tends smoothly to no filter at 0
        x0 = [math.log(k_start), math.log(zeta0), v_start, 0.5 * (t_lo + t_hi), 0.1]
        # v⁻ below zero only where the surface is still coming back: it may catch a tool
        # that is already leaving (the touch closes the gap, v⁻ − ṡ > 0, not v⁻ > 0)
        lb = [math.log(1.0), math.log(ZETA_BOUNDS[0]), -relaxing[1] if relaxing is not None else 1e-3, t_lo, 0.0]
        ub = [math.log(1e9), math.log(ZETA_BOUNDS[1]), 10.0, t_hi, MAX_LOWPASS_TAU_SAMPLES]
        if thrust is None:  # the thrust the step tends to, without a command
            lb.append(-vm.max_force)
            ub.append(vm.max_force)
        else:  # the slow disturbance: a few percent of v⁻ over a slow hit, and it shifts a held force
            lb.append(-5.0)
            ub.append(5.0)
        x0.append(push)
        for level in ([vm.drag * v_start if a0_prior is None else a0_prior[0]] if before_free else []) + (
                [a2_start] if after_free else []):  # a₀, a₂ (or F_d)
            lb.append(-vm.max_force)
            ub.append(vm.max_force)
            x0.append(level)
        if slope_free:
            lb.append(-MAX_DISTURBANCE_SLOPE)
            ub.append(MAX_DISTURBANCE_SLOPE)
            x0.append(0.0)
        lb.append(math.log(MIN_ACTUATOR_LAG_S))
        ub.append(math.log(MAX_ACTUATOR_LAG_S))
        x0.append(lag_prior)
        if warm is not None:
            x0 = start
        x0 = list(np.clip(x0, lb, ub))

        try:
            res = least_squares(resid, x0, partial(jacobian, lb=np.array(lb), ub=np.array(ub)), (lb, ub),
                                max_nfev=150, xtol=1e-10, ftol=1e-6)
        except (ValueError, np.linalg.LinAlgError):
            continue
        if skip_to is not None and _touch_on(float(res.x[T0_PARAM]), t_hi, t_lo):
            # (`earlier`'s fit back at the same sample time: the touch is there, and its
            # pinned fit stands; the other side's one-sided derivatives give the same fit
            # another covariance: sweep flight 53's `e_s` interval eight times narrower)
            continue
        if best is None or res.cost < best[0]:
            best, best_start = (res.cost, res.x, res), (k_back, zeta0, k_start, v_start)
            bounds = (np.array(lb), np.array(ub))
        # A fit at the noise needs no other starting point; but a held contact's that ran
        # to a damper still tries the softer ones (`softer`): a damper fits a held push
        # within the noise too (drawn-window sweep flight 269, foam: ζ at its bound of 8,
        # rejected, where the softer start's spring fits better).
        damper = pulse.held and math.exp(best[1][1]) > OVERDAMPED_ZETA
        if 2 * best[0] / max(tt.size - len(x0), 1) < 2.0 and not damper:
            if best_start is None or not _touch_on(float(best[1][T0_PARAM]), float(bounds[0][T0_PARAM]),
                                                   float(bounds[1][T0_PARAM])):
                break
            skip_to = best_start[0]
    if best is None:
        return None
    _, xc, res = best
    n = tt.size
    p = xc.size
    jac = res.jac
    try:
        # The samples' rows scaled by their reduced χ² where the fit is worse than the
        # noise (Birge); the other priors' rows as they are. The covariance at τ_a held,
        # and τ_a's uncertainty carried in (linearised, x̂ moving by sens = dx̂/d ln τ_a).
        # Under a logged command on the force's clock the thrust's steps are known, and
        # the force's answer to them tells τ_a: its uncertainty is the fit's own
        # posterior. Otherwise what a pulse tells of τ_a is mostly misfit, and it is its
        # prior: without a command the thrust's levels are free (with the posterior our
        # sweep's foam held `K_t` 0.85 of the time); a replayed controller has its own
        # misfit; a command on a clock of its own is moved by a measured offset, whose
        # error τ_a then takes up (the drawn sweep's `Float64` force: `e_s` 0.885 →
        # 0.865). With the prior under a logged command the intervals were
        # wide: validation `e_s` RMS z 0.93, the sweep's 0.65–0.79 in the bulk.
        n_prior = jac.shape[0] - n
        scale = max(float(res.fun[:n] @ res.fun[:n]) / max(n - p + n_prior, 1), 1.0)
        rows = np.ones(jac.shape[0], dtype=bool)
        rows[n] = False  # τ_a's prior (resid's first prior row)
        weighted = jac[rows] / np.where(np.arange(rows.sum()) < n, math.sqrt(scale), 1.0)[:, None]
        bread = normal_inverse(weighted[:, :-1].T @ weighted[:, :-1])
        # the filter's line as far as the samples allow it (`filter_reach`), in the
        # sandwich's inverse too (cut in one and not the other, it widened by their ratio)
        others = [i for i in range(p - 1) if i != FILTER_X]
        kept = filter_reach(bread, xc, *bounds, lambda x: weighted_residuals(x, scale), weighted[:, others])
        bread = cut_filter_line(bread, kept)
        cov_fit = _widened_for_correlation(bread, jac[rows][:, :-1], res.fun[rows], n, kept)
        sens = -bread @ (weighted[:, :-1].T @ weighted[:, -1])
        var_lag = lag_sigma**2
        if thrust is not None and thrust.logged:
            told = jac / np.where(np.arange(jac.shape[0]) < n, math.sqrt(scale), 1.0)[:, None]
            var_lag = min(float(normal_inverse(told.T @ told)[-1, -1]), var_lag)
        lag_bounded = vm.actuator_lag_sigma == ACTUATOR_LAG_SIGMA_LN and var_lag == lag_sigma**2
        cov = np.zeros((p, p))
        cov[:-1, :-1] = cov_fit + np.outer(sens, sens) * var_lag
        cov[:-1, -1] = cov[-1, :-1] = sens * var_lag
        cov[-1, -1] = var_lag
        # A pulse that asks for an actuator lag its prior excludes (beyond 3σ) is one the
        # model misfits: the lag's freedom took up what the thrust model cannot say, so the
        # samples' χ² does not show it. The parameters' covariance is scaled by that
        # row's own χ² (Birge's factor, on the prior against the samples). On our sweep 2%
        # of pulses; most are held contacts after bounces (e_s 10σ off at 1.2 ms for 5.5).
        strain = (float(xc[-1]) - lag_prior) / lag_sigma
        strain_scale = strain**2 if abs(strain) > STRAINED_LAG_SIGMAS else 1.0
        cov[:-1, :-1] *= strain_scale
    except np.linalg.LinAlgError:
        return None
    x = theta(xc)  # _fly's order: ln τ_a at LAG_PARAM, a₀ and a₂ after it
    traj, t_sep, v_sep = fly(x, max(t_end, float(t[min(pulse.i1 + 20, t.size - 1)])))
    impulse = _impulse(traj, x[3], t_sep if t_sep is not None else t_end)
    # Uncertainties of the impulse and of (v_in, Δv) through the fit's covariance: their
    # derivatives by xc from the state's at the separation (or at t_end) that one flight
    # carries, where its tangents hold (J_F's, and v's as the separation moves); else by
    # forward differences, a flight a parameter.
    grads = np.zeros((3, p))  # rows: J, v_in, Δv; columns: xc's
    grads[1, 2] = 1.0
    far = t_end if t_sep is None else max(t_end, t_sep + 1e-3)
    dtheta, linear, _ = theta_map(p)
    trt, tst, _ = fly(x, far, linear)
    carried = trt.separation_tangents if tst is not None else trt.end_tangents()
    if trt.tangents_ok and (tst is None) == (t_sep is None) and carried is not None:
        by_x = carried @ dtheta[:, list(linear)].T  # the state's derivatives by xc
        grads[0] = by_x[JF]  # J_F is 0 at the touch, wherever it is
        if v_sep is not None:
            grads[2] = grads[1] - by_x[V]
    else:  # from flights to the same end as the one at xc (the separation's root is found on its steps' grid)
        tr0, ts0, vs0 = fly(x, far)
        j0 = _impulse(tr0, x[3], ts0 if ts0 is not None else t_end)
        for i in range(p):  # steps floored at 1e-6: a push near 0 N stepped by 1e-9 N read Δv's rounding
            step = 1e-6 * max(abs(xc[i]), 1.0) if i != 3 else 1e-7
            xp = xc.copy()
            xp[i] += step
            trp, tsp, vsp = fly(theta(xp), far)
            grads[0, i] = (_impulse(trp, xp[3], tsp if tsp is not None else t_end) - j0) / step
            if vs0 is not None and vsp is not None:
                grads[2, i] = ((xp[2] - vsp) - (xc[2] - vs0)) / step
    full = grads @ cov @ grads.T
    # After the window the controller runs its next law with gains the pulse cannot tell
    # (a soft pulse at the noise either way; K_t off by half on our 250 Hz foam with the
    # approach law's held at 0): the contact law's (K_pf, K_if) about the vehicle's, or
    # the approach law's velocity gain about its K_pv (the fit's flight is that law at
    # g = 0). Each is carried in, g ~ N(0, σ²), linearised like τ_a's (x̂ moving by
    # dx̂/dg), by secants to ±1σ, each weighing half (a soft pulse's answer to the gain is
    # not linear: one side's secant can say half what the other does). So is the speed
    # the surface relaxes from (`relaxing`), the touch before's as its fit told it.
    nuisances: list[tuple[float, tuple[Trajectory, float | None, float | None]]] = []  # (step, flown there)
    gains: list[tuple[int, float]] = []
    if traj.law == "contact":
        gains = [(q, sd_q) for q, sd_q in zip(FORCE_GAIN_PARAMS, vm.force_gains_sigma) if sd_q > 0]
    elif traj.law == "approach" and vm.velocity_gain_sigma > 0:
        gains = [(GAIN_PARAM, vm.velocity_gain_sigma)]
    for q, g in gains:
        for side in (g, -g):
            extra = np.zeros(len(FORCE_GAIN_PARAMS) + 1)
            extra[q - GAIN_PARAM] = side
            nuisances.append((side, fly(np.append(x, extra), far)))
    if relaxing is not None and relaxing[2] > 0:
        for side in (relaxing[2], -min(relaxing[2], relaxing[1])):  # a speed, not under 0
            if side == 0.0:
                continue
            moved = (relaxing[0], relaxing[1] + side, relaxing[2])
            nuisances.append((side, fly(x, far, relaxing=moved)))
    gain_shifts = []  # (J, v_in, Δv) moved by each nuisance's secant, at 1σ over √2
    for g, (trg, tsg, vsg) in nuisances:
        dr = np.zeros(int(rows.sum()))
        dr[:n] = (_sensed(trg, tt, xc[3], xc[4] * h, before, t_before, substeps) - ff) / s / math.sqrt(scale)
        dr[:n] -= res.fun[:n] / math.sqrt(scale)
        sens_g = -bread @ (weighted[:, :-1].T @ (dr / g))
        direct = np.array([(_impulse(trg, xc[3], tsg if tsg is not None else t_end) - impulse) / g, 0.0,
                           (v_sep - vsg) / g if v_sep is not None and vsg is not None else 0.0])
        gain_shifts.append((grads[:, :-1] @ sens_g + direct) * abs(g) / math.sqrt(2.0))
        cov[:-1, :-1] += np.outer(sens_g, sens_g) * g**2 / 2.0
    # Split into the actuator lag's part (shared by the flight's pulses: one τ_a) and the
    # rest (each pulse's own): the regression of (J, v_in, Δv) on ln τ_a.
    var_lag = max(float(cov[-1, -1]), 1e-300)
    along = grads @ cov[:, -1]
    noise = full - np.outer(along, along) / var_lag
    dv_lag = along[1:] / var_lag
    for shift in gain_shifts:  # apart from the samples' noise: the velocity does not tell them
        full += np.outer(shift, shift)
    preload = None
    if thrust is None:
        a1 = float(x[5])
        a2 = float(x[AFTER_PARAM]) if after_free else a1
        if traj.law == "contact" and t_exit is not None:  # the contact law's first command (x holds its F_d)
            a2 = float(traj.state_at(t_exit + 1e-9)[0][0, U])
        preload = (float(x[BEFORE_PARAM]), a1, a2)
    return PulseFit(k_contact=math.exp(x[0]), zeta=math.exp(x[1]), v_in=float(x[2]), t0=float(x[3]),
                    lowpass_tau_s=float(x[4] * h), lowpass_substeps=substeps, preload=preload,
                    t_switch=t_switch, t_exit=t_exit, before_free=before_free, a0_prior=a0_prior, v_prior=v_prior,
                    actuator_lag_s=math.exp(float(x[LAG_PARAM])),
                    disturbance_slope=float(xc[6]) if slope_free else None, cov=cov,
                    t_separation=t_sep, v_out=v_sep, impulse=impulse,
                    impulse_sigma=float(math.sqrt(max(full[0, 0], 0.0))), dv_cov=full[1:, 1:],
                    dv_noise_cov=noise[1:, 1:], dv_lag=dv_lag, lag_sigma=math.sqrt(var_lag), lag_bounded=lag_bounded,
                    dv_gain=np.array([shift[1:] for shift in gain_shifts]).reshape(-1, 2),
                    rms_n=float(s * math.sqrt(float(res.fun[:n] @ res.fun[:n]) / n)), n=n, trajectory=traj,
                    params=xc.copy(), strain_scale=strain_scale)


def _touch_on(t0: float, end: float, other: float) -> bool:
    """A fitted touch on `end` of its sample interval (`other` its other end): the fit
    ran to its bound there (TOUCH_PINNED), and the touch may lie beyond it."""
    return abs(t0 - end) <= TOUCH_PINNED * abs(other - end)


def _forward_step(x: float, lb: float, ub: float, largest: float = 0.0) -> float:
    """scipy's '2-point' step for x: √ε·max(1, |x|) with x's sign, turned back where it
    would leave the bounds, and made exactly representable. `largest` (> 0): no longer
    than that (but not under STEP_FLOOR of rounding's size)."""
    size = _SQRT_EPS * max(1.0, abs(x))
    if largest > 0.0:
        size = max(min(size, largest), STEP_FLOOR * _EPS * max(1.0, abs(x)))
    step = (1.0 if x >= 0 else -1.0) * size
    if not lb <= x + step <= ub and lb <= x - step <= ub:
        step = -step
    return (x + step) - x


_EPS = float(np.finfo(float).eps)
_SQRT_EPS = math.sqrt(_EPS)
STEP_FLOOR = 1e3  # a difference's step no shorter than this many roundings of x (its own error then 1e-3)


def normal_inverse(normal: np.ndarray) -> np.ndarray:
    """(JᵀJ)⁺ with each parameter's scale taken out first. The fits' parameters span
    twenty decades (the touch time in s against K_t's pull in N/m): on the raw matrix
    the pseudo-inverse cut directions that were only small, not lost, as if they were,
    and gave them no variance (one concrete pulse: `e_s` ± 4e-5 for an error of 0.02).
    A parameter with no effect at all keeps none."""
    scale = np.sqrt(np.clip(np.diag(normal), 0.0, None))
    scale = np.where(scale > 0, scale, 1.0)
    outer = np.outer(scale, scale)
    return np.linalg.pinv(normal / outer, hermitian=True) / outer


def filter_reach(bread: np.ndarray, xc: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                 residuals: Callable[[np.ndarray], np.ndarray], others: np.ndarray) -> float:
    """The share of the sensor filter's linearised σ the samples allow (1: all of it).

    At a small constant the filter's first-order effect is a delay, the touch's own: the
    two trade along a line on which the linearised χ² is nearly flat, and its inverse
    let the filter (and K_t, ζ and the touch with it) reach hundreds of samples (sweep
    flight 12's drywall at 267 Hz with no filter: σ 745 samples, `K_t` [1e-17, 3e26]
    N/m; a validation foam at 250 Hz: 57 samples, `K_t`'s variance 12 times its variance
    at the filter held). The filter and a delay differ at second order (τ²·f″/2), and
    the touch's force step crosses sample times, which the samples do see. Along the line
    (the others moved with the filter as `bread` moves them) the χ² is evaluated as
    flown, each way the bound τ ≥ 0 allows, less what the other parameters take up to
    first order (`others`: their weighted Jacobian columns; a profile to Gauss–Newton
    order); where it rises by 1 before the linearised 1σ, the reach is where it does.
    `residuals`: the weighted residuals at x (`bread`'s rows)."""
    var = float(bread[FILTER_X, FILTER_X])
    if not var > 0 or not math.isfinite(var):
        return 1.0
    sd = math.sqrt(var)
    if 1.96 * sd <= xc[FILTER_X]:  # the interval stays off the bound: the linear picture holds
        return 1.0
    line = np.append(bread[:, FILTER_X] / var, 0.0)  # per unit of the filter's constant; τ_a held
    basis, _ = np.linalg.qr(others)
    # The touch is not held to its sample interval here: that bound is the fit's start
    # (one interval a start), not the model's, and the line moves the touch with the filter.
    lb, ub = lb.copy(), ub.copy()
    lb[T0_PARAM], ub[T0_PARAM] = -np.inf, np.inf

    def left(x: np.ndarray) -> float:
        """The χ² at x less what the others take up; a flight that fails there is excluded."""
        try:
            with np.errstate(all="ignore"):
                r = residuals(x)
                out = float(r @ r - (basis.T @ r) @ (basis.T @ r))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return math.inf
        return out if math.isfinite(out) else math.inf

    c0 = left(xc)

    def rise(step: float) -> float:
        return left(np.clip(xc + step * line, lb, ub)) - c0

    def reach(sign: float, most: float) -> float:
        """How far the line goes (up to `most`) before the χ² rises by 1."""
        if most <= 0.0 or rise(sign * most) <= 1.0:
            return most
        hi, lo = most, most / 4.0
        while lo > 1e-4 * most and rise(sign * lo) > 1.0:
            hi, lo = lo, lo / 4.0
        for _ in range(4):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if rise(sign * mid) <= 1.0 else (lo, mid)
        return lo

    return min(max(reach(1.0, sd), reach(-1.0, min(sd, float(xc[FILTER_X])))) / sd, 1.0)


def cut_filter_line(inverse: np.ndarray, kept: float) -> np.ndarray:
    """`inverse` with the variance along the filter's line scaled by kept² (`filter_reach`)."""
    var = float(inverse[FILTER_X, FILTER_X])
    if kept >= 1.0 or not var > 0:
        return inverse
    col = inverse[:, FILTER_X]
    return inverse - np.outer(col, col) / var * (1.0 - kept**2)


def _widened_for_correlation(cov: np.ndarray, jac: np.ndarray, resid: np.ndarray, n: int,
                             kept: float = 1.0) -> np.ndarray:
    """The fit's covariance, widened where its residuals are correlated in time.

    `(JᵀJ)⁻¹·χ²_ν` assumes independent residuals. A sensor's low-pass makes its noise
    correlated, and a model that misses part of the pulse leaves a residual with
    structure; both make that covariance too narrow. The heteroscedasticity- and
    autocorrelation-consistent (Newey–West) sandwich `A·S·A`, A = (JᵀJ)⁻¹ and S the
    Bartlett-weighted sum of the residual-weighted Jacobian rows' products up to lag L,
    estimates it without that assumption. Each parameter's variance is the larger of
    the two (the correlations between parameters kept). `kept`: the filter line's share
    (`filter_reach`), cut in the sandwich's inverse as in `cov`."""
    rows = jac[:n] * resid[:n, None]
    lags = max(1, int(round(1.5 * n ** (1 / 3))))
    meat = rows.T @ rows
    for k in range(1, min(lags, n - 1) + 1):
        cross = rows[:-k].T @ rows[k:]
        meat += (1.0 - k / (lags + 1.0)) * (cross + cross.T)
    if jac.shape[0] > n:  # the priors' rows: independent
        prior = jac[n:] * resid[n:, None]
        meat += prior.T @ prior
    bread = cut_filter_line(normal_inverse(jac.T @ jac), kept)
    hac = bread @ meat @ bread
    naive = np.diag(cov)
    ratio = np.where(naive > 0, np.diag(hac) / np.where(naive > 0, naive, 1.0), 1.0)
    widen = np.sqrt(np.clip(ratio, 1.0, None))
    return cov * np.outer(widen, widen)


def fitted_step(fit: PulseFit, t: np.ndarray) -> np.ndarray:
    """The no-command thrust the pulse fit found: a₀, then toward a₁ from `t_switch`,
    each through the actuator lag, and from `t_exit` the law after the window as the fit
    flew it (its last command held after the flight's end)."""
    if fit.preload is None:
        return np.zeros(t.size)
    a0, a1, a2 = fit.preload
    out = np.full(t.size, a0, dtype=float)
    steps = ((fit.t_switch if fit.t_switch is not None else fit.t0, a1 - a0), (fit.t_exit, a2 - a1))
    for at, change in steps:  # the lag is linear: its step responses add
        if at is not None:
            out += change * -np.expm1(-np.maximum(t - at, 0.0) / fit.actuator_lag_s)
    traj = fit.trajectory
    if traj.law is not None and fit.t_exit is not None:  # the law after the window: its thrust as flown ...
        flown = (t >= fit.t_exit) & (t <= traj.t_end)
        if flown.any():
            out[flown] = traj.state_at(t[flown])[0][:, A]
        later = t > max(traj.t_end, fit.t_exit)  # ... then toward the last command it gave
        if later.any():
            end = traj.state_at(traj.t_end)[0][0]
            out[later] = end[U] + (end[A] - end[U]) * np.exp(-(t[later] - traj.t_end) / fit.actuator_lag_s)
    return out


STATE_ENTRY_S = (-0.02, 0.05)  # the logged `impact` entry that belongs to a pulse: this near its onset


def impact_window(state: Signal | None, t_onset: float, default: float) -> float:
    """How long the controller held `impact` for the pulse at `t_onset`: from the logged
    state (its exit less its entry, so the topic's own delay cancels), else `default`
    (the vehicle's T_imp)."""
    logged = impact_exit(state, t_onset)
    return logged[0] if logged is not None and 0.0 < logged[0] < 1.0 else default


def impact_exit(state: Signal | None, t_onset: float, tick: float = 0.0
                 ) -> tuple[float, ControllerState | None] | None:
    """The logged `impact` that belongs to the pulse at `t_onset`: how long it lasted,
    and the state the controller ran after it, `tick` (its period) and a half later: a
    `contact` without a task time gives way to `retreat` at the next tick (None where
    the log ends first)."""
    if state is None or len(state) < 2:
        return None
    t, codes = state.t, state.values.astype(int)
    impact = codes == int(ControllerState.IMPACT)
    entries = np.nonzero(impact[1:] & ~impact[:-1])[0] + 1
    near = entries[(t[entries] >= t_onset + STATE_ENTRY_S[0]) & (t[entries] <= t_onset + STATE_ENTRY_S[1])]
    if near.size == 0:
        return None
    after = np.nonzero(~impact[near[0]:])[0]
    if after.size == 0:
        return None
    k = near[0] + after[0]
    if t[-1] < t[k] + 1.5 * tick:  # the log ends before it says which state held
        return float(t[k] - t[near[0]]), None
    code = int(codes[max(int(np.searchsorted(t, t[k] + 1.5 * tick, side="right")) - 1, k)])
    return float(t[k] - t[near[0]]), ControllerState(code) if code in {int(c) for c in ControllerState} else None


def impact_switch(t: np.ndarray, f: np.ndarray, pulse: Pulse, vm: VehicleModel) -> float | None:
    """When the controller (physics.md §4) most likely switched to `impact`: its first
    tick after the first force sample above F_on, half a tick later on average."""
    above = np.nonzero(f[pulse.i0 : pulse.i1 + 1] > vm.force_on)[0]
    if above.size == 0:
        return None
    return float(t[pulse.i0 + int(above[0])]) + 0.5 / vm.controller_rate


def _sensed(traj: Trajectory, times: np.ndarray, t0: float, tau: float, before: float,
            t_before: float, substeps: int) -> np.ndarray:
    """The model force as the sensor reports it: zero before the touch, then through
    the sensor's first-order low-pass (time constant `tau`, 0: none), in continuous
    time (core/sensor.py). The filter starts from the measured force `before`, at the
    sample `t_before` just before the window (a previous pulse's filtered tail may
    still be decaying there).

    The filter's grid breaks at the touch (the force's step) and at each later change
    of mode: a touch's step again, and a separation's corner, where the force meets
    its zero with its slope. Left between two nodes, the line across that corner bent
    the residuals each time a parameter moved the separation past a node (drawn-window
    sweep flight 215: the fit's slope along ln K_t changed by 27% within 1e-8 of its
    optimum, and the fit stopped there)."""
    changes, _ = _changes_after(traj, t0)

    def force(s: np.ndarray) -> np.ndarray:
        return np.where(s >= t0, traj.force_at(np.maximum(s, t0)), 0.0)

    if not tau > 0.0 or times.size == 0:
        return force(times)
    return _lowpass_grid(times, t_before, substeps, (t0, *changes)).filter(force, before, tau)


def _sensed_tangents(traj: Trajectory, times: np.ndarray, t0: float, tau: float, before: float,
                     t_before: float, substeps: int) -> tuple[np.ndarray, Callable[[float], np.ndarray] | None]:
    """`_sensed`, (n, 1 + k) with the derivatives the trajectory carries (`_fly`'s)
    after the force; and the same force through another time constant (None without a
    filter): a Jacobian's filter column, from the force already evaluated on the grid
    (half of a filtered flight's cost, measured)."""
    changes, separations = _changes_after(traj, t0)

    def force(s: np.ndarray) -> np.ndarray:
        left = np.isin(s, np.nextafter(separations, -np.inf))  # just before it left: its slopes
        return np.where((s >= t0)[:, None], traj.force_at(np.maximum(s, t0), tangents=True, clamp=~left), 0.0)

    if not tau > 0.0 or times.size == 0:
        return force(times), None
    grid = _lowpass_grid(times, t_before, substeps, (t0, *changes))
    start = np.zeros(1 + traj.n_tangents)  # the derivatives start from 0: the measured force does not move
    start[0] = before
    x, y = grid.filter_nodes(force, start, tau)
    out = y[grid.pick]
    for t_sep in separations if out.shape[1] > 1 else ():
        rate = traj.force_rate(float(np.nextafter(t_sep, -np.inf)))
        _separation_moves(out, times, grid.nodes, x, y, t_sep, tau, rate)
    inputs = np.ascontiguousarray(x[:, 0])

    def through(other: float) -> np.ndarray:
        return grid.filter_inputs(inputs, before, other)[grid.pick]

    return out, through


def _changes_after(traj: Trajectory, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory's changes of mode after the touch, and its separations among them."""
    changes, modes = traj.mode_changes()
    later = changes > t0
    return changes[later], changes[later & (modes == Mode.FREE)]


def _separation_moves(out: np.ndarray, times: np.ndarray, nodes: np.ndarray, x: np.ndarray, y: np.ndarray,
                      t_sep: float, tau: float, rate: float) -> None:
    """The filtered force's derivatives (`out[:, 1:]`) as the separation, a node of the
    filter's grid, moves. Filtered at fixed nodes, the line from the node before it
    (a) to its 0 moves with the force's derivatives there and at the separation's left
    limit (t_L, taken there unclamped): right where the force is straight over
    [a, t_sep]. The separation moves by −t_L/Ḟ, and the output after it by that times
    ∂y/∂t_sep = e^{−(t−t_sep)/τ}·(∂y_sep/∂t_sep + y_sep/τ), y_sep the output at it: in
    place of the fixed nodes' e^{−(t−t_sep)/τ}·g(r)·t_L. (Without it the Jacobian's
    columns missed the curvature's share, 1e-3 of a column on sweep flights 37 and 48.)"""
    j = int(np.searchsorted(nodes, t_sep, side="left"))  # its left limit's node
    if not 0 < j < nodes.size or nodes[j] != t_sep or not rate < 0.0:
        return
    r = (t_sep - nodes[j - 1]) / tau
    e = math.exp(-r)
    g = 0.5 * r if r < 1e-6 else 1.0 - (1.0 - e) / r
    dg = 0.5 if r < 1e-6 else -e / r + (1.0 - e) / (r * r)
    x_a, x_l, y_a, y_sep = x[j - 1, 0], x[j, 0], y[j - 1, 0], y[j, 0]
    dy_sep = (e * (x_a - y_a) + (x_l - x_a) * dg) / tau
    after = times >= t_sep
    decay = np.exp(-(times[after] - t_sep) / tau)
    out[after, 1:] -= np.outer(decay * ((dy_sep + y_sep / tau) / rate + g), x[j, 1:])


_GRIDS: dict[tuple, LowpassGrid] = {}  # a fit's last few windows' low-pass grids: its Jacobian's columns reuse them


def _lowpass_grid(times: np.ndarray, t_before: float, substeps: int, breaks: tuple[float, ...]) -> LowpassGrid:
    key = (times.tobytes(), t_before, substeps, breaks)
    grid = _GRIDS.get(key)
    if grid is None:
        if len(_GRIDS) >= 16:
            _GRIDS.clear()
        grid = _GRIDS[key] = LowpassGrid(times, t_before, substeps, breaks=breaks)
    return grid


def fitted_force(seg: Segmentation, pulse: Pulse, fit: PulseFit | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The fitted model's force as the sensor would report it, at the force samples
    around the pulse (bias removed): what a plot overlays on the measured pulse."""
    if fit is None:
        return None
    lo = max(pulse.i0 - 3, 1)
    hi = (pulse.i1 + 5) if not pulse.held else int(np.searchsorted(seg.t, pulse.t_onset + HELD_FIT_WINDOW_S))
    t = seg.t[lo : min(hi, seg.t.size - 1) + 1]
    t = t[t <= fit.trajectory.t_end]
    if t.size == 0:
        return None
    before = float(seg.force[lo - 1] - pulse.baseline_n)
    return t, _sensed(fit.trajectory, t, fit.t0, fit.lowpass_tau_s, before, float(seg.t[lo - 1]),
                      fit.lowpass_substeps)


def _impulse(traj: Trajectory, t0: float, t1: float) -> float:
    z, _ = traj.state_at(np.array([t0, t1]))
    return float(z[1, JF] - z[0, JF])
