"""The three-stage hybrid controller (physics.md §4), shared by the simulator and
the replay, and the operational-space inertia `Λ` it uses. Pure numerics.

Discrete-time rules, which a tick-for-tick replay must follow:

- The controller runs at `rate_hz`; tick `k` is at `t_k`, `Δt = 1/rate_hz`.
- At a tick it reads the newest sample of each sensor whose (log) time is not after
  `t_k`, held until the next one arrives. Before the first velocity sample arrives it
  outputs `u = 0` and stays in `hover`.
- The force is the raw sample minus the tare: the mean of all force samples with
  `t < tare_window_s` (0.1 s) from the flight's start, and 0 before `t_k` reaches
  the window's end. Every force sample is given to `add_force_sample`, in order.
- Transitions come first, at most one per tick, then the output of the state the
  controller is now in, clipped to `±max_force_n`. Elapsed times compare with a
  1 ns tolerance, so a 30 ms window at 500 Hz ends on the 15th tick.
- A threshold is crossed when `F > force_on_n` (approach → impact) or `F <
  force_off_n` (contact: the loss timer starts on the first such tick and resets on a
  tick with `F ≥ force_off_n`; impact: tested once the window has passed).
- `approach`/`retreat`: `err = v_ref − v`; on entering, `e_f = err` and the
  derivative is 0; otherwise `e_f ← e_f + α·(err − e_f)`, `α = Δt/(τ_d + Δt)`, and
  `u = K_pv·err + K_dv·(e_f,k − e_f,k−1)/Δt`.
- `impact`: `u = k_vf·Λ·(1+ê)·v⁻/T_imp`, `v⁻` the velocity read on the entering tick.
- `contact`: `I` restarts at 0 on entering; each tick `I ← I + (F_d − F)·Δt` and
  `u = F_d + K_pf·(F_d − F) + K_if·I`.
- `hover`: `u = K_pp·(y_hold − y) − K_dp·v`, `y_hold` the first position read in
  the state. After `hover_time_s` (first) or `hover_between_s` (later) → `approach`
  while approaches are left. `retreat` → `hover` once `y ≤ y_touch − clearance_m`,
  `y_touch` the position read when the approach first touched; with no position
  read, at the first tick after a time the log gives (`cleared`: a replay's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config.params import ControllerParams
from ..flight import ControllerState

HOVER, APPROACH, IMPACT, CONTACT, RETREAT = (ControllerState.HOVER, ControllerState.APPROACH, ControllerState.IMPACT,
                                             ControllerState.CONTACT, ControllerState.RETREAT)
TARE_WINDOW_S = 0.1
_EPS = 1e-9


def operational_inertia(
    mass: float,
    inertia: tuple[float, float, float] | np.ndarray,
    arm_offset: tuple[float, float, float] | np.ndarray,
    normal: tuple[float, float, float] = (0.0, 1.0, 0.0),
) -> float:
    """`Λ` along the normal: `1/(nᵀ J A⁻¹ Jᵀ n)` with `J = [I, −[r]×]`.

    For a tool tip at `r` from the centre of mass this is
    `1/(1/M + (r×n)ᵀ I⁻¹ (r×n))`, which is `M` when the normal passes through the
    centre of mass.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    rxn = np.cross(np.asarray(arm_offset, dtype=float), n)
    inv = 1.0 / mass + float(rxn @ (rxn / np.asarray(inertia, dtype=float)))
    return 1.0 / inv


@dataclass
class _Memory:
    state: int = HOVER
    t_enter: float = 0.0
    hovers_done: int = 0  # completed hover phases (the first is hover_time_s long)
    approaches_started: int = 0
    hits: int = 0
    v_impact: float = 0.0
    y_hold: float | None = None
    y_touch: float | None = None
    e_f: float = 0.0
    fresh: bool = True  # first tick in the state
    integral: float = 0.0
    t_below: float | None = None


class HybridController:
    """One normal axis of the hybrid force/motion controller; see the module doc."""

    def __init__(self, params: ControllerParams, inertia_normal: float, plan: list[float] | None = None,
                 cleared: list[float] | None = None) -> None:
        self.p = params
        self.plan = plan  # leave hover at the first tick after each of these times (s); None: the mission
        self.cleared = cleared or []  # without a position: leave retreat at the first tick after one of these
        self.inertia_normal = inertia_normal
        self.dt = 1.0 / params.rate_hz
        self.alpha = self.dt / (params.derivative_filter_s + self.dt)
        self._m = _Memory()
        self._tare_sum = 0.0
        self._tare_n = 0

    @property
    def state(self) -> int:
        return self._m.state

    @property
    def mission_done(self) -> bool:
        """Every approach flown and back in hover."""
        return self._m.approaches_started >= self.p.approaches and self._m.state == HOVER

    def add_force_sample(self, t: float, value: float) -> None:
        """Every force sample, in time order (only the tare window's are kept)."""
        if t < TARE_WINDOW_S:
            self._tare_sum += value
            self._tare_n += 1

    def tare(self, t: float) -> float:
        if t + _EPS < TARE_WINDOW_S or self._tare_n == 0:
            return 0.0
        return self._tare_sum / self._tare_n

    def _enter(self, state: int, t: float) -> None:
        m = self._m
        if m.state == HOVER and state != HOVER:
            m.hovers_done += 1
        m.state, m.t_enter, m.fresh = state, t, True
        m.t_below = None
        if state == HOVER:
            m.y_hold = None

    def _transition(self, t: float, f: float, v: float, y: float | None) -> None:
        p, m = self.p, self._m
        elapsed = t - m.t_enter + _EPS
        if m.state == HOVER:
            if self.plan is not None:
                go = m.approaches_started < len(self.plan) and t > self.plan[m.approaches_started]
            else:
                wait = p.hover_time_s if m.hovers_done == 0 else p.hover_between_s
                go = elapsed >= wait and m.approaches_started < p.approaches
            if go:
                m.approaches_started += 1
                m.hits = 0
                m.y_touch = None
                self._enter(APPROACH, t)
        elif m.state == APPROACH:
            if f > p.force_on_n:
                m.hits += 1
                m.v_impact = v
                if m.y_touch is None:
                    m.y_touch = y
                self._enter(IMPACT, t)
        elif m.state == IMPACT:
            if elapsed >= p.impact_window_s:
                if f > p.force_off_n:
                    self._enter(CONTACT, t)
                else:
                    self._enter(APPROACH if m.hits < p.hits_per_approach else RETREAT, t)
        elif m.state == CONTACT:
            if f < p.force_off_n:
                if m.t_below is None:
                    m.t_below = t
            else:
                m.t_below = None
            if m.t_below is not None and t - m.t_below + _EPS >= p.loss_time_s:
                self._enter(APPROACH if m.hits < p.hits_per_approach else RETREAT, t)
            elif elapsed >= p.contact_time_s:
                self._enter(RETREAT, t)
        elif m.state == RETREAT:
            if y is not None and m.y_touch is not None and y <= m.y_touch - p.clearance_m:
                self._enter(HOVER, t)
            elif y is None and any(m.t_enter < c < t for c in self.cleared):
                self._enter(HOVER, t)

    def _velocity_law(self, v_ref: float, v: float) -> float:
        m, p = self._m, self.p
        err = v_ref - v
        if m.fresh:
            m.e_f = err
            derivative = 0.0
        else:
            previous = m.e_f
            m.e_f = previous + self.alpha * (err - previous)
            derivative = (m.e_f - previous) / self.dt
        return p.kp_velocity * err + p.kd_velocity * derivative

    def tick(self, t: float, force: float | None, velocity: float | None,
             position: float | None, logged: int | None = None) -> tuple[int, float]:
        """One controller tick with the held samples (raw force); returns (state, u).
        `logged`: the state a log shows at this tick, taken where the transitions led
        elsewhere (entered as a transition enters it: v⁻ read now for `impact`)."""
        p, m = self.p, self._m
        if velocity is None:
            return m.state, 0.0
        f = (force if force is not None else 0.0) - self.tare(t)
        self._transition(t, f, velocity, position)
        if logged is not None and logged != m.state:
            if logged == IMPACT:
                m.v_impact = velocity
                if m.y_touch is None:
                    m.y_touch = position
            self._enter(logged, t)
        if m.state == HOVER:
            if m.y_hold is None:
                m.y_hold = position
            y = position if position is not None else m.y_hold
            u = 0.0 if m.y_hold is None or y is None else p.hold_kp * (m.y_hold - y) - p.hold_kd * velocity
        elif m.state == APPROACH:
            u = self._velocity_law(p.approach_velocity_mps, velocity)
        elif m.state == RETREAT:
            u = self._velocity_law(p.retreat_velocity_mps, velocity)
        elif m.state == IMPACT:
            u = (p.impact_gain * self.inertia_normal * (1.0 + p.expected_cor) * m.v_impact
                 / p.impact_window_s)
        else:  # CONTACT
            if m.fresh:
                m.integral = 0.0
            ef = p.desired_force_n - f
            m.integral += ef * self.dt
            u = p.desired_force_n + p.kp_force * ef + p.ki_force * m.integral
        m.fresh = False
        return m.state, float(np.clip(u, -p.max_force_n, p.max_force_n))


def position_hold(kp: float, kd: float, target: float, position: float | None,
                  velocity: float | None, limit: float) -> float:
    """The off-axis position hold (a PD on the held samples)."""
    if position is None or velocity is None:
        return 0.0
    return float(np.clip(kp * (target - position) - kd * velocity, -limit, limit))


def allocation_matrix(cant_deg: float, thrust_constant: float, torque_constant: float,
                      arm_radius: float) -> np.ndarray:
    """The paper's `M_α`: body wrench `[F; τ] = M_α·ω²` of a hexrotor with canted rotors.

    Rotor `i = 1..6` sits at azimuth `φ_i = 60°·(i−1)` from the body x axis (counter-
    clockwise from above) at radius `d`, is canted by `α_i = (−1)^(i+1)·α` about its own
    arm (the radial axis `r_i`), and spins in alternating directions. Its thrust axis is
    `e_z` rotated about `r_i` by `α_i`: `n_i = (sin α_i·sin φ_i, −sin α_i·cos φ_i, cos α_i)`.
    Column `i` is `[c_f·n_i ; c_f·(d·r_i × n_i) + (−1)^(i+1)·c_q·n_i]`.
    """
    alpha = np.deg2rad(cant_deg)
    cols = []
    for i in range(1, 7):
        phi = np.deg2rad(60.0 * (i - 1))
        sign = (-1.0) ** (i + 1)
        a = sign * alpha
        n = np.array([np.sin(a) * np.sin(phi), -np.sin(a) * np.cos(phi), np.cos(a)])
        r = arm_radius * np.array([np.cos(phi), np.sin(phi), 0.0])
        torque = thrust_constant * np.cross(r, n) + sign * torque_constant * n
        cols.append(np.concatenate([thrust_constant * n, torque]))
    return np.column_stack(cols)


def rotor_speeds(wrench: np.ndarray, m_alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared rotor speeds for body wrenches (n, 6), and the speeds (NaN where a rotor
    would have to spin backwards: the wrench is not reachable)."""
    omega2 = np.linalg.solve(m_alpha, np.atleast_2d(wrench).T).T
    with np.errstate(invalid="ignore"):
        speeds = np.where(omega2 >= 0, np.sqrt(np.maximum(omega2, 0.0)), np.nan)
    return omega2, speeds
