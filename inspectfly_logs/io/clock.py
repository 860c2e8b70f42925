"""Receive times of a topic without header stamps, put back on its sensor's clock.

A `Float64` force has no stamp: its samples carry only the recorder's receive times,
which trail the sensor's own regular clock by a lag and jitter by a fraction of a
sample or more. A pulse of 15 samples is then distorted as much as by a bad sensor.
The sensor's clock is regular, so its ticks can be found again: the samples are
counted along (a gap of two periods is a dropped sample), and a straight line through
the receive times in blocks (a line: the two clocks' rates differ by a few ppm) gives
each tick's time. The topic keeps its median receive lag, so its place beside the
other topics is what it was. Where the times are not those of a regular clock, they
are left as they were.
"""

from __future__ import annotations

import numpy as np

BLOCK_SAMPLES = 4000  # a block's line: long enough to average the jitter, short against clock drift
MIN_SAMPLES = 200
MAX_SPREAD_PERIODS = 3.0  # the receive times' scatter about the ticks, in periods, beyond which it is no clock
SMOOTH_SAMPLES = 256  # the blocks whose median offsets show a lost sample


def regular_ticks(t_ns: np.ndarray) -> np.ndarray | None:
    """The ticks of the regular clock behind receive times `t_ns` (increasing), or
    None where they are not a regular clock's (too few, or scattered too widely)."""
    n = t_ns.size
    if n < MIN_SAMPLES or not np.all(np.diff(t_ns) > 0):
        return None
    t = (t_ns - t_ns[0]).astype(np.float64)
    # A lost sample steps the times' offset from their count up by a period; the median
    # offset of each block of SMOOTH_SAMPLES sees such a step through the jitter. Where a
    # tick was lost, which one is not certain under jitter near a period: the times are
    # left alone.
    i = np.arange(n, dtype=np.float64)
    period = float(np.polyfit(i, t, 1)[0])  # (the median gap is biased by the jitter's ordering)
    offset = t - period * i
    whole = n // SMOOTH_SAMPLES * SMOOTH_SAMPLES
    level = np.median(offset[:whole].reshape(-1, SMOOTH_SAMPLES), axis=1)
    if np.any(np.abs(np.diff(level)) > 0.5 * period):
        return None
    ticks = np.empty(n)
    for lo in range(0, n, BLOCK_SAMPLES):
        hi = min(lo + BLOCK_SAMPLES, n)
        if hi - lo < MIN_SAMPLES and lo > 0:  # a short last block: the previous block's line
            lo_fit = max(hi - BLOCK_SAMPLES, 0)
        else:
            lo_fit = lo
        slope, icpt = np.polyfit(i[lo_fit:hi], t[lo_fit:hi], 1)
        ticks[lo:hi] = icpt + slope * i[lo:hi]
    resid = t - ticks
    q1, q3 = np.percentile(resid, [25.0, 75.0])
    if q3 - q1 > MAX_SPREAD_PERIODS * period or np.any(np.diff(ticks) <= 0):
        return None
    ticks += float(np.median(resid))  # the topic's median receive lag kept
    return t_ns[0] + np.rint(ticks).astype(np.int64)
