"""Fly a scenario: the exact axes, the hybrid controller, sensors and ground truth.

The normal axis (toward the surface) has the operational-space inertia `Λ` and the
surface; the off-axis directions (x, altitude) are position-held with the vehicle's
mass. Each tick the controller reads the newest sample of each sensor whose log
time is not after the tick, the command and the disturbance are held over the tick,
and the motion is advanced exactly (dynamics.py). Sensor samples are exact evaluations
of the motion at their measurement time (log time minus the sensor's lag), plus
bias, drift, noise and an optional first-order low-pass on the continuous force (a
sensor's filter acts before it samples: core/sensor.py, exact at touches). An IMU,
where it has a rate, samples the body's acceleration along the normal, with noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.contact import damping, series_stiffness, zeta_from_cor
from ..core.control import HOVER, HybridController, operational_inertia, position_hold
from ..core.dynamics import JF, JO, N_STATE, ONE, A, AxisModel, D, Event, ExactAxis, Trajectory, U, V, Y
from ..core.sensor import cutoff_to_tau, lowpass_samples
from ..flight import STATE_NAMES, Flight, LogFormat, Signal, SourceInfo
from .scenario import ResolvedSurface, Scenario, resolve_surface
from .truth import ground_truth

NS = 1_000_000_000


class _Clock:
    """Sample times of one sensor: a fixed rate from a random phase, in ns."""

    def __init__(self, rate_hz: float, rng: np.random.Generator) -> None:
        self.period = NS / rate_hz
        self.phase = float(rng.uniform(0.0, self.period))
        self.n = 0

    def until(self, t_ns: int) -> np.ndarray:
        """Log times of the samples not yet taken, up to and including `t_ns`."""
        last = int(np.floor((t_ns - self.phase) / self.period))
        if last < self.n:
            return np.empty(0, dtype=np.int64)
        k = np.arange(self.n, last + 1)
        self.n = last + 1
        times = np.rint(self.phase + k * self.period).astype(np.int64)
        return times[times <= t_ns]


class _Recorder:
    def __init__(self) -> None:
        self.t: list[np.ndarray] = []
        self.v: list[np.ndarray] = []

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        if len(t):
            self.t.append(t)
            self.v.append(v)

    def signal(self, unit: str, selector: str, dtype: type = np.float64) -> Signal:
        t = np.concatenate(self.t) if self.t else np.empty(0, np.int64)
        v: np.ndarray = np.concatenate(self.v).astype(dtype) if self.v else np.empty(0, dtype)
        return Signal(t, v, unit, selector)


@dataclass
class SimResult:
    scenario: Scenario
    surface: ResolvedSurface
    flight: Flight
    truth: dict
    normal: Trajectory  # the exact motion along the normal, for checks


def _ou_step(d: float, dt: float, spec, rng: np.random.Generator) -> float:
    if spec.sigma_n == 0:
        return 0.0
    rho = np.exp(-dt / spec.tau_s)
    return float(d * rho + spec.sigma_n * np.sqrt(1.0 - rho * rho) * rng.standard_normal())


def simulate(scenario: Scenario) -> SimResult:
    """Fly the scenario; the same scenario (and seed) gives the same flight."""
    seeds = np.random.SeedSequence(scenario.flight.seed).spawn(10)  # (the first eight as they always were)
    r_surface, r_dist, r_force, r_vel, r_pos, r_clock, r_dist_off, r_init, r_sensor, r_imu = (
        np.random.default_rng(s) for s in seeds)
    veh, ctl, sen = scenario.vehicle.vehicle, scenario.vehicle.controller, scenario.sensors
    surface = resolve_surface(scenario.surface, r_surface)
    assert veh.mass_kg is not None  # a scenario always has one (scenario_from_dict)
    mass = float(veh.mass_kg)
    lam = operational_inertia(mass, veh.inertia_kg_m2, veh.arm_offset_m)
    k_t = series_stiffness(veh.tool_stiffness_n_per_m, surface.stiffness_n_per_m)
    zeta = zeta_from_cor(surface.cor_surface)
    c_t = damping(zeta, k_t, lam)
    wall = scenario.surface.distance_m

    dt = 1.0 / ctl.rate_hz
    dt_ns = int(round(NS / ctl.rate_hz))
    if abs(dt_ns - NS / ctl.rate_hz) > 1e-6:
        dt = dt_ns / NS
    normal = ExactAxis(AxisModel(lam, veh.drag_n_s_per_m, veh.actuator_lag_s, k_t, c_t, wall), dt)
    offaxis = [ExactAxis(AxisModel(mass, veh.drag_n_s_per_m, veh.actuator_lag_s), dt) for _ in range(2)]
    z_n = np.zeros(N_STATE)
    z_n[ONE] = 1.0
    z_off = [z_n.copy(), z_n.copy()]
    for z in z_off:
        z[Y] = float(r_init.normal(0.0, 0.01))

    controller = HybridController(ctl, lam)
    clocks = {name: _Clock(rate, r_clock) for name, rate in
              (("force", sen.force_rate_hz), ("velocity", sen.velocity_rate_hz),
               ("position", sen.position_rate_hz))}
    if sen.imu_rate_hz > 0:  # (after the others: their phases as they always were)
        clocks["imu"] = _Clock(sen.imu_rate_hz, r_clock)
    rec = {name: _Recorder() for name in ("force", "velocity", "position", "x", "z", "state", "command", "imu")}
    held: dict[str, float | None] = {"force": None, "velocity": None, "position": None,
                                     "vx": None, "vz": None, "x": None, "z": None}
    tau_lowpass = cutoff_to_tau(sen.force_lowpass_hz)
    filt: tuple[float, float] | None = None  # the low-pass's last (time, output)
    bias_walk = 0.0
    events: list[Event] = []
    commands: list[tuple[float, float, int]] = []
    d_n, d_off = 0.0, [0.0, 0.0]
    off_traj = [ax.trajectory for ax in offaxis]
    max_ticks = int(scenario.flight.max_duration_s * ctl.rate_hz)
    done_since: float | None = None
    truncated = True

    for k in range(max_ticks + 1):
        t_ns = k * dt_ns
        t = t_ns / NS
        state, u = controller.tick(t, held["force"], held["velocity"], held["position"])
        limit = ctl.max_force_n
        u_off = [position_hold(ctl.hold_kp, ctl.hold_kd, 0.0, held[p], held[v], limit)
                 for p, v in (("x", "vx"), ("z", "vz"))]
        rec["state"].add(np.array([t_ns]), np.array([state]))
        rec["command"].add(np.array([t_ns]), np.array([u]))
        commands.append((t, u, state))

        finished = controller.mission_done and state == HOVER
        done_since = (done_since if done_since is not None else t) if finished else None
        if done_since is not None and t - done_since >= scenario.flight.end_hover_s - 1e-9:
            truncated = False
            break
        if k == max_ticks:
            break

        d_n = _ou_step(d_n, dt, scenario.disturbance, r_dist)
        z_n[U], z_n[D] = u, d_n
        z_n, ev = normal.advance(t, z_n)
        events.extend(ev)
        for i in range(2):
            d_off[i] = _ou_step(d_off[i], dt, scenario.disturbance, r_dist_off)
            z_off[i][U], z_off[i][D] = u_off[i], d_off[i]
            z_off[i], _ = offaxis[i].advance(t, z_off[i])

        t_end = t_ns + dt_ns
        # Force sensor.
        ft = clocks["force"].until(t_end)
        if ft.size:
            tp = _physical(ft, sen.force_lag_s)
            if tau_lowpass > 0:  # the sensor filters the continuous force (core/sensor.py)
                if filt is None:
                    filt = (float(tp[0]), float(normal.trajectory.force_at(tp[:1])[0]))
                breaks = [e.t for e in events[-8:] if e.t > filt[0]]  # touches (steps) and separations (kinks)
                raw = lowpass_samples(tp, filt[0], filt[1], normal.trajectory.force_at, tau_lowpass,
                                      substeps=8, breaks=breaks)
                filt = (float(tp[-1]), float(raw[-1]))
            else:
                raw = normal.trajectory.force_at(tp)
            tf = ft / NS
            raw = (raw + sen.force_bias_n + sen.force_drift_n_per_s * tf
                   + sen.force_noise_n * r_force.standard_normal(ft.size))
            if sen.force_bias_walk_n > 0:  # the bias wanders (temperature, creep)
                steps = sen.force_bias_walk_n * np.sqrt(1.0 / sen.force_rate_hz) * r_sensor.standard_normal(ft.size)
                walk = bias_walk + np.cumsum(steps)
                bias_walk = float(walk[-1])
                raw = raw + walk
            if sen.force_quantum_n > 0:
                raw = np.round(raw / sen.force_quantum_n) * sen.force_quantum_n
            if sen.force_drop_fraction > 0:  # messages lost on the way: never seen, never logged
                kept = r_sensor.random(ft.size) >= sen.force_drop_fraction
                ft, tf, raw = ft[kept], tf[kept], raw[kept]
            for ti, fi in zip(tf, raw):
                controller.add_force_sample(float(ti), float(fi))
            # A reversed sign is the log's convention: the controller reads compression positive.
            rec["force"].add(ft, sen.force_sign * raw)
            if raw.size:
                held["force"] = float(raw[-1])
        # State estimator: velocities (normal logged; off-axis used by the hold).
        vt = clocks["velocity"].until(t_end)
        if vt.size:
            tp = _physical(vt, sen.velocity_lag_s)
            noise = sen.velocity_noise_mps * r_vel.standard_normal((3, vt.size))
            v_n = normal.trajectory.state_at(tp)[0][:, V] + noise[0]
            rec["velocity"].add(vt, v_n)
            held["velocity"] = float(v_n[-1])
            held["vx"] = float(off_traj[0].state_at(tp[-1:])[0][0, V] + noise[1, -1])
            held["vz"] = float(off_traj[1].state_at(tp[-1:])[0][0, V] + noise[2, -1])
        pt = clocks["position"].until(t_end)
        if pt.size:
            tp = _physical(pt, sen.velocity_lag_s)
            noise = sen.position_noise_m * r_pos.standard_normal((3, pt.size))
            y = normal.trajectory.state_at(tp)[0][:, Y] + noise[0]
            x = off_traj[0].state_at(tp)[0][:, Y] + noise[1]
            zz = off_traj[1].state_at(tp)[0][:, Y] + noise[2]
            rec["position"].add(pt, y)
            rec["x"].add(pt, x)
            rec["z"].add(pt, zz + scenario.flight.altitude_m)
            held["position"], held["x"], held["z"] = float(y[-1]), float(x[-1]), float(zz[-1])
        if "imu" in clocks and (it := clocks["imu"].until(t_end)).size:
            # the body's acceleration along the normal, (a + d − b·v − F)/Λ, at the sample (no lag)
            tp = it / NS
            z = normal.trajectory.state_at(tp)[0]
            acc = (z[:, A] + z[:, D] - veh.drag_n_s_per_m * z[:, V] - normal.trajectory.force_at(tp)) / lam
            rec["imu"].add(it, acc + sen.imu_noise_mps2 * r_imu.standard_normal(it.size))

    t_last = t_ns / NS
    signals = {
        "force": rec["force"].signal("N", "force_n"),
        "velocity": rec["velocity"].signal("m/s", "velocity_mps"),
        "position": rec["position"].signal("m", "position_m"),
        "x": rec["x"].signal("m", "x_m"),
        "z": rec["z"].signal("m", "z_m"),
        "state": rec["state"].signal("", "state", np.uint8),
        "command": rec["command"].signal("N", "force_cmd_n"),
    }
    if "imu" in clocks:
        signals["imu"] = rec["imu"].signal("m/s^2", "imu_mps2")
    if sen.velocity_world:  # the world frame is the level body's (the pose's orientation is the identity)
        signals["velocity_world"] = rec["velocity"].signal("m/s", "velocity_world_mps")
    source = SourceInfo(path="(simulated)", format=LogFormat.SIM, start_time_ns=None, duration_s=t_last)
    if truncated:
        source.warnings.append(f"flight stopped at max_duration_s={scenario.flight.max_duration_s:g}")
    flight = Flight(source, signals)
    truth = ground_truth(scenario, surface, lam=lam, k_contact=k_t, zeta=zeta, c_contact=c_t,
                         trajectory=normal.trajectory, events=events, commands=commands,
                         t_end=t_last, truncated=truncated)
    return SimResult(scenario, surface, flight, truth, normal.trajectory)


def _physical(log_ns: np.ndarray, lag_s: float) -> np.ndarray:
    """Measurement times (s) of samples logged at `log_ns`, never before the start."""
    return np.maximum(log_ns / NS - lag_s, 0.0)


__all__ = ["simulate", "SimResult", "STATE_NAMES", "A", "JF", "JO"]
