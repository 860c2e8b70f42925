"""Receive times of a topic without header stamps, put back on its sensor's clock.

A `Float64` force has no stamp: its samples carry only the recorder's receive times,
which trail the sensor's own regular clock by a lag and jitter by a fraction of a
sample or more. A pulse of 15 samples is then distorted as much as by a bad sensor.
The sensor's clock is regular, so its ticks can be found again: the samples are
counted along, and a straight line through the receive times in blocks (a line: the
two clocks' rates differ by a few ppm) gives each tick's time. A lost sample skips a
tick; under jitter of a fraction of a period the skip is found from the clock's phase:
every receive time sits a lag behind a whole number of periods, lost samples or not.
The topic keeps its median receive lag, so its place beside the other topics is what
it was. Where the times are not those of a regular clock, they are left as they were.
"""

from __future__ import annotations

import numpy as np

BLOCK_SAMPLES = 4000  # a block's line: long enough to average the jitter, short against clock drift
MIN_SAMPLES = 200
MAX_SPREAD_PERIODS = 3.0  # the receive times' scatter about the ticks, in periods, beyond which it is no clock
SMOOTH_SAMPLES = 256  # the blocks whose median offsets show a lost sample
PHASE_SAMPLES = 4000  # the stretch the clock's period is found in where samples were lost
COARSE_SAMPLES = 800  # its first, wide search
PERIOD_RANGE = 0.06  # its search about the median gap, relative
COHERENCE_SIGMAS = 6.0  # the phase coherence a period needs, in units of chance's (1/√n)
MAX_MOVED_SHARE = 0.05  # the share of samples the counts' ordering may move before the jitter is too much
MAX_TICKS_PER_SAMPLE = 2.0  # a stretch spanning more ticks than this per sample lost most of them: no clock to count


def regular_ticks(t_ns: np.ndarray) -> np.ndarray | None:
    """The ticks of the regular clock behind receive times `t_ns` (increasing), or
    None where they are not a regular clock's (too few, or scattered too widely)."""
    n = t_ns.size
    if n < MIN_SAMPLES or not np.all(np.diff(t_ns) > 0):
        return None
    t = (t_ns - t_ns[0]).astype(np.float64)
    # A lost sample steps the times' offset from their count up by a period; the median
    # offset of each block of SMOOTH_SAMPLES sees such a step through the jitter, where
    # the losses are sparse (the line's slope takes evenly spread ones in, 1% of 1000
    # samples left steps of half a period at most). A gap of one and a half periods is
    # the other sign of one. Either way the ticks are counted from the clock's phase;
    # where the jitter hides which tick a sample was (no count) and the levels step, the
    # times are left alone.
    i = np.arange(n, dtype=np.float64)
    period = float(np.polyfit(i, t, 1)[0])  # (the median gap is biased by the jitter's ordering)
    offset = t - period * i
    whole = n // SMOOTH_SAMPLES * SMOOTH_SAMPLES
    level = np.median(offset[:whole].reshape(-1, SMOOTH_SAMPLES), axis=1)
    stepped = bool(np.any(np.abs(np.diff(level)) > 0.5 * period))
    gaps = np.diff(t)
    if stepped or np.any(gaps > 1.5 * float(np.median(gaps))):
        counted = _counted_ticks(t)
        if counted is not None and counted[0][-1] > n - 1:  # ticks were lost
            i, period = counted
        elif stepped:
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


def _clock_period(t: np.ndarray) -> float | None:
    """The period whose whole multiples the times `t` sit a constant lag behind (the
    peak of their phase coherence), or None where no period stands out of the jitter.
    Lost samples leave the phase alone, so this holds where a line through the times
    would take each lost sample's gap into the period. Searched on a short stretch over
    the lost share's range, then on the whole of `t` about that stretch's peak."""
    guess = float(np.median(np.diff(t)))
    if not guess > 0.0 or t[-1] - t[0] > MAX_TICKS_PER_SAMPLE * t.size * guess:
        # (a sample far off, a damaged log's: the search's steps shrink with the span, and
        # one time 40 h late in 443 samples at 500 Hz asked for 35 million trial periods)
        return None
    short = t[:COARSE_SAMPLES]
    cycles = (short[-1] - short[0]) / guess
    best = _coherence_peak(short, guess * (1.0 + np.arange(-PERIOD_RANGE, PERIOD_RANGE, 0.25 / cycles)))
    if best is None:
        return None
    cycles = (t[-1] - t[0]) / best
    width = guess / (short[-1] - short[0]) * best  # the short stretch's peak width, relative × period
    return _coherence_peak(t, best + np.arange(-2.0 * width, 2.0 * width, 0.25 * best / cycles))


def _coherence_peak(t: np.ndarray, trials: np.ndarray) -> float | None:
    coherence = np.concatenate([np.abs(np.exp(2j * np.pi * (t - t[0])[None, :] / part[:, None]).mean(axis=1))
                                for part in np.array_split(trials, max(1, trials.size // 32))])
    best = int(np.argmax(coherence))
    if coherence[best] < COHERENCE_SIGMAS / np.sqrt(t.size):
        return None
    if 0 < best < trials.size - 1:  # the peak between the trials (a parabola through three)
        a, b, c = coherence[best - 1:best + 2]
        return float(trials[best] + 0.5 * (trials[1] - trials[0]) * (a - c) / (a - 2 * b + c))
    return float(trials[best])


def _counted_ticks(t: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Each receive time's tick count where samples were lost, and the period; None
    where the jitter hides which tick a sample was taken at.

    In each block the count is the whole number of periods behind each time, taken
    about the block's mean phase; a sample late by more than half a period counts one
    too many, so the counts, less the samples' own, are made non-decreasing (losses
    only add up) by isotonic regression, which outvotes a few late ones."""
    from scipy.optimize import isotonic_regression

    period = _clock_period(t[:PHASE_SAMPLES])
    if period is None:
        return None
    n = t.size
    count = np.empty(n)
    moved = 0
    for lo in range(0, n, BLOCK_SAMPLES):
        cycles = t[lo:lo + BLOCK_SAMPLES] / period
        phase = np.angle(np.exp(2j * np.pi * cycles).mean()) / (2 * np.pi)
        whole = np.rint(cycles - phase)
        own = np.arange(whole.size, dtype=np.float64)
        lost = np.rint(isotonic_regression(whole - whole[0] - own).x)
        moved += int(np.count_nonzero(lost != whole - whole[0] - own))
        # on from the last block's count, by the whole periods between the two
        start = count[lo - 1] + max(1.0, float(np.rint((t[lo] - t[lo - 1]) / period))) if lo else 0.0
        count[lo:lo + whole.size] = start + own + lost - lost[0]
    if moved > MAX_MOVED_SHARE * n:
        return None
    return count, period
