"""Estimates per impact and per flight (physics.md §3): each with an interval and a method.

Pure numerics on a Flight and its Segmentation. Per pulse, the whole-pulse fit
(pulse_fit.py: `K_t`, `e_s`, the separation and the impulse), refitted with v⁻ held to
the velocity's level where the two disagree; the velocity fit (velocity_fit.py), whose
v⁻ updates the pulse fit's (v⁻, Δv) together for the **apparent CoR** `−v⁺/v⁻ = Δv/v⁻ −
1` (the force impulse carries the change of velocity far more precisely than the
velocity signal); cross-checks: the velocity-only ratio (lag-corrected),
impulse–momentum `(J − A)/(m·v⁻) − 1`, the fit's own CoR, `K_t` from duration and from
peak force. Per flight, the pulses' inverse-variance mean with the shared part of
their errors added back whole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.contact import cor_from_zeta, damping, free_collision, surface_stiffness
from ..flight import Flight, Signal
from .pulse_fit import (
    HELD_FIT_WINDOW_S,
    OVERDAMPED_ZETA,
    ZETA_BOUNDS,
    Alternative,
    PulseFit,
    Thrust,
    VehicleModel,
    deformation_left,
    fit_pulse,
    impact_exit,
    impact_switch,
    impact_window,
    with_alternative,
)
from .segment import Pulse, Segmentation
from .uncertainty import Estimate, half_sigmas
from .velocity_fit import (
    THRUST_BEFORE_S,
    THRUST_SETTLED_LAGS,
    VELOCITY_LAGS,
    VelocityFit,
    VelocityLag,
    fit_velocity,
    imu_push_before,
    line_at,
    thrust_before,
)

MIN_SAMPLES = 8  # fewer force samples a pulse and the estimates degrade (see README)
AFTER_TOUCH_S = 0.5  # a pulse this soon after another's end may begin under the controller's push
CHI2_95_ONE = 3.84  # χ²(1) at 95%: one more parameter must earn its place


def _chi2(fit: PulseFit, sigma: float) -> float:
    return fit.n * (fit.rms_n / max(sigma, 1e-3)) ** 2


# A pulse fit's residual this many times the noise floor, and this part of its peak: no
# estimate (`_rejected_fit`). On the drawn sweep 3 of 858 fits (two of them 50% and 50
# times off); the validation's worst is 2.1 times (a note from 2 times says the
# estimates are doubtful).
MISFIT_NOISE_FACTOR = 10.0
MISFIT_PEAK_FRACTION = 0.01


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
        switch = impact_switch(t, f, pulse, vm)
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
    return line_at(tv[sel], vel.values[sel], t_onset) if int(sel.sum()) >= 3 else None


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
            after = line_at(vel.t[after_sel] - lag, vel.values[after_sel], t_sep)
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
    left = fit.k_contact * deformation_left(fit.k_contact, c, fit.t0, relaxing)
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
        logged = impact_exit(flight.get("state"), pulse.t_onset, 1.0 / vm.controller_rate)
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
        switch = impact_switch(t, seg.force - before.baseline_n, before, vm)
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
