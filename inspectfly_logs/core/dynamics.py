"""Exact motion of one axis between events: no physics engine, no integrator.

Between events (controller ticks, touch, separation) the motion along an axis is a
linear ODE with constant coefficients, so the state after any time `τ` is
`expm(M·τ)·z`. The state vector carries its own inputs and integrals so that one
matrix exponential gives everything:

    z = [y, v, a, s, u, d, J_F, J_O, 1]

`y` the tool position along the axis (toward the surface positive), `v` its
velocity, `a` the applied thrust (first-order lag toward the command `u`), `s` the
surface's own deformation (relaxing on its own while free, equal to the penetration
`y − y_w` in contact), `d` the disturbance (held per tick), `J_F = ∫F dt` and
`J_O = ∫(a + d − b·v) dt` the impulses of the contact force and of the other forces.

Events are roots of closed-form expressions, bracketed on a grid of exact
evaluations within the step and refined with Brent's method:
touch where the gap `y − y_w − s` reaches zero from below (the force then rises:
`F = c_t·ġ > 0`), separation where `K_t·(y − y_w) + c_t·v` reaches zero from above.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .solvers import brentq, expm

Y, V, A, S, U, D, JF, JO, ONE = range(9)
N_STATE = 9
class Mode(IntEnum):
    """An axis's contact mode (not the controller's state, flight.ControllerState)."""

    FREE = 0
    CONTACT = 1


@dataclass(frozen=True)
class AxisModel:
    """One axis: effective mass, drag, actuator lag, and the surface (if any)."""

    mass: float
    drag: float
    lag: float
    k_contact: float = 0.0
    c_contact: float = 0.0
    wall: float | None = None


def mode_matrix(axis: AxisModel, mode: int) -> np.ndarray:
    m = np.zeros((N_STATE, N_STATE))
    m[Y, V] = 1.0
    m[V, A] = m[V, D] = 1.0 / axis.mass
    m[V, V] = -axis.drag / axis.mass
    if axis.lag > 0:
        m[A, U] = 1.0 / axis.lag
        m[A, A] = -1.0 / axis.lag
    m[JO, A] = m[JO, D] = 1.0
    m[JO, V] = -axis.drag
    if mode == Mode.FREE:
        if axis.c_contact > 0:
            m[S, S] = -axis.k_contact / axis.c_contact
    else:
        k, c = axis.k_contact, axis.c_contact
        w = axis.wall if axis.wall is not None else 0.0
        m[V, Y] -= k / axis.mass
        m[V, V] -= c / axis.mass
        m[V, ONE] += k * w / axis.mass
        m[S, V] = 1.0
        m[JF, Y], m[JF, V], m[JF, ONE] = k, c, -k * w
    return m


def mode_matrix_derivatives(axis: AxisModel, mode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`mode_matrix`'s derivatives by K_t, c_t and τ_a (the contact mode's; it is linear
    in K_t, c_t and 1/τ_a): what a fit's tangents by them are driven by (ModalTangent)."""
    d_k, d_c, d_lag = (np.zeros((N_STATE, N_STATE)) for _ in range(3))
    if mode == Mode.CONTACT:
        w = axis.wall if axis.wall is not None else 0.0
        d_k[V, Y], d_k[V, ONE], d_k[JF, Y], d_k[JF, ONE] = -1.0 / axis.mass, w / axis.mass, 1.0, -w
        d_c[V, V], d_c[JF, V] = -1.0 / axis.mass, 1.0
    if axis.lag > 0:
        d_lag[A, U] = -1.0 / axis.lag**2
        d_lag[A, A] = 1.0 / axis.lag**2
    return d_k, d_c, d_lag


def contact_force(axis: AxisModel, z: np.ndarray) -> np.ndarray:
    """Contact force for states in contact (no tension)."""
    return np.maximum(0.0, axis.k_contact * (z[..., Y] - axis.wall) + axis.c_contact * z[..., V])


@dataclass
class Event:
    t: float
    kind: str  # "touch" | "separation"
    z: np.ndarray


class ModalMotion:
    """`(y, v)` of one mode at many offsets at once, through the eigenvectors of its
    dynamic block rather than a matrix exponential an offset.

    The dynamic states (y, v and, with an actuator lag, a) feed on themselves and on
    constant states only (u, d, 1); the rest (s, J_F, J_O) are outputs. So from a
    state `z`, `x(τ) = x_eq + V·e^{Λτ}·V⁻¹·(x₀ − x_eq)`, exact to rounding. Where the
    block is degenerate (a repeated eigenvalue, as at critical damping, leaves V
    ill-conditioned) `ok` is False and the exponential is used instead."""

    _structures: dict[bytes, tuple] = {}  # by the matrix's nonzero pattern

    def __init__(self, matrix: np.ndarray) -> None:
        key = (matrix != 0).tobytes()
        if key not in self._structures:
            # The dynamic states: those with a term of their own (v, a; the free mode's s),
            # and y where the contact's spring feeds it back.
            dyn = [i for i in (Y, V, A, S) if matrix[i, i] != 0 or (i == Y and matrix[V, Y] != 0)]
            const = [i for i in range(N_STATE) if i not in dyn and not matrix[i].any()]
            outputs = [i for i in range(N_STATE) if i not in dyn and i not in const]
            self._structures[key] = (dyn, const, outputs, not matrix[np.ix_(dyn, outputs)].any(),
                                     not matrix[np.ix_(outputs, outputs)].any(),
                                     np.ix_(dyn, dyn), np.ix_(dyn, const), np.ix_(outputs, dyn),
                                     np.ix_(outputs, const))
        (self.dyn, self.const, self.outputs, self.ok, self.integrable,
         dd, dc, od, oc) = self._structures[key]
        self._blocks = (dd, dc, od, oc)
        if self.ok:
            a_dd = matrix[dd]
            try:
                lam, vec = np.linalg.eig(a_dd)
                vec_inv = np.linalg.inv(vec)
                self.to_eq = -np.linalg.solve(a_dd, matrix[dc])
            except np.linalg.LinAlgError:
                self.ok = False
            else:
                cond = float(np.abs(vec).sum(axis=0).max() * np.abs(vec_inv).sum(axis=0).max())  # 1-norm
                self.ok = bool(np.isfinite(cond) and cond < 1e8 and np.isfinite(self.to_eq).all())
                self.lam, self.vec, self.vec_inv = lam, vec, vec_inv
                self.out_dyn, self.out_const = matrix[od], matrix[oc]
                self.dynamic = a_dd

    def combination(self, z0: np.ndarray, weights: np.ndarray) -> tuple[float, np.ndarray]:
        """`weights · x(τ) = level + Re Σ w_j·e^{λ_j τ}` from one state: (level, w)."""
        x0 = z0[self.dyn]
        eq = self.to_eq @ z0[self.const]
        w = (weights[: len(self.dyn)] @ self.vec) * (self.vec_inv @ (x0 - eq))
        return float(weights[: len(self.dyn)] @ eq), w

    def states(self, z0: np.ndarray, taus: np.ndarray) -> np.ndarray | None:
        """The whole state (n, 9) at offsets `taus` (n,) from one state `z0`, where the
        outputs are integrals of the dynamic and constant states alone (s, J_F, J_O in
        contact; y, J_O free): `∫x = x_eq·τ + V·diag((e^{λτ} − 1)/λ)·V⁻¹·(x₀ − x_eq)`.
        None where they are not: then the exponential."""
        if not (self.ok and self.integrable):
            return None
        const = z0[self.const]
        eq = self.to_eq @ const
        w = self.vec_inv @ (z0[self.dyn] - eq)
        lt = np.multiply.outer(np.asarray(taus, dtype=float), self.lam)
        out = np.repeat(z0[None, :], lt.shape[0], axis=0)
        out[:, self.dyn] = eq + ((np.exp(lt) * w) @ self.vec.T).real
        integral = np.multiply.outer(taus, eq) + ((np.expm1(lt) / self.lam * w) @ self.vec.T).real
        out[:, self.outputs] += integral @ self.out_dyn.T + np.multiply.outer(taus, self.out_const @ const)
        return out

    def state(self, z0: np.ndarray, tau: float) -> np.ndarray | None:
        """`states` at one offset."""
        out = self.states(z0, np.array([tau]))
        return None if out is None else out[0]

    def transition(self, tau: float) -> np.ndarray | None:
        """The transition matrix over `tau` in closed form (`states` of each unit state),
        where `states` has one: it carries a state's derivatives as well as the state."""
        if not (self.ok and self.integrable):
            return None
        lt = self.lam * tau
        # x(τ) = along·x₀ + (1 − along)·x_eq, ∫x = integral·x₀ + (τ − integral)·x_eq
        along = ((self.vec * np.exp(lt)) @ self.vec_inv).real
        integral = ((self.vec * (np.expm1(lt) / self.lam)) @ self.vec_inv).real
        phi = np.eye(N_STATE)
        dd, dc, od, oc = self._blocks
        phi[dd] = along
        phi[dc] = self.to_eq - along @ self.to_eq
        phi[od] = self.out_dyn @ integral
        phi[oc] = self.out_dyn @ (tau * self.to_eq - integral @ self.to_eq) + self.out_const * tau
        return phi

    def transitions(self, taus: np.ndarray) -> np.ndarray | None:
        """`transition` at each of `taus` (n,), (n, 9, 9) at once: the same products, a
        matrix each (bit for bit the same)."""
        if not (self.ok and self.integrable):
            return None
        lt = np.multiply.outer(taus, self.lam)[:, None, :]
        along = ((self.vec * np.exp(lt)) @ self.vec_inv).real
        integral = ((self.vec * (np.expm1(lt) / self.lam)) @ self.vec_inv).real
        phi = np.repeat(np.eye(N_STATE)[None], taus.size, axis=0)
        dd, dc, od, oc = self._blocks
        phi[(slice(None), *dd)] = along
        phi[(slice(None), *dc)] = self.to_eq - along @ self.to_eq
        phi[(slice(None), *od)] = self.out_dyn @ integral
        phi[(slice(None), *oc)] = (self.out_dyn @ (taus[:, None, None] * self.to_eq - integral @ self.to_eq)
                                   + self.out_const * taus[:, None, None])
        return phi

    def yv(self, z0: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """`(y, v)` (n, 2) at offsets `tau` (n,) from states `z0` (n, 9); or (n, k, 2) from
        (n, k, 9), a row's k states (a state and its derivatives) at its one offset."""
        flat = z0.reshape(-1, N_STATE)  # 2-D products: one call each, not one a row
        eq = flat[:, self.const] @ self.to_eq.T
        coeff = ((flat[:, self.dyn] - eq) @ self.vec_inv.T).reshape(*z0.shape[:-1], -1)
        growth = np.exp(tau[:, None] * self.lam[None, :])
        if z0.ndim == 3:
            growth = growth[:, None, :]
        moved = ((coeff * growth).reshape(flat.shape[0], -1) @ self.vec[:2].T).real
        return (eq[:, :2] + moved).reshape(*z0.shape[:-1], 2)


class ModalTangent:
    """How a ModalMotion's motion moves as its matrix moves by `dmatrix` (a parameter's
    derivative, `mode_matrix_derivatives`), from a state that does not move itself: the
    dynamic states by the derivative of the exponential in the eigenbasis
    (Daleckii–Krein: `∂e^{Aτ} = V·(G(τ) ∘ V⁻¹·∂A·V)·V⁻¹`, `G_ij` the divided difference
    of `e^{λτ}` at λ_i, λ_j), their equilibrium's move, and the outputs' integrals of
    both (`moved_transitions`, `moved_yv`). A fit's Jacobian columns by K_t, ζ and τ_a
    come from them and the flight at x, where each was another flight."""

    def __init__(self, modal: ModalMotion, dmatrix: np.ndarray) -> None:
        if not (modal.ok and modal.integrable):
            raise ValueError("a ModalTangent needs a ModalMotion with a closed form (ok and integrable)")
        dd, dc, od, oc = modal._blocks
        self.modal, self.dmatrix = modal, dmatrix
        self.coupling = modal.vec_inv @ dmatrix[dd] @ modal.vec  # V⁻¹·∂A·V
        self.d_to_eq = -np.linalg.solve(modal.dynamic, dmatrix[dd] @ modal.to_eq + dmatrix[dc])
        self.d_out_dyn, self.d_out_const = dmatrix[od], dmatrix[oc]


def _divided_differences(modal: ModalMotion, taus: np.ndarray,
                         integrals: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None]:
    """At offsets `taus` (n,): `e^{λτ}` and `F = ∫₀^τ e^{λs} ds` (n, d), and their divided
    differences (n, d, d): `G_ij = (e^{λ_i τ} − e^{λ_j τ})/(λ_i − λ_j)`, `τ·e^{λ_i τ}` on
    the diagonal, and `H = ∫₀^τ G`: `(F_i − F_j)/(λ_i − λ_j)`, `(τ·e^{λτ} − F)/λ` there
    (F and H None without `integrals`). The differences' rounding is absolute
    (ε·|e^{λτ}|/|λ_i − λ_j|), and the modal form is used only where the eigenvalues are
    apart (`ModalMotion.ok`)."""
    lam = modal.lam
    lt = taus[:, None] * lam[None, :]
    grow = np.exp(lt)
    gap = lam[:, None] - lam[None, :]
    diag = np.arange(lam.size)
    gap[diag, diag] = 1.0
    g = (grow[:, :, None] - grow[:, None, :]) / gap
    g[:, diag, diag] = taus[:, None] * grow
    if not integrals:
        return grow, None, g, None
    grown = np.expm1(lt) / lam
    h = (grown[:, :, None] - grown[:, None, :]) / gap
    h[:, diag, diag] = (taus[:, None] * grow - grown) / lam
    return grow, grown, g, h


def moved_transitions(tangents: list[ModalTangent], tau: float) -> np.ndarray:
    """`∂Φ(τ)` (k, 9, 9) by each of `tangents` (of one ModalMotion): a state's derivative
    moves as `∂z(τ) = Φ(τ)·∂z₀ + ∂Φ(τ)·z₀` (`ModalMotion.transition`'s blocks, derived)."""
    m = tangents[0].modal
    grows, growns, gs, hs = _divided_differences(m, np.array([tau]))
    assert growns is not None and hs is not None
    grow, grown, g, h = grows[0], growns[0], gs[0], hs[0]
    along = ((m.vec * grow) @ m.vec_inv).real  # e^{Aτ}
    integral = ((m.vec * grown) @ m.vec_inv).real  # ∫₀^τ e^{As} ds
    coupling = np.stack([t.coupling for t in tangents])
    d_along = (m.vec @ (g * coupling) @ m.vec_inv).real
    d_integral = (m.vec @ (h * coupling) @ m.vec_inv).real
    d_to_eq = np.stack([t.d_to_eq for t in tangents])
    d_out_dyn = np.stack([t.d_out_dyn for t in tangents])
    d_out_const = np.stack([t.d_out_const for t in tangents])
    out = np.zeros((len(tangents), N_STATE, N_STATE))
    dd, dc, od, oc = m._blocks
    every = slice(None)
    out[(every, *dd)] = d_along
    out[(every, *dc)] = d_to_eq - d_along @ m.to_eq - along @ d_to_eq
    out[(every, *od)] = d_out_dyn @ integral + m.out_dyn @ d_integral
    out[(every, *oc)] = (d_out_dyn @ (tau * m.to_eq - integral @ m.to_eq)
                         + m.out_dyn @ (tau * d_to_eq - d_integral @ m.to_eq - integral @ d_to_eq)
                         + d_out_const * tau)
    return out


def moved_yv(tangents: list[ModalTangent], z0: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """`(∂y, ∂v)` (k, n, 2) by each of `tangents` (of one ModalMotion) at offsets `taus`
    (n,), each from its own state `z0` (n, 9): `moved_transitions`' first two rows
    applied, without the matrices (a fit's samples need only these, for its force)."""
    m = tangents[0].modal
    grow, _, g, _ = _divided_differences(m, taus, integrals=False)
    const = z0[:, m.const]
    q = (z0[:, m.dyn] - const @ m.to_eq.T) @ m.vec_inv.T  # the modes' amplitudes
    coupling = np.stack([t.coupling for t in tangents])  # (k, d, d)
    d_eq = np.einsum("kdc,nc->knd", np.stack([t.d_to_eq for t in tangents]), const)
    # x = eq + V·e^{Λτ}·q: ∂x = ∂eq − V·e^{Λτ}·V⁻¹·∂eq + V·(G ∘ C)·q
    modes = np.einsum("nij,kij->kni", g * q[:, None, :], coupling) - (d_eq @ m.vec_inv.T) * grow
    return d_eq[..., :2] + (modes @ m.vec[:2].T).real


def piece_index(starts: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Each time's piece: the last of the increasing `starts` at or before it (the first
    for earlier times). Not np.clip, which checks the integer type's limits at every
    call (a fit's flights make many)."""
    return np.minimum(np.maximum(np.searchsorted(starts, t, side="right") - 1, 0), max(starts.size - 1, 0))


def picoseconds(t: float) -> int:
    """A time to the picosecond: the key a transition matrix is kept by. The matrix is
    computed from the key (`key * 1e-12`), so that one key gives one matrix whatever
    length first reached it (a fit's last digits then do not depend on the fits before)."""
    return int(round(t * 1e12))


class Trajectory:
    """The piecewise closed-form motion: evaluate the exact state at any time."""

    def __init__(self, axis: AxisModel, matrices: tuple[np.ndarray, ...]) -> None:
        self.axis = axis
        self.matrices = matrices
        self._t0 = np.empty(1024)
        self._modes = np.empty(1024, dtype=np.int8)
        self._z0 = np.empty((1024, N_STATE))
        self._n = 0
        self._phi_cache: dict[tuple[int, int], np.ndarray] = {}
        self._modal: ModalMotion | None = None
        self._dz0: np.ndarray | None = None  # a fit's: each piece's state derivatives (n, 9, k), `carry_tangents`
        self._moving: dict[int, ModalTangent] = {}  # ... of them, those by a contact matrix's parameter
        self.tangents_ok = True  # ... and whether they hold (a fit's flight that touched again: not)
        self.law: str | None = None  # a fit's: the controller's law after its impact window
        self.separation_tangents: np.ndarray | None = None  # ... the state's derivatives at its separation (9, k)

    def _phi(self, mode: int, tau: np.ndarray) -> np.ndarray:
        """Transition matrices; offsets (rounded to 1 ps) recur, so small batches are cached,
        and a large batch computes each distinct offset once (sample grids repeat them)."""
        if tau.size > 8:
            distinct, where = np.unique(tau, return_inverse=True)
            return expm(self.matrices[mode][None] * distinct[:, None, None])[where.ravel()]
        out = np.empty((tau.size, N_STATE, N_STATE))
        for i, ps in enumerate(np.rint(tau * 1e12).astype(np.int64)):
            key = (mode, int(ps))
            phi = self._phi_cache.get(key)
            if phi is None:
                if len(self._phi_cache) > 65536:
                    self._phi_cache.clear()
                phi = self._phi_cache[key] = expm(self.matrices[mode] * (ps * 1e-12))
            out[i] = phi
        return out

    def end_tangents(self) -> np.ndarray | None:
        """The derivatives (9, k) of the state the motion was flown to (`carry_tangents`)."""
        return None if self._dz0 is None or not self._n else self._dz0[self._n - 1]

    @property
    def n_tangents(self) -> int:
        return 0 if self._dz0 is None else self._dz0.shape[2]

    def carry_tangents(self, k: int, moving: dict[int, ModalTangent] | None = None) -> None:
        """Keep, beside each piece's state, its derivatives by k parameters (`append`'s
        `dz`; none given: zero), for `force_at`'s. `moving`: the columns by a parameter of
        the contact mode's matrix, with how its motion moves (the rest move the state
        only: their derivatives ride along the same motion)."""
        self._dz0 = np.zeros((self._t0.shape[0], N_STATE, k))
        self._moving = dict(moving or {})

    def append(self, t: float, mode: int, z: np.ndarray, dz: np.ndarray | None = None) -> None:
        n = self._n
        if n and t <= self._t0[n - 1]:
            n -= 1  # an event at the very end of the previous step
        elif n == self._t0.shape[0]:
            self._t0 = np.concatenate([self._t0, np.empty(n)])
            self._modes = np.concatenate([self._modes, np.empty(n, dtype=np.int8)])
            self._z0 = np.concatenate([self._z0, np.empty((n, N_STATE))])
            if self._dz0 is not None:
                self._dz0 = np.concatenate([self._dz0, np.zeros_like(self._dz0)])
        self._t0[n], self._modes[n], self._z0[n] = t, mode, z
        if self._dz0 is not None:
            self._dz0[n] = 0.0 if dz is None else dz
        self._n = n + 1

    def __getstate__(self) -> dict:
        """Pickled (from a worker process) without the transition-matrix cache, spare rows or
        a fit's tangents."""
        state = self.__dict__.copy()
        n = self._n
        state.update(_t0=self._t0[:n].copy(), _modes=self._modes[:n].copy(), _z0=self._z0[:n].copy(), _phi_cache={},
                     _modal=None, _dz0=None, _moving={}, separation_tangents=None)
        return state

    def mode_changes(self) -> tuple[np.ndarray, np.ndarray]:
        """The times the motion touched or left the surface (a piece in another mode than
        the one before it), and the mode it changed to."""
        modes = self._modes[: self._n]
        at = np.flatnonzero(modes[1:] != modes[:-1]) + 1
        return self._t0[at].copy(), modes[at].copy()

    def force_rate(self, t: float) -> float:
        """dF/dt at `t` inside a contact piece, along the contact mode's motion (at a
        separation's left limit: the slope the force meets its zero with)."""
        k = int(piece_index(self._t0[: self._n], np.array([t]))[0])
        if self._modal is None:
            self._modal = ModalMotion(self.matrices[Mode.CONTACT])
        z = self._modal.state(self._z0[k], t - self._t0[k])
        if z is None:
            z = self.state_at(t)[0][0]
        contact = self.matrices[Mode.CONTACT]
        return float(contact[JF] @ (contact @ z))  # the force is J_F's integrand: its row is the force law

    @property
    def t_end(self) -> float:
        """The last time the motion was flown to."""
        return float(self._t0[self._n - 1]) if self._n else float("-inf")

    def state_at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Exact states (n, 9) and modes (n,) at times `t` (within the simulated span)."""
        times = np.atleast_1d(np.asarray(t, dtype=float))
        t0 = self._t0[: self._n]
        idx = piece_index(t0, times)
        modes = self._modes[idx]
        tau = times - t0[idx]
        z0 = self._z0[idx]
        out = np.empty((times.size, N_STATE))
        for mode in range(len(self.matrices)):
            sel = modes == mode
            if sel.any():
                out[sel] = np.einsum("nij,nj->ni", self._phi(mode, tau[sel]), z0[sel])
        return out, modes

    def force_at(self, t: np.ndarray | float, tangents: bool = False,
                 clamp: bool | np.ndarray = True) -> np.ndarray:
        """The contact force at times `t`: only the contact pieces' (y, v) are needed.
        `tangents`: (n, 1 + k), its derivatives by the `carry_tangents` parameters after it,
        0 where the force is not positive; but not where `clamp` (a mask of `t`) is False
        (a separation's left limit: the force is 0 to the root's tolerance there, its
        slope is not)."""
        times = np.atleast_1d(np.asarray(t, dtype=float))
        k_t = self._dz0.shape[2] if tangents and self._dz0 is not None else 0
        out = np.zeros((times.size, 1 + k_t)) if tangents else np.zeros(times.size)
        if self.axis.wall is None:
            return out
        t0 = self._t0[: self._n]
        idx = piece_index(t0, times)
        inside = self._modes[idx] == Mode.CONTACT
        if not inside.any():
            return out
        if self._modal is None:
            self._modal = ModalMotion(self.matrices[Mode.CONTACT])
        k, tau = idx[inside], times[inside] - t0[idx[inside]]
        kc, cc = self.axis.k_contact, self.axis.c_contact
        if k_t:  # the derivatives' states (their 1 is 0) ride along the same motion
            assert self._dz0 is not None
            states = np.concatenate([self._z0[k][:, None, :], self._dz0[k].transpose(0, 2, 1)], axis=1)
        else:
            states = self._z0[k][:, None, :]
        if self._modal.ok:
            yv = self._modal.yv(states, tau)
        else:
            yv = np.einsum("nij,nkj->nki", self._phi(Mode.CONTACT, tau), states)[..., [Y, V]]
        force = kc * (yv[:, 0, 0] - self.axis.wall) + cc * yv[:, 0, 1]
        if not tangents:
            out[inside] = np.maximum(0.0, force)
            return out
        out[inside, 0] = np.maximum(0.0, force)
        if k_t:  # no tension: where the force is clamped at zero, so are its derivatives
            slope = kc * yv[:, 1:, 0] + cc * yv[:, 1:, 1]
            if self._moving:  # the motion's own move, and the force law's (∂K_t, ∂c_t)
                moved = moved_yv(list(self._moving.values()), self._z0[k], tau)
                for c, (col, tangent) in enumerate(self._moving.items()):
                    d_k, d_c = tangent.dmatrix[JF, Y], tangent.dmatrix[JF, V]  # the contact force is J_F's integrand
                    slope[:, col] += (kc * moved[c, :, 0] + cc * moved[c, :, 1] + d_k * (yv[:, 0, 0] - self.axis.wall)
                                      + d_c * yv[:, 0, 1])
            kept = force > 0.0
            if clamp is not True:
                kept |= ~np.broadcast_to(clamp, times.shape)[inside]
            out[inside, 1:] = np.where(kept[:, None], slope, 0.0)
        return out


class ExactAxis:
    """Advances one axis tick by tick, finding touch and separation exactly."""

    def __init__(self, axis: AxisModel, dt: float, substeps: int = 8, root_tol: float = 1e-13) -> None:
        self.axis = axis
        self.root_tol = root_tol
        self.dt = dt
        self.substeps = substeps
        modes = (Mode.FREE, Mode.CONTACT) if axis.wall is not None else (Mode.FREE,)
        self.matrices = tuple(mode_matrix(axis, m) for m in modes)
        self._grid = np.linspace(0.0, dt, substeps + 1)[1:]
        self._phi_grids: dict[int, np.ndarray] = {}  # by mode, when first needed
        self._modals: dict[int, ModalMotion] = {}  # ... and its closed form
        self._rows = self._event_rows()
        self.mode = Mode.FREE
        self.trajectory = Trajectory(axis, self.matrices)

    def _event_rows(self) -> tuple[np.ndarray, np.ndarray]:
        gap = np.zeros(N_STATE)
        sep = np.zeros(N_STATE)
        if self.axis.wall is not None:
            gap[Y], gap[S], gap[ONE] = 1.0, -1.0, -self.axis.wall
            sep[Y], sep[V], sep[ONE] = self.axis.k_contact, self.axis.c_contact, -self.axis.k_contact * self.axis.wall
        return gap, sep

    def advance(self, t: float, z: np.ndarray, step: float | None = None) -> tuple[np.ndarray, list[Event]]:
        """Exact state one tick (or `step`) later, with the events inside it."""
        events: list[Event] = []
        remaining = self.dt if step is None else step
        self.trajectory.append(t, self.mode, z)
        first = step is None or abs(step - self.dt) < 1e-12
        while True:
            if first:
                phis = self._phi_grids.get(self.mode)
                if phis is None:
                    phis = self._phi_grids[self.mode] = expm(self.matrices[self.mode][None]
                                                             * self._grid[:, None, None])
                taus = self._grid
            else:  # equal substeps: in closed form, else one exponential and repeated products
                n = self.substeps
                taus = np.linspace(0.0, remaining, n + 1)[1:]
                phis = None
            first = False
            if phis is not None:
                states = phis @ z
            elif (closed := self._modal(self.mode).states(z, taus)) is not None:
                states = closed
            else:
                phi = expm(self.matrices[self.mode] * (remaining / n))
                states = np.empty((n, N_STATE))
                x = z
                for j in range(n):
                    x = phi @ x
                    states[j] = x
            if self.axis.wall is None:
                return states[-1], events
            root = self._first_root(z, states, taus)
            if root is None:
                return states[-1], events
            z = self._after(z, root)
            t += root
            remaining -= root
            if self.mode == Mode.FREE:
                z[S] = z[Y] - self.axis.wall
                self.mode, kind = Mode.CONTACT, "touch"
            else:
                self.mode, kind = Mode.FREE, "separation"
            events.append(Event(t, kind, z.copy()))
            self.trajectory.append(t, self.mode, z)
            if remaining <= 1e-15:
                return z, events

    def _first_root(self, z: np.ndarray, states: np.ndarray, taus: np.ndarray) -> float | None:
        row = self._rows[0] if self.mode == Mode.FREE else self._rows[1]
        values = np.concatenate(([row @ z], states @ row))
        if self.mode == Mode.FREE:
            hits = np.nonzero((values[:-1] < 0.0) & (values[1:] >= 0.0))[0]
        else:
            hits = np.nonzero((values[:-1] > 0.0) & (values[1:] <= 0.0))[0]
        if hits.size == 0:
            return None
        j = int(hits[0])
        lo = 0.0 if j == 0 else float(taus[j - 1])
        hi = float(taus[j])
        return float(brentq(lambda tau: row @ self._after(z, tau), lo, hi, xtol=self.root_tol, rtol=1e-14))

    def _modal(self, mode: int) -> ModalMotion:
        modal = self._modals.get(mode)
        if modal is None:
            modal = self._modals[mode] = ModalMotion(self.matrices[mode])
        return modal

    def _after(self, z: np.ndarray, tau: float) -> np.ndarray:
        """The state `tau` on in this mode: closed form where it has one (an exponential
        costs 0.05–1.5 ms, and every root and odd step needs a new one)."""
        closed = self._modal(self.mode).state(z, tau)
        return closed if closed is not None else expm(self.matrices[self.mode] * tau) @ z
