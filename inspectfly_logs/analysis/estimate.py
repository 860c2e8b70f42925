"""Estimates per impact and per flight (physics.md §3): each with an interval and a method.

Pure numerics on a Flight and its Segmentation. Per pulse:

- **whole-pulse fit**: the no-tension Kelvin–Voigt model (contact.py) flown exactly
  (dynamics.py) from the touch, with the applied thrust reconstructed from the
  logged command through the actuator lag, fitted to the bias-corrected force
  samples by non-linear least squares: `K_t`, `ζ`, `v⁻`, the onset time and the
  actuator lag τ_a (held to the vehicle's) free. Without a command the thrust is the
  controller's (physics.md §4) as levels to fit: a₀ until it switches to `impact`
  (drag·v⁻ after a steady approach; soon after another touch fitted, held to the
  velocity's slope before it, or to the IMU's push where one is logged: imu.py), a₁
  for its impact window (the IMU's samples after the separation, rows of it), and
  after it, where the pulse outlasts the window, the law the controller runs next:
  `contact`'s force PI
  toward a fitted F_d (held to the vehicle's) while the force is on and the task has a
  contact time (the measured force above F_off at the window's end), else the approach
  or retreat law, a level a₂ and its feedback −K_pv on the velocity; the gains of
  either, uncertain, carried into the covariance. Where its v⁻ disagrees with the velocity's
  level before the touch, it is fitted again with v⁻ held to it. It gives `K_t`, the
  surface CoR `e_s = e(ζ)`, the separation and the impulse, with their covariance.
- **apparent CoR** `−v⁺/v⁻`: the vehicle's momentum equation `m·v̇ = a + d − b·v − F`
  with the fitted force and the reconstructed thrust, fitted to the velocity
  samples for the velocity's level, a disturbance `d` and its drift (held to a
  prior) and the estimator's lag (the log's, pooled; else the pulse's own, its σ
  carried either way). Its v⁻ updates the pulse fit's (v⁻, Δv) together, and
  `−v⁺/v⁻ = Δv/v⁻ − 1`. The velocity signal alone leaves about ±0.05 at 100 Hz and
  5 mm/s; the force impulse carries the change of velocity far more precisely.
- cross-checks: the velocity-only ratio (lag-corrected), impulse–momentum
  `(J − A)/(m·v⁻) − 1`, the fit's own CoR, `K_t` from duration and from peak force.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from ..core.contact import cor_from_zeta, damping, free_collision, surface_stiffness
from ..core.control import TARE_WINDOW_S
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
from ..flight import ControllerState, Flight, Signal
from .imu import IMU_GUARD_S, SeenThrust
from .segment import ContactSpan, Pulse, Segmentation

Z95 = 1.959963984540054
MIN_SAMPLES = 8  # fewer force samples a pulse and the estimates degrade (see README)
HELD_FIT_WINDOW_S = 0.15
LAG_PARAM = 6  # ln τ_a's place in _fly's parameters (the fit's last: fitted, held to its prior)
BEFORE_PARAM = 7  # without a command: the thrust before the switch, a₀ (after ln τ_a; drag·v⁻ unless fitted)
AFTER_PARAM = 8  # ... and after the impact window, a₂ (the thrust holds a₁ to the window's end unless fitted)
GAIN_PARAM = 9  # ... and the approach law's velocity gain's offset there, g: u = a₂ + (g − K_pv)·(v − v(exit)) + …
FORCE_GAIN_PARAMS = (10, 11)  # ... or the contact law's gains' offsets from the vehicle's (ΔK_pf, ΔK_if)
AFTER_TOUCH_S = 0.5  # a pulse this soon after another's end may begin under the controller's push
CHI2_95_ONE = 3.84  # χ²(1) at 95%: one more parameter must earn its place


def _chi2(fit: PulseFit, sigma: float) -> float:
    return fit.n * (fit.rms_n / max(sigma, 1e-3)) ** 2
ZETA_BOUNDS = (1e-3, 8.0)  # the fit's damping ratio is searched inside these
# A pulse fit's residual this many times the noise floor, and this part of its peak: no
# estimate (`_rejected_fit`). On the drawn sweep 3 of 858 fits (two of them 50% and 50
# times off); the validation's worst is 2.1 times (a note from 2 times says the
# estimates are doubtful).
MISFIT_NOISE_FACTOR = 10.0
MISFIT_PEAK_FRACTION = 0.01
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
        z[Y] = z[S] = _deformation_left(k, model.c_contact, t0, relaxing)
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


def _deformation_left(k: float, c: float, t0: float, relaxing: tuple[float, float, float]) -> float:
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
    t_switch = _impact_switch(t, f, pulse, vm) if thrust is None else None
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
        sensed = _sensed(traj, tt, x[3], x[4] * h, before, t_before, substeps, tangents=True)
        out = np.concatenate([(sensed[:, 0] - ff) / s, priors(x, traj.law), push_rows(x)])
        flown.update(x=x.copy(), traj=traj, r=out, linear=linear,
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
        r0, traj, dsensed, linear = flown["r"], flown["traj"], flown["dsensed"], flown["linear"]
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
                    step = _forward_step(float(x[i]), float(lb[i]), float(ub[i]))
                    sensed = _sensed(traj, tt, x[i] + step, x[FILTER_X] * h, before, t_before, substeps)
                    jac[: tt.size, i] += ((sensed - ff) / s - r0[: tt.size]) / step
                continue
            step = _forward_step(float(x[i]), float(lb[i]), float(ub[i]))
            if i == FILTER_X:
                jac[:, i] = 0.0  # no prior holds the filter's constant
                sensed = _sensed(traj, tt, x[3], (x[FILTER_X] + step) * h, before, t_before, substeps)
                jac[: tt.size, i] = ((sensed - ff) / s - r0[: tt.size]) / step
                continue
            xp = x.copy()
            xp[i] += step
            jac[:, i] = (resid(xp, tangents=False) - r0) / step
        flown.update(x=x.copy(), traj=traj, r=r0, linear=linear, dsensed=dsensed)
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
        if skip_to is not None and res.x[T0_PARAM] >= t_hi - TOUCH_PINNED * (t_hi - t_lo):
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
            t_first = float(bounds[0][T0_PARAM])
            if best_start is None or best[1][T0_PARAM] - t_first > TOUCH_PINNED * (
                    float(bounds[1][T0_PARAM]) - t_first):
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


def _forward_step(x: float, lb: float, ub: float) -> float:
    """scipy's '2-point' step for x: √ε·max(1, |x|) with x's sign, turned back where it
    would leave the bounds, and made exactly representable."""
    step = _SQRT_EPS * (1.0 if x >= 0 else -1.0) * max(1.0, abs(x))
    if not lb <= x + step <= ub and lb <= x - step <= ub:
        step = -step
    return (x + step) - x


_SQRT_EPS = math.sqrt(np.finfo(float).eps)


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


def _fitted_step(fit: PulseFit, t: np.ndarray) -> np.ndarray:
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
    logged = _impact_exit(state, t_onset)
    return logged[0] if logged is not None and 0.0 < logged[0] < 1.0 else default


def _impact_exit(state: Signal | None, t_onset: float, tick: float = 0.0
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


def _impact_switch(t: np.ndarray, f: np.ndarray, pulse: Pulse, vm: VehicleModel) -> float | None:
    """When the controller (physics.md §4) most likely switched to `impact`: its first
    tick after the first force sample above F_on, half a tick later on average."""
    above = np.nonzero(f[pulse.i0 : pulse.i1 + 1] > vm.force_on)[0]
    if above.size == 0:
        return None
    return float(t[pulse.i0 + int(above[0])]) + 0.5 / vm.controller_rate


def _sensed(traj: Trajectory, times: np.ndarray, t0: float, tau: float, before: float,
            t_before: float, substeps: int, tangents: bool = False) -> np.ndarray:
    """The model force as the sensor reports it: zero before the touch, then through
    the sensor's first-order low-pass (time constant `tau`, 0: none), in continuous
    time (core/sensor.py). The filter starts from the measured force `before`, at the
    sample `t_before` just before the window (a previous pulse's filtered tail may
    still be decaying there). `tangents`: (n, 1 + k), with the derivatives the
    trajectory carries (`_fly`'s) after the force.

    The filter's grid breaks at the touch (the force's step) and at each later change
    of mode: a touch's step again, and a separation's corner, where the force meets
    its zero with its slope. Left between two nodes, the line across that corner bent
    the residuals each time a parameter moved the separation past a node (drawn-window
    sweep flight 215: the fit's slope along ln K_t changed by 27% within 1e-8 of its
    optimum, and the fit stopped there)."""

    changes, modes = traj.mode_changes()
    later = changes > t0
    changes, separations = changes[later], changes[later & (modes == Mode.FREE)]

    def force(s: np.ndarray) -> np.ndarray:
        if not tangents:
            return np.where(s >= t0, traj.force_at(np.maximum(s, t0)), 0.0)
        left = np.isin(s, np.nextafter(separations, -np.inf))  # just before it left: its slopes
        return np.where((s >= t0)[:, None], traj.force_at(np.maximum(s, t0), tangents=True, clamp=~left), 0.0)

    if not tau > 0.0 or times.size == 0:
        return force(times)
    grid = _lowpass_grid(times, t_before, substeps, (t0, *changes))
    if not tangents:
        return grid.filter(force, before, tau)
    start = np.zeros(1 + traj.n_tangents)  # the derivatives start from 0: the measured force does not move
    start[0] = before
    x, y = grid.filter_nodes(force, start, tau)
    out = y[grid.pick]
    for t_sep in separations if out.shape[1] > 1 else ():
        rate = traj.force_rate(float(np.nextafter(t_sep, -np.inf)))
        _separation_moves(out, times, grid.nodes, x, y, t_sep, tau, rate)
    return out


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


def fitted_force(seg: Segmentation, est: PulseEstimate) -> tuple[np.ndarray, np.ndarray] | None:
    """The fitted model's force as the sensor would report it, at the force samples
    around the pulse (bias removed): what a plot overlays on the measured pulse."""
    fit, pulse = est.fit, est.pulse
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
    n_back = int(math.ceil((t0 - t_lo) / h))
    n_fwd = int(math.ceil((t_hi - t0) / h))
    grid = t0 + h * np.arange(-n_back, n_fwd + 1)
    mid = grid[:-1] + 0.5 * h
    force = np.zeros(mid.size)
    inside = (mid >= t0) & (mid <= t1)
    if inside.any():
        force[inside] = fit.trajectory.force_at(mid[inside])
    applied = thrust.with_lag(fit.actuator_lag_s).at(mid) if thrust is not None else _fitted_step(fit, mid)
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


def pooled_velocity_lag(estimates: list[PulseEstimate]) -> VelocityLag | None:
    """The velocity estimator's lag is the log's, not an impact's (issue 10, item 4):
    the lag whose χ², summed over every pulse's velocity fit, is least, with its
    uncertainty. None with fewer than two fits."""
    curves = [e.velocity_fit.chi2 for e in estimates if e.velocity_fit is not None
              and e.velocity_fit.chi2 is not None and e.velocity_fit.chi2.size == VELOCITY_LAGS.size]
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


def _line_at(t: np.ndarray, v: np.ndarray, at: float) -> tuple[float, float] | None:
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
PUSH_MODEL_N = 0.1  # ... and what the fit's push, constant from the touch, misses of it (DISTURBANCE_PRIOR_N's)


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


@dataclass(kw_only=True)
class PulseEstimate:
    pulse: Pulse
    t_onset: float
    t_separation: float | None
    peak_force_n: float
    approach_velocity: Estimate
    rebound_velocity: Estimate
    cor: Estimate
    cor_surface: Estimate
    k_contact: Estimate
    k_surface: Estimate
    k_surface_lower: float | None
    paper_energy_index_j: float | None
    checks: dict[str, float | None] = field(default_factory=dict)
    fit: PulseFit | None = None
    velocity_fit: VelocityFit | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float | None:
        return None if self.t_separation is None else self.t_separation - self.t_onset


def _surface_stiffness(k: Estimate, k_tool: float) -> tuple[Estimate, float | None]:
    """`K_e` from `K_t` by the series formula, with the interval it really allows."""
    if k.value is None or k.ci is None:
        return Estimate.absent("no contact stiffness"), None
    lo, hi = k.ci
    lower = surface_stiffness(k_tool, max(lo, 1e-9)) if lo < k_tool else None
    ratio = k.value / k_tool
    if ratio > 0.7 or hi >= k_tool:
        why = (f"K_t is {ratio:.2f} of the tool spring K_u: the series formula gives only a lower bound"
               if lower is not None else "K_t is at the tool spring K_u: the surface is stiffer than the tool can tell")
        return Estimate(None, None, "series formula K_e = K_u·K_t/(K_u − K_t)", why), lower
    value = surface_stiffness(k_tool, k.value)
    return Estimate(value, (surface_stiffness(k_tool, lo), surface_stiffness(k_tool, hi)),
                    "series formula K_e = K_u·K_t/(K_u − K_t) on the K_t interval"), lower


# What a fit on a degenerate pulse raises (too few samples, NaN, an empty window): one
# pulse's estimates become null with the reason, never the whole analysis.
NUMERIC_ERRORS = (ValueError, ArithmeticError, IndexError, np.linalg.LinAlgError)


def _guarded(what: str, pulse: Pulse, notes: list[str], func, *args, **kwargs):
    try:
        return func(*args, **kwargs)
    except NUMERIC_ERRORS as exc:
        notes.append(f"pulse at {pulse.t_onset:.3f} s: the {what} failed ({type(exc).__name__}: {exc}); "
                     "the estimates that need it are null")
        return None


COR_RANGE = (0.0, 1.2)  # beyond it a CoR is a failed estimate, not a surface property


def _thrust_levels(fit: PulseFit) -> str:
    """How the no-command thrust was fitted, for an estimate's method."""
    said = ["a lagged step when the force passed F_on"]
    if fit.before_free:
        said.insert(0, "the push before the touch" + (" (held to the velocity's slope)" if fit.a0_prior else ""))
    if fit.t_exit is not None:
        said.append(f"another {fit.t_exit - (fit.t_switch or fit.t0):.3f} s later (the impact window's end)")
    return " (no command logged: thrust fitted as " + ", ".join(said) + ")"


V_LEVEL_S = 0.1  # the velocity's level at a touch: a line through this long before it
V_LEVEL_FLOOR = 0.1  # ... trusted to this fraction of itself (the approach's own slow changes)
V_HELD_SIGMAS = 3.0  # a no-command fit's v⁻ this far from that level is refitted, held to it


def _imu_seen(vm: VehicleModel, thrust: Thrust | None, seg: Segmentation, index: int, t_law: float | None,
              t: np.ndarray, f: np.ndarray) -> tuple[tuple[float, float] | None, tuple[np.ndarray, np.ndarray] | None]:
    """Without a command, what the IMU saw of a pulse's push (imu.py): the push at the
    touch, from a line through its last samples before it (`imu_push_before`; not before the
    touch before's separation, nor before the previous law has settled where a touch
    before ended its window in the span), the prior of a₀ where a₀ is fitted; and its
    samples after the separation inside the impact window, the fit's rows of a₁ and
    τ_a. (None, None) without an IMU or with a command."""
    seen, pulse = vm.imu_push, seg.pulses[index]
    if seen is None or thrust is not None:
        return None, None
    t_lo = pulse.t_onset - THRUST_BEFORE_S
    if index > 0:
        t_lo = max(t_lo, seg.pulses[index - 1].t_separation)
    if t_law is not None and t_law < pulse.t_onset:
        t_lo = max(t_lo, t_law + THRUST_SETTLED_LAGS * vm.actuator_lag)
    prior = imu_push_before(seen, t_lo, pulse.t_onset)
    after = None
    if not pulse.held:
        switch = _impact_switch(t, f, pulse, vm)
        t_hi = (switch if switch is not None else pulse.t_onset) + vm.impact_window
        if index + 1 < len(seg.pulses):
            t_hi = min(t_hi, seg.pulses[index + 1].t_onset)
        after = seen.between(pulse.t_separation, t_hi)
    return prior, after


def _velocity_level(vel: Signal, t_onset: float, lag: float, since: float) -> tuple[float, float] | None:
    """The velocity at the onset from a line through its samples over V_LEVEL_S before
    it (taken `lag` back), and its sigma; None with fewer than 3. Not from before
    `since`: soon after another touch, the push that touch's law change set going (the
    velocity fit's start). A line across that change missed the touch's speed: sweep
    flight 198's third touch, 28 ms after the second's window ended, read 0.005 ± 0.002
    m/s for 0.026, and the fit held to it ran its damping to the bound."""
    tv = vel.t - lag
    sel = (tv > max(t_onset - V_LEVEL_S, since)) & (tv <= t_onset)
    return _line_at(tv[sel], vel.values[sel], t_onset) if int(sel.sum()) >= 3 else None


def _held_to_velocity(fit: PulseFit, vel: Signal, lag: float, t: np.ndarray,
                      f: np.ndarray, sigma: float, pulse: Pulse, lo: int, hi: int, vm: VehicleModel,
                      notes: list[str], since: float,
                      seen_push: tuple[np.ndarray, np.ndarray] | None = None) -> PulseFit:
    """Without a command the thrust's levels are free, and where the feed-forward is
    large (contact mode: saturated at u_max) a pulse's force is fitted as well by a
    faster touch under a weaker push, K_t an eighth of the truth's at a tight interval
    on our flights. The velocity before the touch tells v⁻ apart: where the fit's v⁻ is
    more than V_HELD_SIGMAS from it, the pulse is fitted again with v⁻ held to it (a
    prior row), and that fit's v⁻ carries the velocity already. `lag`: the velocity's;
    `since`: the level's line starts no earlier (`_velocity_level`)."""
    level = _velocity_level(vel, pulse.t_onset, lag, since)
    if level is None or not level[0] > 0:
        return fit
    prior = (level[0], math.hypot(level[1], V_LEVEL_FLOOR * level[0]))
    # (by the fit's v⁻ sigma before a strained τ_a widened it: that misfit is one to try this for)
    own = math.sqrt(max(fit.dv_cov[0, 0], 0.0) / fit.strain_scale)
    if abs(fit.v_in - prior[0]) <= V_HELD_SIGMAS * math.hypot(prior[1], own):
        return fit
    window = vm.impact_window if fit.t_exit is not None else None

    def cost(held: PulseFit) -> float:  # the samples' χ² and the prior's
        return _chi2(held, sigma) + ((held.v_in - prior[0]) / prior[1]) ** 2

    # From every start, and from the fit it replaces: the starts alone can all miss the
    # basin that fit was in (sweep flight 288's held cardboard: K_t 3e6 at 3.3 times the
    # noise, where from the fit 5 236 at the noise).
    fits = [_guarded("contact-model fit", pulse, [], fit_pulse, t, f, sigma, pulse, lo, hi, vm, None, warm,
                     fit.before_free, window, fit.a0_prior, prior, seen_velocity=vel, seen_push=seen_push)
            for warm in (None, fit)]
    held = min((h for h in fits if h is not None), key=cost, default=None)
    if held is None:
        return fit
    notes.append(f"pulse at {pulse.t_onset:.3f} s: the contact model's v⁻ ({fit.v_in:.3f} m/s) disagreed with the "
                 f"velocity before the touch ({prior[0]:.3f} ± {prior[1]:.3f} m/s): fitted again, held to it")
    return held


def _better(fit: PulseFit, free: PulseFit | None, sigma: float, keep_free: bool = False) -> PulseFit:
    """`free` (one more thrust level fitted) where the samples ask for it (a
    likelihood-ratio test at 95%, scaled by the fit's own χ² per degree of freedom),
    or always with `keep_free` (where physics says the level is there), its
    uncertainty widened by the other's where the samples hardly choose.

    The choice is not knowledge: the controller does change its law (physics.md §4),
    and a held push fitted without the change kept K_t 13% off at a 2% interval (sweep
    flight 108) where the fit with it, as good by χ² (1.0 apart), had K_t 5% off at
    11%. So each fit weighs by its Akaike weight (`Alternative`)."""
    if free is None:
        return fit
    scale = max(_chi2(free, sigma) / max(free.n - free.params.size, 1), 1.0)
    gain = (_chi2(fit, sigma) - _chi2(free, sigma)) / scale
    chosen, other = (free, fit) if keep_free or gain > CHI2_95_ONE else (fit, free)
    aic = (-gain if chosen is fit else gain) + 2.0 * (other.params.size - chosen.params.size)  # other's less chosen's
    weight = 1.0 / (1.0 + math.exp(min(aic / 2.0, 700.0)))
    if weight < 1e-6:
        return chosen
    return with_alternative(replace(chosen, alternative=None), Alternative.of(other, weight))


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


def _physical_cor(est: Estimate) -> Estimate:
    """A CoR outside [0, 1.2] is not presented as a number: null, with what it was."""
    if est.value is None or COR_RANGE[0] <= est.value <= COR_RANGE[1]:
        return est
    return Estimate.absent(f"{est.method or 'the estimate'} gave {est.value:.3f}, outside the physical range "
                           f"[{COR_RANGE[0]:g}, {COR_RANGE[1]:g}]")


def failed_estimate(pulse: Pulse, reason: str) -> PulseEstimate:
    """A pulse whose estimation failed as a whole: every estimate null with the reason."""
    absent = Estimate.absent(reason)
    return PulseEstimate(pulse=pulse, t_onset=pulse.t_onset,
                         t_separation=None if pulse.held else pulse.t_separation, peak_force_n=pulse.peak_force_n,
                         approach_velocity=absent, rebound_velocity=absent, cor=absent, cor_surface=absent,
                         k_contact=absent, k_surface=absent, k_surface_lower=None, paper_energy_index_j=None,
                         notes=[f"pulse at {pulse.t_onset:.3f} s: {reason}"])


def _velocity_checks(vel: Signal, vfit: VelocityFit | None, fit: PulseFit | None, thrust: Thrust | None,
                     vm: VehicleModel, t_onset: float, t_sep: float | None,
                     checks: dict[str, float | None], since: float) -> tuple[float, float] | None:
    """The cross-checks from the velocity's level before and after the pulse (added to
    `checks`); the level before the onset and its sigma, when it is an approach.
    `since`: the level's line starts no earlier (`_velocity_level`)."""
    lag = vfit.lag if vfit is not None else 0.0
    before = _velocity_level(vel, t_onset, lag, since)
    if before is not None and before[0] > 0:
        if t_sep is not None:
            after_sel = (vel.t - lag >= t_sep) & (vel.t - lag < t_sep + 0.05)
            after = _line_at(vel.t[after_sel] - lag, vel.values[after_sel], t_sep)
            if after is not None:
                checks["cor_velocity"] = -after[0] / before[0]
                checks["cor_velocity_sigma"] = math.hypot(after[1] / before[0], after[0] * before[1] / before[0] ** 2)
        if fit is not None and fit.t_separation is not None and thrust is not None:
            other = float(np.trapezoid(thrust.at(np.linspace(fit.t0, fit.t_separation, 200)),
                                       np.linspace(fit.t0, fit.t_separation, 200)))
            cor_impulse = (fit.impulse - other) / (vm.mass * before[0]) - 1.0
            checks["cor_impulse"] = cor_impulse
            cor_model = checks.get("cor_model")
            if cor_model is not None:
                # The preload's effect on the CoR, as the fitted model sees it, taken
                # off the measured impulse–momentum CoR.
                checks["cor_surface_impulse"] = cor_impulse + cor_from_zeta(fit.zeta) - cor_model
    return before if before is not None and before[0] > 0 else None


RELAXING_MIN = 0.1  # the force the deformation left adds at the touch, in noise σ, worth a refit


def surface_relaxing(estimates: list[PulseEstimate], index: int, mass: float, noise: float
                     ) -> tuple[float, float, float] | None:
    """(t_sep, |v_sep|, its σ) of the touch before, where the surface it deformed is still
    coming back when this one begins (by this pulse's fit, its K_t·s₀ at the touch above
    RELAXING_MIN of the noise): a soft surface touched again within a few c_t/K_t. The
    fit that assumed it relaxed put the extra force at the touch into ζ and K_t (a
    cardboard contact after a bounce 45 ms earlier: ζ 9% high, e_s 0.282 ± 0.004 for
    0.307; a foam one, v⁻ held above zero where the surface caught a leaving tool: e_s
    0.41 ± 0.04 for 0.11)."""
    if index == 0:
        return None
    before, fit = estimates[index - 1].fit, estimates[index].fit
    if before is None or fit is None or before.t_separation is None or before.v_out is None:
        return None
    cov = before.dv_cov  # of (v_in, Δv): v_sep = v_in − Δv
    relaxing = (before.t_separation, abs(before.v_out),
                math.sqrt(max(float(cov[0, 0] + cov[1, 1] - 2.0 * cov[0, 1]), 0.0)))
    c = damping(fit.zeta, fit.k_contact, mass)
    left = fit.k_contact * _deformation_left(fit.k_contact, c, fit.t0, relaxing)
    return relaxing if left > RELAXING_MIN * noise else None


def estimate_pulse(flight: Flight, seg: Segmentation, index: int, vm: VehicleModel,
                   velocity_lag: VelocityLag | None = None, first: PulseEstimate | None = None,
                   warm: PulseFit | None = None, relaxing: tuple[float, float, float] | None = None
                   ) -> PulseEstimate:
    """Every estimate of one pulse (module doc); each fit guarded, so that a degenerate
    pulse loses only what that fit gives. Again with the log's `velocity_lag`, `first`
    (the estimate without it) lends its pulse fit; `warm` (its fit at another actuator
    lag, before the surface's relaxation was known, or with its push before the touch
    read at the pulse's own velocity lag, read again at `velocity_lag`) starts the pulse
    fit again; `relaxing` (`surface_relaxing`): the surface still coming back from the
    touch before."""
    pulse = seg.pulses[index]
    t, f = seg.t, seg.force - pulse.baseline_n
    lo = seg.pulses[index - 1].i1 + 1 if index > 0 else 0
    hi = seg.pulses[index + 1].i0 - 1 if index + 1 < len(seg.pulses) else f.size - 1
    command, vel = flight.thrust_command(), flight.get("velocity")
    thrust, t_imp = None, vm.impact_window
    if command is None:
        logged = _impact_exit(flight.get("state"), pulse.t_onset, 1.0 / vm.controller_rate)
        if logged is not None:  # (as impact_window reads it)
            vm = replace(vm, impact_window=logged[0] if 0.0 < logged[0] < 1.0 else vm.impact_window,
                         next_state=logged[1])
    t_win_lo = seg.t[lo] if index > 0 else max(pulse.t_onset - 0.3, 0.0)
    t_win_hi = seg.t[hi] if index + 1 < len(seg.pulses) else pulse.t_separation + 0.3
    t_win_lo = max(t_win_lo, pulse.t_onset - 0.3)
    t_win_hi = min(t_win_hi, pulse.t_separation + 0.3)
    if command is not None and len(command) > 2:
        thrust = Thrust(command, vm.actuator_lag, t_win_lo - 0.5, t_win_hi + 0.5,
                        logged=flight.get("command") is not None and "command" not in flight.source.own_clock)
    t_law, t_vel_lo = None, t_win_lo
    if index > 0 and thrust is None:
        # The touch before's impact feed-forward ended at t_law; from there the thrust went
        # through the actuator lag to the next law's. The fit's push before this touch is
        # that law's, so the velocity is fitted from when that push has set in (sweep
        # flight 198: the push 0.15 N until 28 ms before the touch, 3 N from there; fitted
        # back to the touch before, v⁻ came out 0.060 for 0.026 and the CoR 0.14 for 0.41)
        before = seg.pulses[index - 1]
        switch = _impact_switch(t, seg.force - before.baseline_n, before, vm)
        t_law = (switch if switch is not None else before.t_onset) + impact_window(
            flight.get("state"), before.t_onset, t_imp)
        if t_law < pulse.t_onset:
            t_vel_lo = min(max(t_win_lo, t_law + THRUST_SETTLED_LAGS * vm.actuator_lag), pulse.t_onset)
    imu_prior, seen_push = _imu_seen(vm, thrust, seg, index, t_law, t, f)
    notes: list[str] = []
    if pulse.samples < MIN_SAMPLES:
        notes.append(f"pulse at {pulse.t_onset:.3f} s has {pulse.samples} force samples "
                     f"(< {MIN_SAMPLES}): its estimates are less accurate")
    if first is not None:
        fit = first.fit
    elif warm is not None:
        a0_prior = warm.a0_prior
        if a0_prior is not None and imu_prior is None and velocity_lag is not None and vel is not None:
            # at the log's lag now
            a0_prior = thrust_before(vel, pulse.t_onset, seg.pulses[index - 1].t_separation, vm, velocity_lag.lag,
                                     t_law) or a0_prior
        fit = _guarded("contact-model fit", pulse, notes, fit_pulse, t, f, seg.noise_n, pulse, lo, hi, vm, thrust,
                       warm, warm.before_free, vm.impact_window if warm.t_exit is not None else None, a0_prior,
                       warm.v_prior, relaxing, seen_velocity=vel, seen_push=seen_push)
        fit = with_alternative(fit, warm.alternative) if fit is not None else None
    else:
        fit = _guarded("contact-model fit", pulse, notes, fit_pulse, t, f, seg.noise_n, pulse, lo, hi, vm, thrust,
                       seen_velocity=vel, seen_push=seen_push)

        def lag_here(fit: PulseFit) -> float:
            """The velocity's lag: the log's, or this pulse's own (read at lag 0, a 19 ms
            estimator's level after a bounce was its speed of 19 ms before: sweep flight
            198's second touch, 0.005 m/s for 0.022)."""
            if velocity_lag is not None:
                return velocity_lag.lag
            own = _guarded("velocity fit", pulse, [], fit_velocity, vel, fit, vm, thrust, t_vel_lo, t_win_hi,
                           VELOCITY_LAGS)
            return own.lag if own is not None else 0.0

        follows = index > 0 and pulse.t_onset - seg.pulses[index - 1].t_separation <= AFTER_TOUCH_S
        if fit is not None and thrust is None and follows:
            # Soon after another touch the controller may still push (that touch's impact
            # feed-forward, or the approach law catching up): the thrust before the
            # switch, fitted too, held to what the IMU saw (imu.py) or else the velocity
            # before says, or else where the samples ask for it.
            prior = imu_prior
            if prior is None and vel is not None and len(vel) >= 4:
                prior = thrust_before(vel, pulse.t_onset, seg.pulses[index - 1].t_separation, vm, lag_here(fit),
                                      t_law)
            # From every start, not from the fit without the push (its nested optimum):
            # from there held contacts after a bounce stopped in another minimum (sweep
            # flight 37: `K_t` 23% high, outside its interval).
            free = _guarded("contact-model fit", pulse, [], fit_pulse, t, f, seg.noise_n, pulse, lo, hi,
                            vm, thrust, None, True, None, prior, seen_velocity=vel, seen_push=seen_push)
            # Kept whether or not the samples ask: this soon after a touch the push is
            # the controller's, not yet settled (physics.md §4's approach law catching up
            # after a bounce, then the impact's feed-forward), and the steady approach's
            # drag·v⁻ is no default for it. Where the velocity cannot tell it (a 50 Hz
            # estimator: too few samples since the bounce) the samples alone seldom passed
            # the likelihood-ratio test, and the fit held at drag·v⁻ had the push's step
            # the wrong way (validation log_008's slow touches after each bounce: the
            # approach law's 0.8 N falling to a 0.1 N feed-forward, fitted as 0.015 N
            # rising to 0.3 N; K_t 13% high, e_s 0.346 for 0.312 at z = −4.1). The fit
            # at drag·v⁻ still weighs in by its Akaike weight: where the push is not
            # told the two can part widely (drawn sweep flight 215's concrete chatter: e_s
            # 0.50 ± 0.04 for 0.92 free, the other at ζ's bound).
            fit = (free or fit) if prior is not None else _better(fit, free, seg.noise_n, keep_free=True)
        if fit is not None and thrust is None and fit.t_switch is not None and (
                fit.t_switch + vm.impact_window
                < (fit.t_separation if fit.t_separation is not None else float(t[min(hi, pulse.i1)]))):
            # A pulse that outlasts the impact window: the thrust after it, fitted too
            # (where the likelihood-ratio test asks for it). Even its last few ms matter:
            # tried only with 2 τ_a of the pulse left, a 50 ms pulse 20 ms past the
            # window came out 40% low in K_t.
            fit = _better(fit, _guarded("contact-model fit", pulse, [], fit_pulse, t, f, seg.noise_n, pulse, lo, hi,
                                        vm, thrust, fit, fit.before_free, vm.impact_window, fit.a0_prior,
                                        seen_velocity=vel, seen_push=seen_push),
                          seg.noise_n)
        if fit is not None and thrust is None and vel is not None and len(vel) >= 4:
            fit = _held_to_velocity(fit, vel, lag_here(fit), t, f, seg.noise_n, pulse, lo, hi, vm, notes, t_vel_lo,
                                    seen_push)
    checks: dict[str, float | None] = {}
    vfit = None
    if fit is not None and vel is not None and len(vel) >= 4:
        lags = VELOCITY_LAGS if velocity_lag is None else np.array([velocity_lag.lag])
        # A held contact's velocity as far as its force fit saw the force: over the whole
        # contact, its law and the disturbance's drift are not the fit's (cardboard held
        # with a command: v⁻ 18σ off RMS, its residual 10 times the sensor's noise).
        t_vel_hi = min(t_win_hi, pulse.t_onset + HELD_FIT_WINDOW_S) if pulse.held else t_win_hi
        vfit = _guarded("velocity fit", pulse, notes, fit_velocity, vel, fit, vm, thrust, t_vel_lo, t_vel_hi, lags,
                        velocity_lag.sigma if velocity_lag is not None else 0.0)
    unfit = "the contact model could not be fitted to this pulse"
    rejected = _rejected_fit(fit, thrust, seg.noise_n, pulse.peak_force_n) if fit is not None else None
    if rejected is not None:
        unfit = rejected
        notes.append(f"pulse at {pulse.t_onset:.3f} s: {unfit}: its K_t, e_s and CoR are left out")
        fit, vfit = None, None
    if fit is not None and fit.rms_n > 2.0 * max(seg.noise_n, 1e-3):
        notes.append(f"pulse at {pulse.t_onset:.3f} s: the contact model fits poorly (residual {fit.rms_n:.3f} N RMS "
                     f"against a noise floor of {seg.noise_n:.3f} N); its estimates are doubtful"
                     + ("" if thrust is not None else " (no command logged: the thrust is a guess)"))
    k_est, es_est, t_onset, t_sep = _stiffness_and_surface_cor(pulse, fit, thrust, vm, checks, unfit)
    k_surf, k_lower = _surface_stiffness(k_est, vm.tool_stiffness)
    v_in_est, v_out_est, cor_est = _apparent_cor(pulse, fit, vfit, vel, checks)
    if vel is not None and len(vel) >= 4:
        before = _guarded("velocity-level check", pulse, notes, _velocity_checks, vel, vfit, fit, thrust, vm,
                          t_onset, t_sep, checks, t_vel_lo)
        if before is not None and v_in_est is None:
            v_in_est = Estimate.normal(before[0], before[1], "line fit to the velocity before the onset")
    if v_in_est is None:
        v_in_est = Estimate.absent("the velocity before the onset could not be estimated")
    if v_out_est is None:
        v_out_est = Estimate.absent("the velocity after the separation could not be estimated")
    if cor_est is None:
        # No fallback number: the velocity levels' ratio (in `checks`) is moved by the
        # thrust between the levels, which its interval does not hold (on the validation
        # flights it missed right CoRs by over 4σ on one pulse in eight, by up to 0.4).
        ratio = checks.get("cor_velocity")
        cor_est = Estimate.absent(
            (f"{unfit}; " if fit is None else "") + "no CoR without the contact model's change of velocity"
            + (f" (the velocity levels' ratio, checks.cor_velocity, is {ratio:.3f}: the thrust moves the levels "
               "by an unknown amount)" if ratio is not None else ""))
    cor_est = _physical_cor(cor_est)
    energy = (0.5 * vm.mass * v_out_est.value**2) if v_out_est.value is not None else None
    return PulseEstimate(pulse=pulse, t_onset=t_onset, t_separation=t_sep, peak_force_n=pulse.peak_force_n,
                         approach_velocity=v_in_est, rebound_velocity=v_out_est, cor=cor_est, cor_surface=es_est,
                         k_contact=k_est, k_surface=k_surf, k_surface_lower=k_lower, paper_energy_index_j=energy,
                         checks=checks, fit=fit, velocity_fit=vfit, notes=notes)


def _rejected_fit(fit: PulseFit, thrust: Thrust | None, noise: float, peak: float) -> str | None:
    """Why the fit is no estimate, or None. A residual of MISFIT_NOISE_FACTOR times the
    noise floor or more, and MISFIT_PEAK_FRACTION of the pulse's peak: the model is not
    what made the pulse, and scaling its covariance by χ²/ν does not make it so (drawn
    sweep flight 248's held cardboard, no command: 147 times, K_t 52 times the truth at
    ±50%); a quiet sensor's strong pulse may leave a residual of many times its noise
    that is still a small part of the force (drawn flight 22: 16 times, 0.9% of its
    97 N, K_t 25% low inside its interval). A damping run to its bound: the
    model (its thrust, without a command) cannot fit the pulse, and the interval of a
    parameter at a bound means nothing. Without a command, a damper (ζ > 2, K_t of a few N/m): the
    guessed thrust and a damper explain a soft pulse at the noise as well as a spring
    does (our 250 Hz–1 kHz foam: CoR 0.004 ± 0.0004 for 0.24). A fit whose K_t or ζ
    has no variance left."""
    floor = max(noise, 1e-3)
    if fit.rms_n >= max(MISFIT_NOISE_FACTOR * floor, MISFIT_PEAK_FRACTION * peak):
        return (f"the contact model does not fit this pulse (residual {fit.rms_n:.3g} N RMS, "
                f"{fit.rms_n / floor:.0f} times the noise floor of {floor:.3g} N)")
    if not ZETA_BOUNDS[0] * 1.05 < fit.zeta < ZETA_BOUNDS[1] / 1.05:
        return (f"the contact model's damping ran to its bound (ζ = {fit.zeta:.3g})"
                + ("; no command was logged and the guessed thrust does not fit this pulse" if thrust is None else ""))
    if not min(float(fit.cov[0, 0]), float(fit.cov[1, 1])) > 1e-12:
        # a parameter the samples' Jacobian lost (pinv gives it no variance): an interval of
        # zero width would present the fit's point as exact
        return "the contact model's fit left K_t or ζ without an uncertainty (a degenerate fit)"
    if thrust is None and fit.zeta > OVERDAMPED_ZETA:
        return (f"the contact model fitted a damper (ζ = {fit.zeta:.3g}, K_t = {fit.k_contact:.3g} N/m); without "
                "a command the guessed thrust and a damper fit this pulse as well as a spring, so the surface "
                "is not told")
    return None


def _stiffness_and_surface_cor(pulse: Pulse, fit: PulseFit | None, thrust: Thrust | None, vm: VehicleModel,
                               checks: dict[str, float | None], why: str
                               ) -> tuple[Estimate, Estimate, float, float | None]:
    """`K_t` and `e_s = e(ζ)` from the whole-pulse fit, the fitted onset and separation,
    and the duration and peak-force cross-checks (added to `checks`); `why`: the
    reason they are absent without a fit."""
    if fit is None:
        return (Estimate.absent(why), Estimate.absent(why), pulse.t_onset,
                None if pulse.held else pulse.t_separation)
    t_sep = None if pulse.held else (fit.t_separation if fit.separated else pulse.t_separation)
    sd = np.sqrt(np.clip(np.diag(fit.cov), 0, None))
    k = fit.k_contact
    # the actuator lag's signed part of each sigma (cov[·, L] = sensitivity · σ_lag²)
    lag_sd = math.sqrt(max(float(fit.cov[-1, -1]), 1e-300))
    k_common, z_common = float(fit.cov[0, -1]) / lag_sd, float(fit.cov[1, -1]) / lag_sd
    k_z, zeta_z = (half_sigmas(float(sd[i]), c, fit.lag_bounded) for i, c in ((0, k_common), (1, z_common)))
    spread = math.exp(min(k_z * sd[0], 50.0))
    k_est = Estimate(k, (k / spread, k * spread),
                     "whole-pulse least-squares fit of the no-tension Kelvin–Voigt model"
                     + (" (thrust from the logged command)" if thrust is not None else _thrust_levels(fit)),
                     common=k_common, bounded=fit.lag_bounded, z95=k_z)
    zspread = math.exp(min(zeta_z * sd[1], 50.0))
    zl, zh = fit.zeta / zspread, fit.zeta * zspread
    e_fit = cor_from_zeta(fit.zeta)
    de_dlnz = (cor_from_zeta(fit.zeta * 1.001) - e_fit) / math.log(1.001)
    es_est = Estimate(e_fit, (cor_from_zeta(zh), cor_from_zeta(zl)),
                      "e(ζ) of the fitted model: a free collision without preload", common=de_dlnz * z_common,
                      bounded=fit.lag_bounded, z95=zeta_z)
    # Cross-checks: duration and peak force, damping-corrected with the fitted ζ
    # (a unit-stiffness, unit-speed free collision scales as T ∝ K^-½, F_pk ∝ v·K^½).
    unit = free_collision(1.0, fit.zeta, vm.mass, 1.0)
    if not pulse.held and pulse.duration_s > 0:
        checks["k_from_duration_n_per_m"] = (unit.duration_s / pulse.duration_s) ** 2
    if fit.v_in > 0:
        checks["k_from_peak_n_per_m"] = (pulse.peak_force_n / (fit.v_in * unit.peak_force_n)) ** 2
    if fit.separated and fit.v_out is not None and fit.v_in > 0:
        checks["cor_model"] = -fit.v_out / fit.v_in
    return k_est, es_est, fit.t0, t_sep


def _apparent_cor(pulse: Pulse, fit: PulseFit | None, vfit: VelocityFit | None, vel: Signal | None,
                  checks: dict[str, float | None]) -> tuple[Estimate | None, Estimate | None, Estimate | None]:
    """The apparent CoR `−v⁺/v⁻` and its two velocities (None: left to the fallbacks).
    Two independent measures of v⁻, the velocity signal's level and the force fit's
    amplitude, combined; Δv from the fitted impulse and thrust."""
    v_in_est = v_out_est = cor_est = None
    if pulse.held:
        reason = f"the vehicle stayed in contact ({pulse.duration_s:.2f} s): no rebound, so no CoR"
        cor_est = Estimate.absent(reason)
        v_out_est = Estimate.absent(reason)
    if vel is None or len(vel) < 4:
        cor_est = cor_est or Estimate.absent("no velocity signal")
        v_in_est = Estimate.absent("no velocity signal")
        v_out_est = v_out_est or Estimate.absent("no velocity signal")
    if fit is None or vfit is None:
        return v_in_est, v_out_est, cor_est
    # The fit gives v⁻ and Δv together, and often their ratio far better than either (a
    # free thrust trades the pulse's scale against its shape): the velocity signal's v⁻
    # updates both (a Gaussian update of the pair), so Δv moves with the v⁻ it belongs
    # to. That v⁻ leans on the fit's Δv by vfit.beta (its known input is the fitted
    # force): it measures v⁻ − β·Δv (h_vel). Taken as v⁻ itself, it confirmed an impulse
    # fitted too large (a damped touch's force steps at the touch, whose place in its
    # sample interval moves the impulse): drawn sweep flight 203's cardboard v⁻ 2% high
    # at 5.6σ, the CoR at 3σ. The actuator lag moves the fit's v⁻ and Δv together
    # (`dv_lag`): its common part is carried through with its signs.
    prior = np.asarray(fit.dv_noise_cov, dtype=float)
    v_fit, v_vel, var_vel = fit.v_in, vfit.v_in, max(float(vfit.cov[0, 0]), 1e-12)
    h_vel = np.array([1.0, -vfit.beta])
    gain = prior @ h_vel / (max(float(h_vel @ prior @ h_vel), 1e-12) + var_vel)
    if fit.v_prior is not None:  # the fit holds the velocity's v⁻ already: not counted twice
        gain = np.zeros(2)
    dv_fit = fit.v_in - fit.v_out if fit.v_out is not None else 0.0
    v_in, dv = np.array([v_fit, dv_fit]) + gain * (v_vel - v_fit)
    post = prior - np.outer(gain, h_vel @ prior)
    birge = ((v_fit - v_vel) ** 2 / (float(h_vel @ np.asarray(fit.dv_cov, dtype=float) @ h_vel) + var_vel)
             if fit.v_prior is None else 1.0)
    post *= max(birge, 1.0)
    # A nuisance moving the fit's (v⁻, Δv) by d moves the velocity's v⁻ by β·Δv's part
    # of d, and the update's innovation by −(H·d)
    lag_in, lag_dv = np.asarray(fit.dv_lag, dtype=float) - gain * float(h_vel @ fit.dv_lag)
    var_lag = fit.lag_sigma**2
    # The law after the window moves the fit's v⁻ and Δv the velocity's v⁻ does not see:
    # carried through the update like the lag, its own part (not shared by the pulses).
    law = np.asarray(fit.dv_gain, dtype=float).reshape(-1, 2)
    law = law - np.outer(law @ h_vel, gain)  # rows: (v⁻, Δv) at each gain's 1σ
    law_in, law_dv = law[:, 0], law[:, 1]
    checks["approach_velocity_from_velocity_mps"] = v_vel
    checks["approach_velocity_from_force_fit_mps"] = v_fit
    v_in_est = Estimate.normal(float(v_in), math.sqrt(post[0, 0] + lag_in**2 * var_lag + float(law_in @ law_in)),
                               "velocity signal (lag-corrected) and force fit combined",
                               common=float(lag_in) * fit.lag_sigma, bounded=fit.lag_bounded)
    if fit.separated and fit.v_out is not None and not pulse.held:
        var_out = post[0, 0] + post[1, 1] - 2.0 * post[0, 1]
        v_out_est = Estimate.normal(float(v_in - dv), math.sqrt(max(var_out, 0.0) + (lag_in - lag_dv) ** 2 * var_lag
                                                            + float(np.sum((law_in - law_dv) ** 2))),
                                    "v⁻ less the fitted change of velocity (force impulse and thrust)",
                                    common=float(lag_in - lag_dv) * fit.lag_sigma, bounded=fit.lag_bounded)
        if v_in <= 0:  # the surface, still coming back, caught up with the tool (surface_relaxing)
            cor_est = Estimate.absent(f"v⁻ is {v_in:.4f} m/s: the surface, still coming back from the touch "
                                      "before, met a tool that was not approaching it; no CoR")
        else:
            e = dv / v_in - 1.0
            grad = np.array([-dv / v_in**2, 1.0 / v_in])
            var_e = (float(grad @ post @ grad) + float(grad @ (lag_in, lag_dv)) ** 2 * var_lag
                     + float(np.sum((law @ grad) ** 2)))
            cor_est = Estimate.normal(float(e), math.sqrt(max(var_e, 0.0)),
                                      "−v⁺/v⁻ at the fitted onset and separation: v⁻ from the velocity "
                                      "signal and the force fit, Δv from the force impulse and the thrust",
                                      common=float(grad @ (lag_in, lag_dv)) * fit.lag_sigma,
                                      bounded=fit.lag_bounded)
    checks["velocity_lag_s"] = vfit.lag
    if vfit.v_out is not None:
        checks["cor_velocity_level"] = -vfit.v_out / vfit.v_in
    return v_in_est, v_out_est, cor_est


@dataclass
class SurfaceEstimate:
    cor: Estimate  # apparent, over the flight
    cor_surface: Estimate
    k_contact: Estimate
    k_surface: Estimate
    k_surface_lower: float | None
    n_pulses: int


def _combine(estimates: list[Estimate], log: bool, method: str) -> Estimate:
    """Inverse-variance mean; the interval widened when the estimates disagree."""
    vals: list[float] = []
    sig: list[float] = []
    for e in estimates:
        s = e.sigma
        if e.value is None or s is None or s <= 0 or (log and e.value <= 0):
            continue
        if log:
            assert e.ci is not None  # a sigma comes from an interval
            lo, hi = e.ci
            vals.append(math.log(e.value))
            sig.append(max((math.log(hi) - math.log(max(lo, 1e-300))) / (2 * e.z95), 1e-6))
        else:
            vals.append(e.value)
            sig.append(s)
    if not vals:
        return Estimate.absent("no impact gave this estimate")
    v, sd = np.array(vals), np.array(sig)
    used = [e for e in estimates if e.value is not None and e.sigma and e.sigma > 0 and not (log and e.value <= 0)]
    common = np.array([e.common for e in used])
    bounded = all(e.bounded for e in used)  # one flight, one τ_a: all or none
    # Weighed by their own (independent) errors; the shared part is added back whole.
    own = np.sqrt(np.maximum(sd**2 - common**2, (0.05 * sd) ** 2))
    w = 1 / own**2
    mean = float(np.sum(w * v) / np.sum(w))
    se = float(math.sqrt(1 / np.sum(w)))
    if v.size > 1:
        chi2 = float(np.sum(w * (v - mean) ** 2) / (v.size - 1))
        se *= math.sqrt(max(chi2, 1.0))
    shared = float(np.sum(w * common) / np.sum(w))
    se = math.hypot(se, shared)
    if log:
        z = half_sigmas(se, shared, bounded)
        return Estimate(math.exp(mean), (math.exp(mean - z * se), math.exp(mean + z * se)), method,
                        common=shared, bounded=bounded, z95=z)
    return Estimate.normal(mean, se, method, common=shared, bounded=bounded)


def combine_surface(pulses: list[PulseEstimate], k_tool: float) -> SurfaceEstimate:
    used = [p for p in pulses if p.fit is not None]
    first = [p for p in used if p.pulse.samples >= MIN_SAMPLES] or used
    how = f"inverse-variance mean over {len(first)} pulse(s)"
    cor = _combine([p.cor for p in first], False, how)
    es = _combine([p.cor_surface for p in first], False, how)
    k = _combine([p.k_contact for p in first], True, how + " (in log K)")
    k_surf, lower = _surface_stiffness(k, k_tool)
    return SurfaceEstimate(cor, es, k, k_surf, lower, len(first))


@dataclass
class ContactMetrics:
    span: ContactSpan
    mean_force_n: float | None  # over the steady part: None when the force never became steady
    force_error_rms_n: float | None
    noise_floor_n: float
    time_to_steady_s: float | None  # from the onset of the impact that began the contact
    desired_force_n: float
    desired_from: str
    t_steady: float | None = None  # when the steady part begins (report time, s)
    t_unsteady: float | None = None  # ... and when it ends, the retreat's start

    @property
    def steady_duration_s(self) -> float:
        if self.t_steady is None or self.t_unsteady is None:
            return 0.0
        return max(self.t_unsteady - self.t_steady, 0.0)


def controller_desired_force(seg: Segmentation) -> tuple[float, str] | None:
    """`F_d` as the controller held it, where no vehicle file gives it. Its force loop
    holds the force it sees, the raw sample less its tare (the mean of the flight's
    first 0.1 s, physics.md §4), at `F_d` on average; our bias-corrected force is the
    true one, which sits off `F_d` by however far the sensor's bias has drifted from
    the tare. About the contact's own median that offset is lost: on the validation
    flights the steady-part RMS came out 28% off the truth's (median), 7% with this.
    The median of the seen force over the contacts' second halves, pooled (one `F_d` a
    flight); None when the log's first 0.1 s is not free flight, or there is no contact."""
    t = seg.t
    if not seg.contacts or t.size == 0:
        return None
    tare_window = t < t[0] + TARE_WINDOW_S
    if seg.pulses and seg.pulses[0].t_onset < t[0] + TARE_WINDOW_S:
        return None  # the tare would hold a touch
    tare = float(np.mean(seg.force[tare_window]))
    halves = []
    for span in seg.contacts:
        seen = seg.force[(t >= span.t_start) & (t <= span.t_end)] - tare
        halves.append(seen[seen.size // 2:])
    seen = np.concatenate(halves)
    if seen.size == 0:
        return None
    return float(np.median(seen)), ("median over the contacts' second halves of the force as the controller "
                                    "saw it (less its tare, the mean of the log's first 0.1 s)")


def contact_metrics(seg: Segmentation, span: ContactSpan, desired: tuple[float, str] | None) -> ContactMetrics:
    """The paper's contact figures on the measured (bias-corrected) force, against
    `desired` (`F_d` and where it came from). The mean and the error RMS cover the
    steady part only (physics.md §3): the impact's transient at the start of a contact,
    and the retreat's unloading at its end, are not force-tracking errors."""
    t, f = seg.t, seg.corrected
    sel = (t >= span.t_start) & (t <= span.t_end)
    fs, ts = f[sel], t[sel]
    if desired is None:
        half = fs[fs.size // 2:]
        f_d, how = float(np.median(half)), "median force of the contact's second half"
    else:
        f_d, how = desired
    onset = (seg.impacts[span.impact_index].pulses[0].t_onset if span.impact_index is not None
             else span.t_start)
    tol = max(0.05 * f_d, 3 * seg.noise_n)
    t_steady = None
    # The rule is tested on a 10 ms moving mean: on raw samples a 3σ band is left by
    # noise alone somewhere in most 0.2 s windows.
    n_avg = max(1, int(round(0.01 / max(float(np.median(np.diff(ts))) if ts.size > 1 else 0.01, 1e-6))))
    smooth = np.convolve(fs, np.ones(n_avg) / n_avg, mode="same") if fs.size >= n_avg else fs
    ok = np.abs(smooth - f_d) <= tol
    run_start = None
    for ti, flag in zip(ts, ok):
        if flag:
            run_start = ti if run_start is None else run_start
            if ti - run_start >= 0.2:
                t_steady = float(run_start)
                break
        else:
            run_start = None
    if t_steady is None:
        return ContactMetrics(span, None, None, seg.noise_n, None, f_d, how)
    # It ends where the force leaves the band for the last time: the retreat's unloading
    # (tens of ms from F_d down to F_off) is no more a tracking error than the impact.
    t_left = float(ts[np.nonzero(ok)[0][-1]])
    part = fs[(ts >= t_steady) & (ts <= t_left)]
    return ContactMetrics(span, float(np.mean(part)), float(np.sqrt(np.mean((part - f_d) ** 2))),
                          seg.noise_n, t_steady - onset, f_d, how, t_steady, t_left)
