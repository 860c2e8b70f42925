"""One flight, analysed: segmentation, estimates per pulse, surface, contacts.

The plain values the reports are made from; no I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ..config.materials import Material
from ..config.params import Vehicle
from ..core.control import operational_inertia
from ..defaults import BOUNCE_GAP_S
from ..flight import Flight, Signal
from ..parallel import fork_map
from .actuator import CommandOffset, LagEstimate, actuator_lag_from_log, combined_lag, command_offset
from .classify import Classification, classify
from .contact_metrics import ContactMetrics, contact_metrics, controller_desired_force
from .estimate import (
    MIN_SAMPLES,
    NUMERIC_ERRORS,
    PulseEstimate,
    SurfaceEstimate,
    combine_surface,
    estimate_pulse,
    failed_estimate,
    surface_relaxing,
)
from .imu import seen_thrust
from .pulse_fit import ACTUATOR_LAG_SIGMA_LN, ACTUATOR_LAG_SIGMA_LN_FILE, FORCE_GAIN_SIGMA_FILE, VehicleModel
from .segment import Segmentation, SegmentParams, segment
from .uncertainty import Estimate
from .velocity_fit import VelocityLag, pooled_velocity_lag


@dataclass
class Analysis:
    flight: Flight
    vehicle: Vehicle
    model: VehicleModel
    segmentation: Segmentation
    pulses: list[PulseEstimate]
    impacts: list[list[PulseEstimate]]  # each impact: its first pulse, then its bounces
    surface: SurfaceEstimate
    classification: Classification
    contacts: list[ContactMetrics]
    warnings: list[str] = field(default_factory=list)
    actuator_lag: LagEstimate | None = None  # τ_a as the log tells it (the model holds the combined)
    command_offset: CommandOffset | None = None  # a command on its own clock: its offset from the force's


def vehicle_model(vehicle: Vehicle, from_file: bool = True) -> VehicleModel:
    """The vehicle as the fits see it. An actuator lag from the user's vehicle file is
    trusted to ±15%, the default's only to physics.md's range; the contact law's F_d
    and gains and the approach law's K_pv from the file to ±15%, the defaults' to ±100%. Each only where the file
    sets it: a file of the mass and the tool spring leaves the rest the defaults'."""
    v = vehicle.vehicle
    if v.mass_kg is None:
        raise ValueError("the vehicle has no mass")  # the pipeline asks for one before analysing
    lam = operational_inertia(float(v.mass_kg), v.inertia_kg_m2, v.arm_offset_m)
    c = vehicle.controller

    def spread(key: str) -> float:  # the relative σ of a law's value
        return FORCE_GAIN_SIGMA_FILE if from_file and vehicle.gives(f"controller.{key}") else 1.0

    lag_given = from_file and vehicle.gives("vehicle.actuator_lag_s")
    return VehicleModel(lam, v.tool_stiffness_n_per_m, v.drag_n_s_per_m, v.actuator_lag_s, c.max_force_n,
                        force_on=c.force_on_n, controller_rate=c.rate_hz, impact_window=c.impact_window_s,
                        velocity_gain=c.kp_velocity, velocity_gain_sigma=spread("kp_velocity") * c.kp_velocity,
                        velocity_gain_d=c.kd_velocity, velocity_derivative_filter=c.derivative_filter_s,
                        approach_velocity=c.approach_velocity_mps, retreat_velocity=c.retreat_velocity_mps,
                        reference_velocity_sigma=max(spread("approach_velocity_mps"), spread("retreat_velocity_mps")),
                        force_off=c.force_off_n, contact_time=c.contact_time_s,
                        desired_force=c.desired_force_n,
                        desired_force_sigma=spread("desired_force_n") * c.desired_force_n,
                        force_gains=(c.kp_force, c.ki_force),
                        force_gains_sigma=(spread("kp_force") * c.kp_force, spread("ki_force") * c.ki_force),
                        actuator_lag_sigma=ACTUATOR_LAG_SIGMA_LN_FILE if lag_given else ACTUATOR_LAG_SIGMA_LN)


def _estimate(shared: tuple[Flight, Segmentation, VehicleModel, VelocityLag | None, list[PulseEstimate] | None],
              index: int) -> PulseEstimate:
    """One pulse's estimates; a failure anywhere in them fails that pulse alone. Again
    (at the log's velocity and actuator lags, or with the surface still relaxing from
    the touch before), its fit started from the first pass's."""
    flight, seg, model, lag, first = shared
    try:
        warm = first[index].fit if first is not None else None
        relaxing = surface_relaxing(first, index, model.mass, seg.noise_n) if first is not None else None
        return estimate_pulse(flight, seg, index, model, lag, warm=warm, relaxing=relaxing)
    except NUMERIC_ERRORS as exc:
        return failed_estimate(seg.pulses[index], f"its estimation failed ({type(exc).__name__}: {exc})")


def estimate_pulses(flight: Flight, seg: Segmentation, model: VehicleModel
                    ) -> tuple[list[PulseEstimate], VehicleModel, LagEstimate | None]:
    """Every pulse's estimates, and the model they were made with. The fits are
    independent, so where they take long (the first pulse's time forecasts it) they run
    in worker processes; the results are the same as one by one.

    Then the log's own lags: the velocity estimator's, pooled over the pulses, and,
    with a command logged, the actuator's from the whole flight (analysis/actuator.py),
    with which every pulse is fitted again; without one, the pulses whose push before
    the touch was read off the velocity are fitted again at the velocity's pooled lag.
    A pulse that began while the surface was still coming back from the touch before is
    fitted again with it, in order (a chain of quick touches on a soft surface each from
    the one before), and so in that pass."""
    indices = list(range(len(seg.pulses)))
    done = fork_map(_estimate, indices, (flight, seg, model, None, None), 2, probe=True)
    for index in indices:  # in order: a touch's relaxation comes from the one before, as fitted again
        if surface_relaxing(done, index, model.mass, seg.noise_n) is not None:
            done[index] = _estimate((flight, seg, model, None, done), index)
    lag = pooled_velocity_lag(e.velocity_fit for e in done)
    measured = None
    if lag is not None:
        try:
            measured = actuator_lag_from_log(flight.thrust_command(), flight.get("velocity"), seg, model, lag.lag)
        except NUMERIC_ERRORS:
            measured = None  # the vehicle's lag stands
    if measured is not None and lag is not None:
        tau, sigma = combined_lag(model.actuator_lag, model.actuator_lag_sigma, measured)
        model = replace(model, actuator_lag=tau, actuator_lag_sigma=sigma)
        done = fork_map(_estimate, indices, (flight, seg, model, lag, done), 2, probe=True)
    elif lag is not None:  # again with the log's velocity lag; the pulse fits are kept ...
        for index, first in enumerate(done):
            try:
                if first.fit is not None and first.fit.a0_prior is not None:
                    # ... but where the push before the touch was held to the velocity's
                    # slope, read at the pulse's own lag: a touch soon after another has
                    # too few velocity samples to place it (sweep flight 235: 0 ms for
                    # 17, and the bounce before read as a push of 8 N for 3)
                    done[index] = estimate_pulse(flight, seg, index, model, lag, warm=first.fit,
                                                 relaxing=surface_relaxing(done, index, model.mass, seg.noise_n))
                elif first.velocity_fit is not None:
                    done[index] = estimate_pulse(flight, seg, index, model, lag, first)
            except NUMERIC_ERRORS:
                pass  # the first estimate stands
    for pulse, est in zip(seg.pulses, done):
        est.pulse = pulse  # the segmentation's own object, not a worker's copy
    return done, model, measured


def on_force_clock(flight: Flight, seg: Segmentation, model: VehicleModel
                   ) -> tuple[Flight, CommandOffset | None, str | None]:
    """The flight with a command whose times are not the force's (io: `own_clock`) moved
    onto the force's clock by its offset measured at the impacts (where one shows); else
    as it was. The offset where measured, and the warning that says what was done."""
    command = flight.get("command")
    if command is None or "command" not in flight.source.own_clock:
        return flight, None, None
    offset = command_offset(command, seg, model)
    if offset is None:
        return flight, None, (f"{command.selector}: no stamps on the force's clock, and no step at an impact "
                              "tells its offset: its receive times were taken as the force's clock")
    if offset.offset_s == 0.0:
        return flight, offset, None
    moved = Signal(command.t_ns - round(offset.offset_s * 1e9), command.values, command.unit, command.selector)
    return replace(flight, signals={**flight.signals, "command": moved}), offset, (
        f"{command.selector}: no stamps on the force's clock; its times were {offset.offset_s * 1e3:+.1f} ± "
        f"{offset.sigma_s * 1e3:.1f} ms off the force's (its steps at {offset.impacts} impact(s), a controller "
        "tick after the force passed F_on), and were moved onto it")


def analyze_flight(flight: Flight, vehicle: Vehicle, library: dict[str, Material],
                   bounce_gap_s: float = BOUNCE_GAP_S, force_sign: float | None = None,
                   vehicle_from_file: bool = True) -> Analysis:
    flight = flight.checked()
    c = vehicle.controller
    params = SegmentParams(bounce_gap_s=bounce_gap_s, force_off_n=c.force_off_n, loss_time_s=c.loss_time_s,
                           impact_window_s=c.impact_window_s)
    seg = segment(flight, params, sign=force_sign)
    warnings = list(flight.source.warnings) + list(seg.warnings)
    model = vehicle_model(vehicle, vehicle_from_file)
    flight, moved, note = on_force_clock(flight, seg, model)
    if note is not None:
        warnings.append(note)
    if flight.thrust_command() is None:  # the IMU's push stands in for a command where the force is off
        push, note = seen_thrust(flight.get("imu"), flight.get("velocity"), seg, model.mass, model.drag)
        model = replace(model, imu_push=push)
        if note is not None:
            warnings.append(note)
    pulses, model, measured_lag = estimate_pulses(flight, seg, model)
    for p in pulses:
        warnings += p.notes
    # Joined by the pulse's place in the force (its samples), not by object identity:
    # the estimates come back from worker processes.
    by_pulse = {(p.pulse.i0, p.pulse.i1): p for p in pulses}
    impacts = [[by_pulse[(q.i0, q.i1)] for q in imp.pulses] for imp in seg.impacts]
    for imp in impacts:
        first = imp[0]
        if len(imp) > 1 and imp[-1].pulse.held and first.cor.value is not None:
            # Bounces that settle into contact: the impact has no rebound (physics.md §3),
            # whatever its first touch alone gave.
            first.cor = Estimate.absent(
                f"the impact ended in contact after {len(imp) - 1} bounce(s): no rebound "
                f"(its first touch alone gave −v⁺/v⁻ = {first.cor.value:.3f})")
    if not impacts:
        warnings.append("no impact was found in the log")
    if flight.get("velocity") is None:
        warnings.append("no velocity signal: no CoR, approach or rebound velocity")
    if flight.thrust_command() is None and pulses:
        warnings.append("no controller command logged: the thrust during each impact was fitted as a lagged "
                        "step when the controller saw the force pass F_on, held through its impact window; "
                        "a pulse longer than that window is fitted less well"
                        + ("; after a bounce, the push the IMU saw (m·a + b·v where the force is off) held the "
                           "fitted thrust" if model.imu_push is not None else ""))
    few = [p for p in pulses if p.pulse.samples < MIN_SAMPLES]
    if few and len(few) == len(pulses):
        warnings.append(f"every pulse has fewer than {MIN_SAMPLES} force samples: the surface estimate "
                        "rests on them all the same")
    surface = combine_surface(pulses, model.tool_stiffness)
    classification = classify(surface, library)
    # F_d from the file only where it sets it (else the defaults' 2 N, which is no one's)
    desired = ((c.desired_force_n, "the vehicle file's desired_force_n")
               if vehicle_from_file and vehicle.gives("controller.desired_force_n") else controller_desired_force(seg))
    contacts = [contact_metrics(seg, span, desired) for span in seg.contacts]
    for cm in contacts:
        if cm.force_error_rms_n is None:
            warnings.append(f"contact at {cm.span.t_start:.2f} s: the force never became steady "
                            f"(within max(5% of F_d, 3σ) of {cm.desired_force_n:.2f} N for 0.2 s): no mean force "
                            "or force error")
        elif cm.force_error_rms_n < 2 * cm.noise_floor_n:
            warnings.append(f"contact at {cm.span.t_start:.2f} s: the force error ({cm.force_error_rms_n:.3f} N RMS) "
                            f"is within twice the sensor's noise floor ({cm.noise_floor_n:.3f} N)")
    return Analysis(flight, vehicle, model, seg, pulses, impacts, surface, classification, contacts, warnings,
                    measured_lag, moved)
