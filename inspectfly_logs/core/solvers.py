"""The three solvers the analysis needs: bounded least squares, a bracketed root, and
the matrix exponential, on numpy alone.

Why not scipy's: importing `scipy.optimize` (which pulls in `scipy.sparse`,
`scipy.spatial`, `scipy.special`, and through scipy's array-API layer `numpy.f2py`)
costs 0.6 s of CPU a run (measured on a 2-core machine), more than the analysis of a
median validation log (0.2–0.7 s), and `inspectfly analyze` starts a process a log.
These are scipy's own algorithms for the one case used here, so a fit lands where
`scipy.optimize.least_squares(method="trf", x_scale="jac")` lands (the tests check
both agree); the simulator and the tests still use scipy.

- `least_squares`: the Trust Region Reflective method (Branch, Coleman & Li 1999) with
  finite bounds, an exact trust-region step from one SVD a step (Moré 1977), and the
  variables scaled by the Jacobian's column norms; scipy's `trf_bounds` step by step.
- `brentq`: Brent's method as scipy's C `brentq` takes it.
- `expm`: scaling and squaring with Padé approximants (Higham 2005), batched.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

EPS = float(np.finfo(float).eps)


@dataclass
class LeastSquaresResult:
    """What a fit returns: scipy's `OptimizeResult` fields that are used."""

    x: np.ndarray
    cost: float  # ½·Σ fun²
    fun: np.ndarray
    jac: np.ndarray
    grad: np.ndarray
    optimality: float  # the scaled gradient's ∞-norm
    nfev: int
    njev: int
    status: int  # 0: max_nfev; 1: gtol; 2: ftol; 3: xtol; 4: ftol and xtol


Vector = Callable[[np.ndarray], np.ndarray]


def least_squares(fun: Vector, x0: np.ndarray | list[float], jac: Vector,
                  bounds: tuple[np.ndarray | list[float], np.ndarray | list[float]], *,
                  ftol: float = 1e-8, xtol: float = 1e-8, gtol: float = 1e-8,
                  max_nfev: int | None = None) -> LeastSquaresResult:
    """min ½‖fun(x)‖² over lb ≤ x ≤ ub (finite), `jac` the Jacobian of `fun` at x
    (asked for after `fun` at the same x)."""
    x = np.atleast_1d(np.asarray(x0, dtype=float))
    lb, ub = (np.asarray(b, dtype=float) * np.ones_like(x) for b in bounds)
    if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
        raise ValueError("least_squares: the bounds must be finite")
    if np.any(lb >= ub):
        raise ValueError("least_squares: each lower bound must be below its upper bound")
    if not np.all((x >= lb) & (x <= ub)):
        raise ValueError("least_squares: the initial guess is outside its bounds")
    x = _strictly_feasible(x, lb, ub, 1e-10)
    f = np.atleast_1d(np.asarray(fun(x), dtype=float))
    if f.ndim != 1 or not np.all(np.isfinite(f)):
        raise ValueError("least_squares: the residuals are not finite at the initial guess")
    J = np.asarray(jac(x), dtype=float)
    m, n = J.shape
    if (m, n) != (f.size, x.size):
        raise ValueError(f"least_squares: the Jacobian is {J.shape}, not {(f.size, x.size)}")
    nfev = njev = 1
    max_nfev = 100 * n if max_nfev is None else max_nfev
    cost = 0.5 * float(np.dot(f, f))
    g = J.T.dot(f)
    scale, scale_inv = _jac_scale(J)
    v, dv = _coleman_li(x, g, lb, ub)
    v[dv != 0] *= scale_inv[dv != 0]
    delta = float(np.linalg.norm(x * scale_inv / v**0.5)) or 1.0
    alpha = 0.0  # the Levenberg–Marquardt parameter, carried from step to step
    f_aug = np.zeros(m + n)
    J_aug = np.empty((m + n, n))
    status = None
    while True:
        v, dv = _coleman_li(x, g, lb, ub)
        g_norm = float(np.linalg.norm(g * v, ord=np.inf))
        if g_norm < gtol:
            status = 1
        if status is not None or nfev == max_nfev:
            break
        # The step in the variables scaled by x_scale and then by Coleman–Li's v.
        v[dv != 0] *= scale_inv[dv != 0]
        d = v**0.5 * scale
        diag_h = g * dv * scale
        g_h = d * g
        f_aug[:m] = f
        J_aug[:m] = J * d
        J_h = J_aug[:m]
        J_aug[m:] = np.diag(diag_h**0.5)
        U, s, VT = np.linalg.svd(J_aug, full_matrices=False)
        V = VT.T
        uf = U.T.dot(f_aug)
        theta = max(0.995, 1.0 - g_norm)  # how far short of a bound a step stops
        reduction = -1.0
        while reduction <= 0 and nfev < max_nfev:
            p_h, alpha = _trust_region_step(n, m, uf, s, V, delta, alpha)
            step, step_h, predicted = _select_step(x, J_h, diag_h, g_h, d * p_h, p_h, d, delta, lb, ub, theta)
            x_new = _strictly_feasible(x + step, lb, ub, 0.0)
            f_new = np.atleast_1d(np.asarray(fun(x_new), dtype=float))
            nfev += 1
            step_h_norm = float(np.linalg.norm(step_h))
            if not np.all(np.isfinite(f_new)):
                delta = 0.25 * step_h_norm
                continue
            cost_new = 0.5 * float(np.dot(f_new, f_new))
            reduction = cost - cost_new
            delta_new, ratio = _new_radius(delta, reduction, predicted, step_h_norm, step_h_norm > 0.95 * delta)
            status = _termination(reduction, cost, float(np.linalg.norm(step)), float(np.linalg.norm(x)),
                                  ratio, ftol, xtol)
            if status is not None:
                break
            alpha *= delta / delta_new
            delta = delta_new
        if reduction > 0:
            x, f, cost = x_new, f_new, cost_new
            J = np.asarray(jac(x), dtype=float)
            njev += 1
            g = J.T.dot(f)
            scale, scale_inv = _jac_scale(J, scale_inv)
    return LeastSquaresResult(x=x, cost=cost, fun=f.copy(), jac=J, grad=g, optimality=g_norm,
                              nfev=nfev, njev=njev, status=0 if status is None else status)


def _jac_scale(J: np.ndarray, scale_inv_old: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """x_scale='jac': the columns' norms, never shrinking during a fit."""
    scale_inv = np.sum(J**2, axis=0) ** 0.5
    if scale_inv_old is None:
        scale_inv[scale_inv == 0] = 1
    else:
        scale_inv = np.maximum(scale_inv, scale_inv_old)
    return 1 / scale_inv, scale_inv


def _coleman_li(x: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coleman–Li's scaling vector v (the distance to the bound the gradient points
    to) and its derivative."""
    v = np.ones_like(x)
    dv = np.zeros_like(x)
    mask = g < 0
    v[mask] = ub[mask] - x[mask]
    dv[mask] = -1
    mask = g > 0
    v[mask] = x[mask] - lb[mask]
    dv[mask] = 1
    return v, dv


def _trust_region_step(n: int, m: int, uf: np.ndarray, s: np.ndarray, V: np.ndarray, delta: float,
                       alpha: float, rtol: float = 0.01, max_iter: int = 10) -> tuple[np.ndarray, float]:
    """argmin ‖J·p + f‖ over ‖p‖ ≤ Δ from J's SVD (Moré's Levenberg–Marquardt parameter
    by Newton's method on ‖p(α)‖ − Δ)."""
    suf = s * uf

    def phi_and_derivative(a: float) -> tuple[float, float]:
        denom = s**2 + a
        p_norm = float(np.linalg.norm(suf / denom))
        return p_norm - delta, -float(np.sum(suf**2 / denom**3)) / p_norm

    full_rank = m >= n and s[-1] > EPS * m * s[0]
    if full_rank:
        p = -V.dot(uf / s)
        if np.linalg.norm(p) <= delta:
            return p, 0.0
    alpha_upper = float(np.linalg.norm(suf)) / delta
    if full_rank:
        phi, phi_prime = phi_and_derivative(0.0)
        alpha_lower = -phi / phi_prime
    else:
        alpha_lower = 0.0
    if not full_rank and alpha == 0:
        alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
    for _ in range(max_iter):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
        phi, phi_prime = phi_and_derivative(alpha)
        if phi < 0:
            alpha_upper = alpha
        ratio = phi / phi_prime
        alpha_lower = max(alpha_lower, alpha - ratio)
        alpha -= (phi + delta) * ratio / delta
        if abs(phi) < rtol * delta:
            break
    p = -V.dot(suf / (s**2 + alpha))
    p *= delta / np.linalg.norm(p)  # on the boundary, not a rounding outside it
    return p, alpha


def _select_step(x: np.ndarray, J_h: np.ndarray, diag_h: np.ndarray, g_h: np.ndarray, p: np.ndarray,
                 p_h: np.ndarray, d: np.ndarray, delta: float, lb: np.ndarray, ub: np.ndarray,
                 theta: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The trust-region step where it stays inside the bounds; else the best of it cut
    short at the bound, its reflection off the bound, and the scaled gradient's step."""
    if np.all((x + p >= lb) & (x + p <= ub)):
        return p, p_h, -_quadratic(J_h, g_h, p_h, diag_h)
    p_stride, hits = _step_to_bound(x, p, lb, ub)
    r_h = np.copy(p_h)
    r_h[hits.astype(bool)] *= -1
    r = d * r_h
    p *= p_stride
    p_h *= p_stride
    x_on_bound = x + p
    _, to_tr = _to_trust_region(p_h, r_h, delta)
    to_bound, _ = _step_to_bound(x_on_bound, r, lb, ub)
    r_stride = min(to_bound, to_tr)
    if r_stride > 0:
        r_stride_l = (1 - theta) * p_stride / r_stride
        r_stride_u = theta * to_bound if r_stride == to_bound else to_tr
    else:
        r_stride_l, r_stride_u = 0.0, -1.0
    if r_stride_l <= r_stride_u:
        a, b, c = _quadratic_along(J_h, g_h, r_h, diag_h, s0=p_h)
        r_stride, r_value = _min_quadratic_1d(a, b, r_stride_l, r_stride_u, c)
        r_h *= r_stride
        r_h += p_h
        r = r_h * d
    else:
        r_value = math.inf
    p *= theta
    p_h *= theta
    p_value = _quadratic(J_h, g_h, p_h, diag_h)
    ag_h = -g_h
    ag = d * ag_h
    to_tr = delta / float(np.linalg.norm(ag_h))
    to_bound, _ = _step_to_bound(x, ag, lb, ub)
    ag_stride = theta * to_bound if to_bound < to_tr else to_tr
    a, b, _ = _quadratic_along(J_h, g_h, ag_h, diag_h)
    ag_stride, ag_value = _min_quadratic_1d(a, b, 0.0, ag_stride)
    ag_h *= ag_stride
    ag *= ag_stride
    if p_value < r_value and p_value < ag_value:
        return p, p_h, -p_value
    if r_value < p_value and r_value < ag_value:
        return r, r_h, -r_value
    return ag, ag_h, -ag_value


def _quadratic(J: np.ndarray, g: np.ndarray, s: np.ndarray, diag: np.ndarray) -> float:
    """½·sᵀ(JᵀJ + diag)s + gᵀs."""
    Js = J.dot(s)
    return 0.5 * (float(np.dot(Js, Js)) + float(np.dot(s * diag, s))) + float(np.dot(s, g))


def _quadratic_along(J: np.ndarray, g: np.ndarray, s: np.ndarray, diag: np.ndarray,
                     s0: np.ndarray | None = None) -> tuple[float, float, float]:
    """The quadratic's a·t² + b·t + c along s0 + s·t."""
    v = J.dot(s)
    a = 0.5 * (float(np.dot(v, v)) + float(np.dot(s * diag, s)))
    b = float(np.dot(g, s))
    if s0 is None:
        return a, b, 0.0
    u = J.dot(s0)
    b += float(np.dot(u, v))
    b += float(np.dot(s0 * diag, s))
    c = 0.5 * float(np.dot(u, u)) + float(np.dot(g, s0)) + 0.5 * float(np.dot(s0 * diag, s0))
    return a, b, c


def _min_quadratic_1d(a: float, b: float, lo: float, hi: float, c: float = 0.0) -> tuple[float, float]:
    t = [lo, hi]
    if a != 0:
        extremum = -0.5 * b / a
        if lo < extremum < hi:
            t.append(extremum)
    ts = np.asarray(t)
    y = ts * (a * ts + b) + c
    k = int(np.argmin(y))
    return float(ts[k]), float(y[k])


def _to_trust_region(x: np.ndarray, s: np.ndarray, delta: float) -> tuple[float, float]:
    """The roots t of ‖x + s·t‖ = Δ, negative first."""
    a = float(np.dot(s, s))
    if a == 0:
        raise ValueError("least_squares: a zero step direction")
    b = float(np.dot(x, s))
    c = float(np.dot(x, x)) - delta**2
    if c > 0:
        raise ValueError("least_squares: a point outside the trust region")
    q = -(b + math.copysign(math.sqrt(b * b - a * c), b))
    t1, t2 = q / a, c / q
    return (t1, t2) if t1 < t2 else (t2, t1)


def _step_to_bound(x: np.ndarray, s: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[float, np.ndarray]:
    """The least t ≥ 0 that puts x + s·t on a bound, and which bounds it puts it on
    (−1 lower, 1 upper)."""
    non_zero = np.nonzero(s)
    steps = np.full_like(x, np.inf)
    with np.errstate(over="ignore"):
        steps[non_zero] = np.maximum((lb - x)[non_zero] / s[non_zero], (ub - x)[non_zero] / s[non_zero])
    min_step = float(np.min(steps))
    return min_step, np.equal(steps, min_step) * np.sign(s).astype(int)


def _strictly_feasible(x: np.ndarray, lb: np.ndarray, ub: np.ndarray, rstep: float) -> np.ndarray:
    """x moved off any bound it is on (by `rstep` relative, or to the next float for 0)."""
    x_new = x.copy()
    if rstep == 0:
        lower, upper = x <= lb, x >= ub
        x_new[lower] = np.nextafter(lb[lower], ub[lower])
        x_new[upper] = np.nextafter(ub[upper], lb[upper])
    else:
        lower_dist, upper_dist = x - lb, ub - x
        upper = upper_dist <= np.minimum(lower_dist, rstep * np.maximum(1, np.abs(ub)))
        lower = ~upper & (lower_dist <= np.minimum(upper_dist, rstep * np.maximum(1, np.abs(lb))))
        x_new[lower] = lb[lower] + rstep * np.maximum(1, np.abs(lb[lower]))
        x_new[upper] = ub[upper] - rstep * np.maximum(1, np.abs(ub[upper]))
    tight = (x_new < lb) | (x_new > ub)
    x_new[tight] = 0.5 * (lb[tight] + ub[tight])
    return x_new


def _new_radius(delta: float, reduction: float, predicted: float, step_norm: float,
                bound_hit: bool) -> tuple[float, float]:
    if predicted > 0:
        ratio = reduction / predicted
    elif predicted == reduction == 0:
        ratio = 1.0
    else:
        ratio = 0.0
    if ratio < 0.25:
        delta = 0.25 * step_norm
    elif ratio > 0.75 and bound_hit:
        delta *= 2.0
    return delta, ratio


def _termination(dF: float, F: float, dx_norm: float, x_norm: float, ratio: float, ftol: float,
                 xtol: float) -> int | None:
    ftol_met = dF < ftol * F and ratio > 0.25
    xtol_met = dx_norm < xtol * (xtol + x_norm)
    if ftol_met and xtol_met:
        return 4
    if ftol_met:
        return 2
    if xtol_met:
        return 3
    return None


def brentq(f: Callable[[float], float], a: float, b: float, xtol: float = 2e-12, rtol: float = 4 * EPS,
           maxiter: int = 100) -> float:
    """A root of f in [a, b], where f(a) and f(b) differ in sign, to within
    xtol + rtol·|x| (Brent 1973: inverse quadratic or secant steps, kept inside the
    bracket, bisection where they are slow)."""
    if xtol <= 0:
        raise ValueError(f"brentq: xtol too small ({xtol:g} <= 0)")
    if rtol < 4 * EPS:
        raise ValueError(f"brentq: rtol too small ({rtol:g} < {4 * EPS:g})")
    xpre, xcur = float(a), float(b)
    fpre, fcur = _finite_value(f, xpre), _finite_value(f, xcur)
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if math.copysign(1.0, fpre) == math.copysign(1.0, fcur):
        raise ValueError("brentq: f(a) and f(b) must have different signs")
    xblk = fblk = spre = scur = 0.0
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and math.copysign(1.0, fpre) != math.copysign(1.0, fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        tol = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < tol:
            return xcur
        if abs(spre) > tol and abs(fcur) < abs(fpre):
            if xpre == xblk:  # secant
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # inverse quadratic
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - tol):
                spre, scur = scur, stry
            else:
                spre = scur = sbis
        else:
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > tol else (tol if sbis > 0 else -tol)
        fcur = _finite_value(f, xcur)
    raise RuntimeError(f"brentq: no convergence in {maxiter} iterations")


def _finite_value(f: Callable[[float], float], x: float) -> float:
    value = float(f(x))
    if math.isnan(value):
        raise ValueError(f"brentq: the function is NaN at x={x}")
    return value


# Higham (2005), Table 2.3: the largest 1-norm each Padé degree is accurate to unit
# roundoff for, and the degrees' coefficients.
_PADE_THETA = ((3, 1.495585217958292e-2), (5, 2.539398330063230e-1), (7, 9.504178996162932e-1),
               (9, 2.097847961257068e0))
_THETA_13 = 5.371920351148152
_PADE_B = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0, 110880.0,
        3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
         40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}


def expm(a: np.ndarray) -> np.ndarray:
    """e^A of a square matrix or a stack of them (..., n, n)."""
    a = np.asarray(a, dtype=float)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError("expm: the last two dimensions must be square")
    flat = a.reshape(-1, a.shape[-1], a.shape[-1])
    out = np.empty_like(flat)
    norms = np.abs(flat).sum(axis=-2).max(axis=-1)  # each matrix's 1-norm
    done = np.zeros(len(flat), dtype=bool)
    for degree, theta in _PADE_THETA:
        pick = ~done & (norms <= theta)
        if pick.any():
            out[pick] = _pade(flat[pick], degree)
            done |= pick
    rest = np.nonzero(~done)[0]
    if rest.size:
        squarings = np.maximum(0, np.ceil(np.log2(norms[rest] / _THETA_13))).astype(int)
        for s in np.unique(squarings):
            which = rest[squarings == s]
            e = _pade(flat[which] / 2.0 ** s, 13)
            for _ in range(int(s)):
                e = e @ e
            out[which] = e
    return out.reshape(a.shape)


def _pade(a: np.ndarray, degree: int) -> np.ndarray:
    """The [degree/degree] Padé approximant of e^A, (V − U)⁻¹(V + U)."""
    b = _PADE_B[degree]
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    a2 = a @ a
    if degree < 13:
        powers = [eye, a2]
        while len(powers) < (degree + 1) // 2:
            powers.append(powers[-1] @ a2)
        u = a @ sum(b[2 * k + 1] * p for k, p in enumerate(powers))
        v = sum(b[2 * k] * p for k, p in enumerate(powers))
    else:
        a4 = a2 @ a2
        a6 = a4 @ a2
        u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
        v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    return np.linalg.solve(v - u, v + u)
