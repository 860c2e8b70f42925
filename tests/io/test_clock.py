"""Receive times without stamps, back on the sensor's regular clock (io/clock.py)."""

from __future__ import annotations

import numpy as np
import pytest

from inspectfly_logs.io import choose_signals, open_log, read_flight
from inspectfly_logs.io.clock import regular_ticks


def _received(period_ms: float, jitter_ms: float, n: int = 20000, lost: float = 0.0, seed: int = 1):
    rng = np.random.default_rng(seed)
    ticks = np.arange(n) * period_ms * 1e6 * (1 + 3e-6)  # the sensor's clock, 3 ppm fast
    ticks = ticks[rng.random(n) >= lost]
    late = np.rint(ticks + 4e6 + np.abs(rng.normal(0.0, jitter_ms * 1e6, ticks.size))).astype(np.int64)
    ramp = np.arange(late.size)
    return ticks, np.maximum.accumulate(late - ramp) + ramp  # a recorder keeps the order


@pytest.mark.parametrize("period_ms, jitter_ms", [(1.0, 0.4), (0.5, 0.3), (4.0, 0.8)])
def test_the_ticks_come_back_through_the_jitter(period_ms, jitter_ms):
    ticks, received = _received(period_ms, jitter_ms)
    found = regular_ticks(received)
    assert found is not None
    err = (found - ticks) - np.median(found - ticks)
    assert np.std(err) < 0.05 * jitter_ms * 1e6
    assert abs(np.median(found - received)) < 0.05 * jitter_ms * 1e6  # the topic's lag kept


@pytest.mark.parametrize("period_ms, jitter_ms, lost", [(1.0, 0.05, 0.002), (0.5, 0.1, 0.01), (1.0, 0.3, 0.03),
                                                        (4.0, 0.8, 0.01)])
def test_lost_samples_skip_ticks_found_from_the_clocks_phase(period_ms, jitter_ms, lost):
    ticks, received = _received(period_ms, jitter_ms, lost=lost)
    assert ticks.size < 20000 - 10
    found = regular_ticks(received)
    assert found is not None
    err = (found - ticks) - np.median(found - ticks)
    assert np.std(err) < 0.25 * np.std(received - ticks)
    assert np.mean(np.abs(err) > 0.25 * period_ms * 1e6) < 0.003  # a few late samples near a loss, at most


def test_losses_spread_evenly_over_a_short_log_are_counted_too():
    """1% lost over 1100 samples: the line's slope took them in, the median offsets of
    blocks stepped by half a period at most, and the times were put on that line, up to
    a period off (0.46 ms RMS at 1 kHz)."""
    ticks, received = _received(1.0, 0.05, n=1100, lost=0.01, seed=3)
    found = regular_ticks(received)
    assert found is not None
    err = (found - ticks) - np.median(found - ticks)
    assert np.max(np.abs(err)) < 0.1e6


def test_lost_samples_under_a_recorders_uniform_jitter():
    """A recorder's receive times within ±0.1 ms of a 2 kHz sensor's stamps, 0.2% lost."""
    rng = np.random.default_rng(4)
    ticks = np.arange(30000) * 0.5e6
    ticks = ticks[rng.random(ticks.size) >= 0.002]
    received = np.rint(ticks + 4.7e6 + rng.uniform(-1e5, 1e5, ticks.size)).astype(np.int64)
    found = regular_ticks(received)
    assert found is not None
    err = (found - ticks) - np.median(found - ticks)
    assert np.max(np.abs(err)) < 2e4  # 20 µs, against 100 µs of jitter


def test_a_lost_sample_or_no_clock_leaves_the_times_alone():
    assert regular_ticks(_received(1.0, 0.4, lost=0.005)[1]) is None  # jitter hides which tick was lost
    assert regular_ticks(_received(0.66, 0.6, lost=0.01)[1]) is None
    events = np.cumsum(np.random.default_rng(2).exponential(1e6, 5000)).astype(np.int64)
    assert regular_ticks(events) is None


def test_a_sample_far_off_leaves_the_times_alone_without_a_search_the_span_sizes(monkeypatch):
    """A damaged log's receive time 40 h late (the fuzzer's `times_far`) behind 442
    samples at 500 Hz: the phase search's steps shrink with the span, and it asked for
    35 million trial periods (minutes of CPU and gigabytes). A stretch that spans more
    ticks than twice its samples has lost most of them: no clock to count."""
    import inspectfly_logs.io.clock as clock

    asked = []
    search = clock._coherence_peak
    monkeypatch.setattr(clock, "_coherence_peak", lambda t, trials: asked.append(trials.size) or (
        search(t, trials) if trials.size < 10_000 else None))  # (a search that size not run: it would take minutes)
    ticks, received = _received(2.0, 0.05, n=443, seed=5)
    received[-1] += 145_135 * 10**9
    assert regular_ticks(received) is None
    assert max(asked, default=0) < 10_000
    ticks, received = _received(2.0, 0.05, n=4000, lost=0.01, seed=5)  # a clock that lost 1%: still counted
    found = regular_ticks(received)
    assert found is not None and 0 < max(asked) < 10_000
    assert np.std((found - ticks) - np.median(found - ticks)) < 0.25 * np.std(received - ticks)


def test_a_float64_force_is_read_on_its_own_clock(tmp_path):
    """No stamps: in receive time a 2 kHz pulse is distorted by jitter of half a sample."""
    from analysis_helpers import simulated as simulate_spec

    from inspectfly_logs.io.mcaplog import write_mcap

    simulated = simulate_spec({"surface": {"material": "concrete"}, "flight": {"seed": 8},
                               "sensors": {"force_rate_hz": 2000.0}})
    path = tmp_path / "float64.mcap"
    write_mcap(simulated.flight, path, types={"force": "Float64"}, receive_lag_s={"force": (0.004, 0.0004)})
    got = {}
    for time in ("log", "receive"):
        reader = open_log(path, time)
        got[time] = read_flight(reader, choose_signals(reader, {}))
    true_t = simulated.flight.signals["force"].t_ns
    for time, tol_us in (("log", 25), ("receive", None)):
        off = got[time].signals["force"].t_ns - true_t
        spread = np.std(off - np.median(off)) / 1e3
        assert (spread < tol_us) if tol_us else (spread > 100)
    assert any("regular clock" in w for w in got["log"].source.warnings)
    # Without the force's stamps every other topic is on a clock of its own, stamped or not
    others = ["command", "orientation", "position", "state", "velocity"]
    assert got["log"].source.own_clock == others
    reader = open_log(path, "header")
    on_headers = read_flight(reader, choose_signals(reader, {}))
    assert on_headers.source.own_clock == others
