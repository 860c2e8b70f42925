"""A force sensor's first-order low-pass, exact in continuous time (physics.md §3).

A sensor's filter acts on the continuous force, not on the samples it reports:
`τ·ẏ = x − y`, read at each sample time. Over a contact's first sample interval the
force jumps (the damper's `c_t·v⁻` at the touch) somewhere inside the interval, and
where it jumps decides how much of it the first sample shows. Filtering the samples
(`y ← y + β·(x − y)`) cannot know that, so a fit built on it trades the touch time
against the filter's constant; this module integrates the filter exactly for an
input that is linear between nodes (each sample interval cut into `substeps`, and
each `break` where the input may jump, with its left and right limits).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

Input = Callable[[np.ndarray], np.ndarray]


def lowpass_samples(times: np.ndarray, t_prev: float, y_prev: float | np.ndarray, force_at: Input, tau: float,
                    substeps: int = 2, breaks: Sequence[float] | np.ndarray = ()) -> np.ndarray:
    """The filter's output at `times` (increasing, after `t_prev`), from `y(t_prev) = y_prev`.

    `force_at(t)` is the input; at a break `b` its left limit is taken as
    `force_at(b⁻)` (just before) and its right limit as `force_at(b)`. It may give
    several inputs at once, (n, k) (a force and its derivatives): each is filtered, from
    `y_prev`'s (k,)."""
    times = np.asarray(times, dtype=float)
    if times.size == 0:
        return times.copy()
    if not tau > 0.0:
        return force_at(times)
    return LowpassGrid(times, t_prev, substeps, breaks).filter(force_at, y_prev, tau)


class LowpassGrid:
    """`lowpass_samples`'s nodes for one set of sample times, start and breaks, and the
    filter's weights on them for each time constant used: a fit filters a new input on
    the same grid many times (each of its Jacobian's columns), and building the grid
    cost as much as the filtering."""

    def __init__(self, times: np.ndarray, t_prev: float, substeps: int = 2,
                 breaks: Sequence[float] | np.ndarray = ()) -> None:
        edges = np.concatenate([[t_prev], times])
        frac = np.arange(substeps) / substeps
        node_t = np.concatenate([(edges[:-1, None] + np.diff(edges)[:, None] * frac[None, :]).ravel(), times[-1:]])
        br = np.sort(np.asarray(breaks, dtype=float))
        br = br[(br > t_prev) & (br < times[-1])]
        self.order: np.ndarray | None = None  # the query's values in node order, where breaks were added
        if not br.size:
            self.query_t = self.nodes = node_t
        else:  # each break twice: its left limit before any node at its time, its right limit after
            k, n_br = node_t.size, br.size
            self.query_t = np.concatenate([node_t, np.nextafter(br, -np.inf), br])  # one call: the input's cost
            # a stable sort of (left limits, nodes, right limits) by time keeps that order
            # at equal times (np.insert's four calls were half a grid's cost, and a fit's
            # flight builds one: 2.6% of the validation logs' profile)
            at = np.concatenate([br, node_t, br])
            by_time = np.argsort(at, kind="stable")
            self.nodes = at[by_time]
            self.order = np.concatenate([k + np.arange(n_br), np.arange(k), k + n_br + np.arange(n_br)])[by_time]
        self.pick = np.searchsorted(self.nodes, times, side="right") - 1
        self._weights: dict[float, tuple[np.ndarray, np.ndarray, list[Block]]] = {}

    def weights(self, tau: float) -> tuple[np.ndarray, np.ndarray, list[Block]]:
        """Each segment's step share `1 − e^{−r}` and ramp share `g`, and the running
        sums' blocks (`_decay_blocks`), for time constant `tau`."""
        kept = self._weights.get(tau)
        if kept is None:
            if len(self._weights) > 8:
                self._weights.clear()
            a, b = self.nodes[:-1], self.nodes[1:]
            r = (b - a) / tau
            one_minus_e = -np.expm1(-r)
            # g = 1 − (1 − e)/r: the ramp's share; its series where r is tiny (and 0 at r = 0)
            g = 0.5 * r
            big = r >= 1e-6
            g[big] = 1.0 - one_minus_e[big] / r[big]
            kept = self._weights[tau] = (one_minus_e, g, _decay_blocks(self.nodes, tau))
        return kept

    def filter(self, force_at: Input, y_prev: float | np.ndarray, tau: float) -> np.ndarray:
        """The filter's output at the sample times for input `force_at` (`lowpass_samples`)."""
        return self.filter_nodes(force_at, y_prev, tau)[1][self.pick]

    def filter_nodes(self, force_at: Input, y_prev: float | np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """The input and the filter's output at every node (`nodes`; a break's left limit
        first)."""
        x = force_at(self.query_t)
        if self.order is not None:
            x = x[self.order]
        return x, self.filter_inputs(x, y_prev, tau)

    def filter_inputs(self, x: np.ndarray, y_prev: float | np.ndarray, tau: float) -> np.ndarray:
        """The filter's output at every node for the input's values there (`filter_nodes`'
        `x`): another time constant on an input already evaluated."""
        one_minus_e, g, blocks = self.weights(tau)
        xa, xb = x[:-1], x[1:]
        if x.ndim > 1:
            one_minus_e, g = one_minus_e[:, None], g[:, None]
        contribution = one_minus_e * xa + (xb - xa) * g  # at the segment's end b
        return _run_blocks(self.nodes.size, blocks, contribution, y_prev)


_BLOCK = 400.0  # time constants a block of the running sum spans (e^400 is far from overflow)
_FORGETS = 40.0  # e^-40 ≈ 4e-18: below a double's precision


def _decayed_sums(node_t: np.ndarray, contribution: np.ndarray, y0: float | np.ndarray, tau: float) -> np.ndarray:
    """y at every node: `y[i+1] = e^{−Δᵢ/τ}·y[i] + contribution[i]`, in O(n) by running sums
    scaled to blocks of the time axis (an unrolled linear recurrence). Steps of more than
    _FORGETS time constants forget the past to double precision (a filter much faster
    than the samples): there y is the contribution alone. Columns of `contribution`
    (n − 1, k) are filtered apart."""
    return _run_blocks(node_t.size, _decay_blocks(node_t, tau), contribution, y0)


Block = tuple[int, int, tuple[np.ndarray, np.ndarray] | None]


def _decay_blocks(node_t: np.ndarray, tau: float) -> list[Block]:
    """`_decayed_sums`'s blocks for these nodes and `tau`: (start, end, None) for a run of
    forgetting steps, (start, end, (e^{−rel}, e^{rel})) for a running sum."""
    u = (node_t - node_t[0]) / tau
    blocks: list[Block] = []
    slow = np.flatnonzero(np.diff(u) <= _FORGETS)  # the steps that remember
    start, last = 0, node_t.size - 1
    while start < last:
        if u[start + 1] - u[start] > _FORGETS:  # a run of forgetting steps, at once
            k = int(np.searchsorted(slow, start))
            end = int(slow[k]) if k < slow.size else last
            blocks.append((start, end, None))
            start = end
            continue
        end = max(int(np.searchsorted(u, u[start] + _BLOCK, side="right")) - 1, start + 1)
        rel = u[start + 1 : end + 1] - u[start]
        blocks.append((start, end, (np.exp(-rel), np.exp(rel))))
        start = end
    return blocks


def _run_blocks(n_nodes: int, blocks: list[Block], contribution: np.ndarray, y0: float | np.ndarray) -> np.ndarray:
    """The recurrence over `_decay_blocks`'s blocks, y at each of the `n_nodes` nodes."""
    y = np.empty((n_nodes, *contribution.shape[1:]))
    y[0] = y0
    column = contribution.ndim > 1
    for start, end, factors in blocks:
        if factors is None:
            y[start + 1 : end + 1] = contribution[start:end]
            continue
        down, up = factors
        if column:
            down, up = down[:, None], up[:, None]
        y[start + 1 : end + 1] = down * (y[start] + np.cumsum(contribution[start:end] * up, axis=0))
    return y


def cutoff_to_tau(cutoff_hz: float) -> float:
    """A first-order low-pass's time constant from its cut-off frequency (0: none)."""
    return 1.0 / (2.0 * np.pi * cutoff_hz) if cutoff_hz > 0 else 0.0


def first_order(x: np.ndarray, rho: float, gain: float, zi: float = 0.0) -> np.ndarray:
    """`y[n] = gain·x[n] + rho·y[n−1]`, `y[0] = gain·x[0] + zi` (scipy's
    `lfilter([gain], [1, −rho], x, zi=[zi])`; scipy.signal costs 0.4 s to import).
    In blocks short enough that `rho^−k` stays finite: within one, the recursion is a
    cumulative sum of `x·rho^−k`, whose rounding stays relative to `y`."""
    x = np.asarray(x, dtype=float)
    y = np.empty_like(x)
    if x.size == 0:
        return y
    if not 0.0 < rho <= 1.0:
        raise ValueError(f"first_order needs 0 < rho ≤ 1 (got {rho})")
    block = x.size if rho == 1.0 else max(1, min(x.size, int(300.0 / -np.log(rho))))
    powers = rho ** np.arange(block)
    carry = zi
    for s in range(0, x.size, block):
        n = min(block, x.size - s)
        p = powers[:n]
        y[s : s + n] = p * (carry + gain * np.cumsum(x[s : s + n] / p))
        carry = rho * y[s + n - 1]
    return y
