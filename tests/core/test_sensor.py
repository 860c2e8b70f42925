"""The sensor's continuous-time low-pass against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from inspectfly_logs.core.sensor import LowpassGrid, cutoff_to_tau, lowpass_samples

TAU = 0.4e-3
TIMES = np.arange(1, 13) * 0.5e-3


@pytest.mark.parametrize("t_step", [0.51e-3, 0.75e-3, 0.99e-3])
def test_a_step_and_ramp_inside_a_sample_interval_is_exact(t_step: float) -> None:
    """Where in the interval the force jumps decides what the next sample shows."""
    jump, slope = 12.0, 3000.0

    def force(t: np.ndarray) -> np.ndarray:
        return np.where(t >= t_step, jump + slope * (t - t_step), 0.0)

    y = lowpass_samples(TIMES, 0.0, 0.0, force, TAU, substeps=1, breaks=[t_step])
    lag = np.maximum(TIMES - t_step, 0.0)
    exact = np.where(TIMES >= t_step, jump * -np.expm1(-lag / TAU) + slope * (lag + TAU * np.expm1(-lag / TAU)), 0.0)
    np.testing.assert_allclose(y, exact, rtol=1e-12, atol=1e-12)


def test_a_grid_kept_for_many_inputs_and_time_constants_gives_each_its_own_output() -> None:
    """A fit filters each of its Jacobian's inputs on one kept grid; each time constant
    keeps its own weights, and each output is what a fresh grid gives."""
    grid = LowpassGrid(TIMES, 0.0, substeps=3, breaks=[0.73e-3])
    inputs = [lambda t: np.where(t >= 0.73e-3, 5.0 + 1e3 * t, 0.0),
              lambda t: np.column_stack([np.sin(3e3 * t), np.where(t >= 0.73e-3, 1.0, 0.0)])]
    for tau in (TAU, 3 * TAU, TAU):
        for force, start in zip(inputs, (0.5, np.array([0.5, 0.0]))):
            kept = grid.filter(force, start, tau)
            fresh = lowpass_samples(TIMES, 0.0, start, force, tau, substeps=3, breaks=[0.73e-3])
            np.testing.assert_array_equal(kept, fresh)
    slow, fast = grid.filter(inputs[0], 0.5, 3 * TAU), grid.filter(inputs[0], 0.5, TAU)
    assert np.all(slow[3:] < fast[3:])  # the slower filter trails the rising force


def test_an_input_evaluated_once_filters_through_another_time_constant() -> None:
    """A fit's filter column refilters the force it evaluated on the grid (filter_inputs):
    the same output as asking the input again."""

    def force(t: np.ndarray) -> np.ndarray:
        return np.where(t >= 0.73e-3, 5.0 + 1e3 * t, 0.0)

    grid = LowpassGrid(TIMES, 0.0, substeps=2, breaks=[0.73e-3])
    x, _ = grid.filter_nodes(force, 0.5, TAU)
    np.testing.assert_array_equal(grid.filter_inputs(x, 0.5, 2 * TAU)[grid.pick], grid.filter(force, 0.5, 2 * TAU))


def test_a_break_on_a_node_is_its_left_limit_then_the_node_then_its_right_limit() -> None:
    """A break at a node's time (a sample's, or another break's) enters the grid twice
    around it: the input is asked at b⁻, at the node, at b, in that order; and the jump
    there is filtered exactly."""
    t_step = TIMES[2]
    grid = LowpassGrid(TIMES, 0.0, substeps=2, breaks=[t_step, t_step])
    at = np.flatnonzero(grid.nodes == t_step)
    before = np.nextafter(t_step, -np.inf)
    np.testing.assert_array_equal(grid.query_t[grid.order][at], [before, before, t_step, t_step, t_step])
    assert np.all(np.diff(grid.nodes) >= 0.0)
    y = grid.filter(lambda t: np.where(t >= t_step, 12.0, 0.0), 0.0, TAU)
    np.testing.assert_allclose(y, np.where(TIMES >= t_step, -12.0 * np.expm1(-(TIMES - t_step) / TAU), 0.0),
                               rtol=1e-12, atol=1e-12)


def test_the_filter_starts_from_its_state_and_decays() -> None:
    y = lowpass_samples(TIMES, 0.0, 5.0, lambda t: np.zeros_like(t), TAU)
    np.testing.assert_allclose(y, 5.0 * np.exp(-TIMES / TAU), rtol=1e-12)


def _sine_through_the_filter(times: np.ndarray, hz: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """40 N·sin(ωt) through the filter from rest, and its closed form (τẏ = x − y, y(0) = 0)."""
    w = 2 * np.pi * hz
    y = lowpass_samples(times, 0.0, 0.0, lambda t: 40.0 * np.sin(w * t), TAU, substeps=substeps)
    a = 40.0 / (1 + (w * TAU) ** 2)
    return y, a * (np.sin(w * times) - w * TAU * np.cos(w * times) + w * TAU * np.exp(-times / TAU))


def test_a_smooth_force_within_the_hold_error() -> None:
    y, exact = _sine_through_the_filter(TIMES, 50.0, 16)
    np.testing.assert_allclose(y, exact, atol=1e-3)  # the linear hold's error, (δ²/8)·ẍ


def test_no_filter_is_the_input() -> None:
    assert cutoff_to_tau(0.0) == 0.0
    np.testing.assert_array_equal(lowpass_samples(TIMES, 0.0, 1.0, lambda t: 2.0 * t, 0.0), 2.0 * TIMES)


def test_a_long_window_runs_across_the_sum_blocks() -> None:
    """Thousands of time constants (a held contact at 2 kHz): the running sums restart
    in blocks, and the result is still the closed form, also after a gap in the samples."""
    times = np.concatenate([np.arange(1, 3001), np.arange(3004, 4001)]) * 0.5e-3  # 3 samples dropped
    y, exact = _sine_through_the_filter(times, 5.0, 8)
    np.testing.assert_allclose(y, exact, atol=5e-5)  # the linear hold over a 2 ms gap: (δ²/8)·ẍ


@pytest.mark.parametrize("tau", [1e-7, 2e-5, 4e-4, 5e-3])
def test_the_running_sums_are_the_recurrence(tau: float) -> None:
    """From a filter far faster than the samples (each step forgets the past) to one
    slower: the same as stepping `y ← e^{−Δ/τ}·y + c` node by node."""
    from inspectfly_logs.core import sensor

    rng = np.random.default_rng(4)
    nodes = np.cumsum(rng.uniform(0.1e-3, 0.6e-3, 400))
    contribution = rng.normal(0.0, 3.0, nodes.size - 1)
    y = sensor._decayed_sums(nodes, contribution, 1.5, tau)
    ref = np.empty(nodes.size)
    ref[0] = 1.5
    for i in range(nodes.size - 1):
        ref[i + 1] = np.exp(-(nodes[i + 1] - nodes[i]) / tau) * ref[i] + contribution[i]
    np.testing.assert_allclose(y, ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("rho", [0.99997, 0.9, 0.1, 1e-5, 1.0])
def test_the_first_order_recursion_is_scipys_lfilter(rho):
    from scipy.signal import lfilter

    from inspectfly_logs.core.sensor import first_order

    x = np.random.default_rng(0).normal(size=5000)
    expected = lfilter([0.3], [1.0, -rho], x, zi=[0.7])[0]
    assert np.allclose(first_order(x, rho, 0.3, 0.7), expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
