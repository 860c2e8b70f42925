"""A whole outing: long hovers with a few simulated approach blocks between them, and
the force sensor a long log really has.

One approach flight is `simulate`'s exact motion; an outing places several of them in
minutes of hover and adds what only shows over a long log: a bias that walks at random
(a strain gauge's), drifts and steps with temperature; noise low-passed by the sensor
(neighbouring samples alike) with the propellers' vibration on top. The hover itself
wanders slowly (velocity), and the logged state says `hover` all through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..flight import Flight, LogFormat, Signal, SourceInfo
from .flight import SimResult, V, simulate
from .scenario import scenario_from_dict

NS = 1_000_000_000
MATERIALS = ("wood", "cardboard", "drywall", "concrete", "foam")


@dataclass(frozen=True)
class OutingSpec:
    minutes: float = 30.0
    blocks: int = 5  # approach blocks, each of `approaches` impacts
    approaches: int = 2
    seed: int = 11
    force_rate_hz: float = 1000.0
    velocity_rate_hz: float = 200.0
    state_rate_hz: float = 50.0
    noise_n: float = 0.06  # white noise before the sensor's low-pass
    lowpass_hz: float = 250.0
    vibration_n: float = 0.03  # amplitude of the propellers' line
    vibration_hz: float = 87.0
    bias_n: float = 0.3
    drift_n_per_s: float = 1.5e-4
    walk_n_per_sqrt_s: float = 0.015
    temperature_steps: int = 3  # smooth bias steps of 0.2–0.5 N over 3–10 s


@dataclass
class Outing:
    flight: Flight
    truth: dict
    blocks: list[tuple[float, SimResult]]  # (start s, the block's simulation)


def _ou(n: int, dt: float, sigma: float, tau: float, rng: np.random.Generator) -> np.ndarray:
    """A stationary Ornstein–Uhlenbeck process, exactly discretised."""
    from scipy.signal import lfilter

    a = np.exp(-dt / tau)
    return lfilter([sigma * np.sqrt(1 - a * a)], [1, -a], rng.standard_normal(n))


def force_bias(t: np.ndarray, spec: OutingSpec, rng: np.random.Generator) -> np.ndarray:
    """Offset, slow drift, a random walk and smooth temperature steps."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    walk = np.cumsum(rng.standard_normal(t.size)) * spec.walk_n_per_sqrt_s * np.sqrt(dt)
    steps = np.zeros_like(t)
    n = spec.temperature_steps
    for when, size, width in zip(rng.uniform(0.1, 0.9, n) * t[-1], rng.choice([-1, 1], n) * rng.uniform(0.2, 0.5, n),
                                 rng.uniform(3.0, 10.0, n)):
        steps += size * 0.5 * (1.0 + np.tanh((t - when) / (2.0 * width)))  # a logistic, without overflow
    return spec.bias_n + spec.drift_n_per_s * t + walk + steps


def _blocks(spec: OutingSpec, duration: float, rng: np.random.Generator) -> list[tuple[float, SimResult]]:
    out = []
    for k in range(spec.blocks):
        scenario = scenario_from_dict({
            "surface": {"material": MATERIALS[k % len(MATERIALS)]},
            "flight": {"seed": spec.seed * 100 + k, "end_hover_s": 0.5},
            "controller": {"approaches": spec.approaches, "hover_between_s": 2.0},
            "sensors": {"force_noise_n": 0.0, "force_bias_n": 0.0, "force_rate_hz": spec.force_rate_hz,
                        "velocity_rate_hz": spec.velocity_rate_hz},
        })
        start = round((k + 0.3 + 0.4 * rng.uniform()) * duration / spec.blocks, 3)
        out.append((start, simulate(scenario)))
    return out


def _inside(t: np.ndarray, blocks: list[tuple[float, SimResult]]):
    for start, res in blocks:
        lo, hi = np.searchsorted(t, [start, start + res.truth["duration_s"]])
        yield start, res, np.arange(lo, hi)


def simulate_outing(spec: OutingSpec) -> Outing:
    """The outing's force, velocity (the normal, body frame), acceleration and state."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(spec.seed)
    duration = spec.minutes * 60.0
    blocks = _blocks(spec, duration, rng)

    def grid(rate: float) -> np.ndarray:
        return np.arange(int(duration * rate)) / rate

    t = grid(spec.force_rate_hz)
    contact = np.zeros_like(t)
    for start, res, idx in _inside(t, blocks):
        contact[idx] = res.normal.force_at(t[idx] - start)
    a = 1.0 - np.exp(-2 * np.pi * spec.lowpass_hz / spec.force_rate_hz) if spec.lowpass_hz > 0 else 1.0
    noise = lfilter([a], [1, a - 1], rng.standard_normal(t.size)) * spec.noise_n
    vibration = spec.vibration_n * np.sin(2 * np.pi * spec.vibration_hz * t + rng.uniform(0, 2 * np.pi))
    force = contact + noise + vibration + force_bias(t, spec, rng)

    tv = grid(spec.velocity_rate_hz)
    dt_v = 1.0 / spec.velocity_rate_hz
    v = _ou(tv.size, dt_v, 0.01, 2.0, rng)
    for start, res, idx in _inside(tv, blocks):
        v[idx] = res.normal.state_at(np.maximum(tv[idx] - start - 0.010, 0.0))[0][:, V]
    acc = np.gradient(v, tv) if tv.size > 1 else np.zeros_like(v)
    velocity = v + 0.004 * rng.standard_normal(tv.size)

    ts = grid(spec.state_rate_hz)
    code = np.zeros(ts.size, dtype=np.uint8)
    for start, res, idx in _inside(ts, blocks):
        st = res.flight.signals["state"]
        k = np.clip(np.searchsorted(st.t, ts[idx] - start, side="right") - 1, 0, len(st) - 1)
        code[idx] = st.values[k]

    def ns(times: np.ndarray) -> np.ndarray:
        return np.rint(times * NS).astype(np.int64)

    signals = {
        "force": Signal(ns(t), force, "N", "force_n"),
        "velocity": Signal(ns(tv), velocity, "m/s", "velocity_mps"),
        "imu": Signal(ns(tv), acc + 0.05 * rng.standard_normal(tv.size), "m/s^2", "accel_mps2"),
        "state": Signal(ns(ts), code, "", "state"),
    }
    impacts = [{"t_onset": start + imp["t_onset"], "material": res.surface.material, "block": k}
                for k, (start, res) in enumerate(blocks) for imp in res.truth["impacts"]]
    pulses = [{"t_onset": start + p["t_onset"], "t_separation": start + p["t_separation"]}
              for start, res in blocks for p in res.truth["pulses"]]
    truth = {"duration_s": duration, "impacts": impacts, "pulses": pulses, "contacts": []}
    source = SourceInfo("(simulated outing)", LogFormat.SIM, None, duration)
    return Outing(Flight(source, signals), truth, blocks)


__all__ = ["Outing", "OutingSpec", "force_bias", "simulate_outing"]
