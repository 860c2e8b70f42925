"""Cutting a flight into pulses, impacts, contacts and phases (physics.md §3).

Pure numerics on a Flight's signals. A *pulse* is one physical contact (force onset
to its return to the baseline); pulses no more than `bounce_gap_s` apart form an
*impact* (its first pulse and its bounces); a *contact* is force above `force_off_n`
sustained for `contact_min_s` or longer (far longer than any impact lasts), with
drops shorter than `loss_time_s` counted as losses of contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..defaults import BOUNCE_GAP_S
from ..flight import STATE_NAMES, ControllerState, Flight, Signal

CONTACT_MIN_S = 0.5
PHASE_NAMES = ("free", "approach", "impact", "contact", "retreat")


@dataclass(frozen=True)
class SegmentParams:
    bounce_gap_s: float = BOUNCE_GAP_S
    force_off_n: float = 0.4  # the controller's F_off: ends a contact
    loss_time_s: float = 0.05
    contact_min_s: float = CONTACT_MIN_S
    on_sigmas: float = 6.0  # onset: above max(on_sigmas·σ, min_on_n) ...
    min_on_n: float = 0.25
    off_fraction: float = 0.5  # ... off below off_fraction of that (hysteresis)
    impact_window_s: float = 0.03


@dataclass
class Pulse:
    i0: int  # first force sample in contact
    i1: int  # last force sample in contact
    t_onset: float  # baseline crossings, interpolated (s from the origin)
    t_separation: float
    baseline_n: float  # the bias, re-zeroed from the free flight just before
    peak_force_n: float
    held: bool  # force sustained for contact_min_s or longer: no rebound
    on_n: float = 0.0  # the onset threshold where it began (from the local noise)

    @property
    def duration_s(self) -> float:
        return self.t_separation - self.t_onset

    @property
    def samples(self) -> int:
        return self.i1 - self.i0 + 1


@dataclass
class Impact:
    pulses: list[Pulse]


@dataclass
class ContactSpan:
    t_start: float
    t_end: float
    losses: int
    impact_index: int | None  # the impact that began it


@dataclass
class Phase:
    phase: str
    t_start: float
    t_end: float


@dataclass
class Segmentation:
    force: np.ndarray  # oriented (compression positive), raw bias included
    t: np.ndarray  # force sample times, s
    sign: float
    noise_n: float  # RMS noise floor of the force in free flight
    baseline: np.ndarray  # the bias at each force sample
    pulses: list[Pulse]
    impacts: list[Impact]
    contacts: list[ContactSpan]
    phases: list[Phase]
    phase_source: str
    warnings: list[str] = field(default_factory=list)

    @property
    def corrected(self) -> np.ndarray:
        return self.force - self.baseline


def noise_sigma(values: np.ndarray) -> float:
    """Robust noise: the MAD of first differences (insensitive to slow drift and pulses)."""
    if values.size < 3:
        return 0.0
    d = np.diff(values)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def orient(values: np.ndarray) -> float:
    """+1 or −1, so that compression is positive: the largest excursion from the median."""
    med = np.median(values)
    return 1.0 if (values.max() - med) >= (med - values.min()) else -1.0


def bin_medians(t: np.ndarray, f: np.ndarray, bin_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Medians of `f` in bins of `bin_s` (NaN where a bin is empty) and each sample's bin,
    by one sort rather than a loop over bins (a 2-hour log has 360 000 bins of 20 ms)."""
    idx = ((t - t[0]) / bin_s).astype(np.int32 if (t[-1] - t[0]) / bin_s < 2**31 - 1 else np.int64)
    n_bins = int(idx[-1]) + 1
    counts = np.bincount(idx, minlength=n_bins)
    span = float(np.ptp(f)) if f.size else 0.0
    # One float sort by (bin, value): the value, scaled into [0, 1), below the bin number.
    key = f - f.min()
    key *= 1.0 / (span * 1.000001 + 1e-300)
    key += idx
    order = np.argsort(key, kind="stable")
    del key
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    lo = f[order[np.minimum(starts + (counts - 1) // 2, f.size - 1)]]
    hi = f[order[np.minimum(starts + counts // 2, f.size - 1)]]
    med = np.where(counts > 0, 0.5 * (lo + hi), np.nan)
    return med, idx


def binned(t: np.ndarray, values: np.ndarray, bin_s: float, min_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(centre times, medians) of the bins holding at least `min_count` samples."""
    med, idx = bin_medians(t, values, bin_s)
    counts = np.bincount(idx, minlength=med.size)
    centres = np.bincount(idx, weights=t, minlength=med.size) / np.maximum(counts, 1)
    keep = counts >= min_count
    return centres[keep], med[keep]


def _baseline(t: np.ndarray, f: np.ndarray, active: np.ndarray, bin_s: float = 0.5) -> np.ndarray:
    """The slowly drifting bias: medians of quiet samples in bins, interpolated."""
    quiet = ~active
    if not quiet.any():
        return np.full_like(f, np.median(f))
    fq = f[quiet]
    centres, levels = binned(t[quiet], fq, bin_s, 5)
    if centres.size == 0:
        return np.full_like(f, np.median(fq))
    return np.interp(t, centres, levels)


def sustained_runs(t: np.ndarray, f: np.ndarray, level: float, merge_gap: float,
                   min_duration: float) -> list[tuple[int, int, int]]:
    """Runs of `f > level` merged across drops up to `merge_gap` long, kept when they
    last `min_duration` or more: (first index, last index, merged drops)."""
    above = f > level
    edges = np.diff(np.concatenate([[0], above.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    runs: list[list[int]] = []
    for s, e in zip(starts.tolist(), ends.tolist()):
        if runs and t[s] - t[runs[-1][1]] <= merge_gap:
            runs[-1][1] = e
            runs[-1][2] += 1
        else:
            runs.append([s, e, 0])
    return [(s, e, n) for s, e, n in runs if t[e] - t[s] >= min_duration]


def _crossing(t: np.ndarray, f: np.ndarray, level: float, inside: int, outside: int) -> float:
    """Where the force crosses `level` between an inside and an outside sample."""
    fi, fo = f[inside] - level, f[outside] - level
    if fi <= 0 or fo >= 0 or fi == fo:
        return float(t[outside] if fo >= 0 else 0.5 * (t[inside] + t[outside]))
    return float(t[outside] + (t[inside] - t[outside]) * (0 - fo) / (fi - fo))


#: the pre-onset level: medians of LEVEL_BIN_S bins over the LEVEL_BINS bins before
LEVEL_BIN_S, LEVEL_BINS = 0.02, 10
NOISE_BIN_S = 2.0  # the local noise: robust spread in bins this long


def _pre_level(t: np.ndarray, levels: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """At each sample, the force's level over the 0.2 s before its 20 ms bin: what a pulse
    rises from. A bias that walks or steps over seconds moves it along; a touch, which
    rises in milliseconds, stands out from it. `levels`: bin_medians(t, f, LEVEL_BIN_S)."""
    med, idx = levels
    filled = np.where(np.isnan(med), np.interp(np.arange(med.size), np.nonzero(~np.isnan(med))[0],
                                               med[~np.isnan(med)]), med)
    padded = np.concatenate([np.full(LEVEL_BINS, filled[0]), filled])
    windows = np.lib.stride_tricks.sliding_window_view(padded, LEVEL_BINS)[: med.size]
    return np.median(windows, axis=1)[idx]


def local_noise(t: np.ndarray, f: np.ndarray, quiet: np.ndarray, levels: tuple[np.ndarray, np.ndarray]
                ) -> np.ndarray:
    """The noise around each sample: the robust spread of the quiet force about its 20 ms
    level, in 2 s bins, never below the white-noise estimate from first differences.
    (Differences alone under-read a low-passed sensor's noise, whose neighbours are alike.)"""
    med, idx = levels
    resid = np.abs(f - med[idx])[quiet]
    floor = noise_sigma(f[quiet]) if quiet.sum() > 2 else noise_sigma(f)
    if resid.size < 20:
        return np.full(f.size, floor)
    centres, spread = binned(t[quiet], resid, NOISE_BIN_S, 20)
    if centres.size == 0:
        return np.full(f.size, floor)
    # The MAD about a median of n samples reads low by about √((n−1)/n); n is the bin's size.
    n = max(2.0, LEVEL_BIN_S * f.size / max(float(t[-1] - t[0]), 1e-9))
    sigma = 1.4826 * spread * np.sqrt(n / (n - 1.0))
    return np.maximum(np.interp(t, centres, sigma), floor)


CHAIN_S = 0.25  # a rise this soon after a pulse's end is judged against that pulse's level


def _rises(t: np.ndarray, f: np.ndarray, threshold: np.ndarray, off_fraction: float,
           levels: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Samples inside a pulse, found without a baseline: where the force rises above its
    own pre-onset level by more than `threshold`, then on until it falls back to within
    `off_fraction` of that threshold of the level it rose from (a held contact too).
    Bounces, and a force that climbs back into a contact after them, are judged against
    the level before their impact (the rolling level has risen with the impact)."""
    level = _pre_level(t, levels)
    rise = f - level > threshold
    active = np.zeros(f.size, dtype=bool)
    starts = np.nonzero(rise & ~np.concatenate([[False], rise[:-1]]))[0]
    end = -1
    for s in starts.tolist():
        if s <= end:
            continue
        base = level[s]
        while True:
            below = np.nonzero(f[s:] - base <= off_fraction * threshold[s])[0]
            end = s + (int(below[0]) if below.size else f.size - s) - 1
            active[s : end + 1] = True
            stop = int(np.searchsorted(t, t[end] + CHAIN_S, side="right")) if end + 1 < f.size else end + 1
            again = np.nonzero(f[end + 1 : stop] - base > threshold[end + 1 : stop])[0]
            if again.size == 0:
                break
            s = end + 1 + int(again[0])
    return active


def find_pulses(t: np.ndarray, f: np.ndarray, p: SegmentParams) -> tuple[list[Pulse], np.ndarray, float]:
    """Pulses by hysteresis on the bias-corrected force; returns (pulses, baseline, σ).

    The bias is tracked locally (bins of quiet samples), and a pulse is judged against
    the local noise, so that a long log's wandering bias and its temperature steps are
    not taken for touches."""
    def grown(mask: np.ndarray, radius: int = 5) -> np.ndarray:
        """Each active sample widened by `radius` samples a side (so that the quiet
        samples are really quiet); a running sum, right for a force of any length."""
        c = np.concatenate([[0], np.cumsum(mask, dtype=np.int64)])
        idx = np.arange(mask.size)
        return (c[np.minimum(idx + radius + 1, mask.size)] - c[np.maximum(idx - radius, 0)]) > 0

    levels = bin_medians(t, f, LEVEL_BIN_S)
    sigma = local_noise(t, f, np.ones(f.size, dtype=bool), levels)
    on = np.maximum(p.on_sigmas * sigma, p.min_on_n)
    grow = grown(_rises(t, f, on, p.off_fraction, levels))
    base = _baseline(t, f, grow)
    for _ in range(2):
        sigma = local_noise(t, f, ~grow, levels)
        on = np.maximum(p.on_sigmas * sigma, p.min_on_n)
        grow = grown((f - base) > p.off_fraction * on)
        base = _baseline(t, f, grow)
    quiet_noise = float(np.std((f - base)[~grow])) if (~grow).sum() > 10 else float(np.median(sigma))
    pulses: list[Pulse] = []
    g = f - base
    above_off = g > p.off_fraction * on
    edges = np.diff(np.concatenate([[0], above_off.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    for s, e in zip(starts.tolist(), ends.tolist()):
        seg = g[s : e + 1]
        level_on = on[s : e + 1]
        if not ((seg > level_on).sum() >= 2 or (seg - 3 * level_on).max() > 0):
            continue
        # Extend out to the baseline crossings (to the noise floor: a tail below it
        # carries no impulse worth the noise samples it would take in).
        floor = max(2.0 * quiet_noise, 1e-9)
        while s > 0 and g[s - 1] > floor and (not pulses or s - 1 > pulses[-1].i1):
            s -= 1
        while e + 1 < g.size and g[e + 1] > floor:
            e += 1
        # Re-zero from the free flight just before the pulse.
        t_on = t[s]
        lo, hi = np.searchsorted(t, [t_on - 0.3, t_on - 0.01])
        pre = ~grow[lo:hi]
        level = float(np.median(f[lo:hi][pre])) if pre.sum() >= 5 else float(base[s])
        t0 = _crossing(t, f, level, s, s - 1) if s > 0 else float(t[s])
        t1 = _crossing(t, f, level, e, e + 1) if e + 1 < g.size else float(t[e])
        pulses.append(Pulse(int(s), int(e), t0, t1, level, float(seg.max()),
                            held=(t1 - t0) >= p.contact_min_s, on_n=float(on[s])))
    return pulses, base, float(quiet_noise)


def group_impacts(pulses: list[Pulse], t: np.ndarray, gap: float,
                  held_by_controller: np.ndarray | None = None) -> list[Impact]:
    """Pulses no more than `gap` apart form one impact: apart by the samples, from the
    last one in contact to the next one in contact, the longest gap they allow. Where
    the samples cannot tell (a gap within a sample interval of `gap`), the pulse stands
    as an impact of its own: its estimates are the same either way, while taken for a
    bounce it would hide a touch from the impacts and, ending in contact, take the CoR
    of the impact before (an independent simulator's touch 50.08 ms after a separation,
    read as 49.97 ms, did both).

    `held_by_controller` (one flag a pulse): the force stayed above its baseline through
    the drop before the pulse and the logged state says `contact` all through it, so
    the controller kept pushing and the pulse continues its impact's contact (a loss of
    contact, not a new impact), however long the drop."""
    impacts: list[Impact] = []
    for k, pulse in enumerate(pulses):
        near = impacts and float(t[pulse.i0]) - float(t[impacts[-1].pulses[-1].i1]) <= gap
        if impacts and (near or (held_by_controller is not None and held_by_controller[k])):
            impacts[-1].pulses.append(pulse)
        else:
            impacts.append(Impact([pulse]))
    return impacts


def find_contacts(t: np.ndarray, corrected: np.ndarray, impacts: list[Impact],
                  p: SegmentParams) -> list[ContactSpan]:
    spans = []
    onsets = np.array([imp.pulses[0].t_onset for imp in impacts])
    for s, e, losses in sustained_runs(t, corrected, p.force_off_n, p.loss_time_s, p.contact_min_s):
        before = np.nonzero(onsets <= t[s] + 1e-9)[0]
        spans.append(ContactSpan(float(t[s]), float(t[e]), losses, int(before[-1]) if before.size else None))
    return spans


def _phases_from_state(state: Signal, t_end: float) -> list[Phase]:
    names = {"hover": "free", "approach": "approach", "impact": "impact", "contact": "contact",
             "retreat": "retreat"}
    phases: list[Phase] = []
    times = state.t
    for t, code in zip(times, state.values):
        name = names[STATE_NAMES[int(code)]]
        if phases and phases[-1].phase == name:
            continue
        if phases:
            phases[-1].t_end = float(t)
        phases.append(Phase(name, float(t), t_end))
    return phases


def _phases_from_signals(flight: Flight, impacts: list[Impact], contacts: list[ContactSpan],
                         t_start: float, t_end: float, window: float) -> list[Phase]:
    """approach / impact / contact / retreat around each impact, from force and velocity.

    Between two impacts (or an impact and the log's end) the retreat runs from the
    end of the impact (or contact) until the receding speed falls below 20% of its
    peak; the next approach starts where the speed toward the surface last rose above
    20% of the speed at its onset. Where the two overlap they split at the velocity's
    zero crossing. Without a velocity signal only impacts and contacts are marked.
    """
    vel = flight.get("velocity")
    t_v = vel.t if vel is not None else np.empty(0)
    v = vel.values if vel is not None else np.empty(0)
    events: list[tuple[float, float, bool]] = []  # (start, end, held) of each impact
    for k, imp in enumerate(impacts):
        first, last = imp.pulses[0], imp.pulses[-1]
        held = [c for c in contacts if c.impact_index == k]
        if held:
            events.append((first.t_onset, held[-1].t_end, True))
        else:
            events.append((first.t_onset, last.t_separation, False))
    marks: list[Phase] = []
    for k, (start, end, is_held) in enumerate(events):
        if is_held:
            split = min(max(start + window, contacts[[c.impact_index for c in contacts].index(k)].t_start + window),
                        end)
            marks += [Phase("impact", start, split), Phase("contact", split, end)]
        else:
            marks.append(Phase("impact", start, end))
    if t_v.size < 4:
        return _fill_free(marks, t_start, t_end)
    bounds = [t_start] + [e for _, e, _ in events]
    for k, (start, end, _) in enumerate(events):
        # The approach into impact k.
        lo = bounds[k]
        sel = (t_v > lo) & (t_v < start)
        if sel.sum() >= 2:
            tv, vv = t_v[sel], v[sel]
            v_in = float(np.median(vv[-3:]))
            if v_in > 0:
                slow = np.nonzero(vv < 0.2 * v_in)[0]
                a_start = float(tv[slow[-1]]) if slow.size else lo
                marks.append(Phase("approach", a_start, start))
        # The retreat after impact k.
        hi = events[k + 1][0] if k + 1 < len(events) else t_end
        sel = (t_v > end) & (t_v < hi)
        if sel.sum() >= 2:
            tv, vv = t_v[sel], v[sel]
            i_min = int(np.argmin(vv))
            if vv[i_min] < 0:
                settled = np.nonzero(vv[i_min:] > 0.2 * vv[i_min])[0]
                r_end = float(tv[i_min + settled[0]]) if settled.size else hi
                marks.append(Phase("retreat", end, r_end))
    # Where a retreat runs into the next approach, split at the velocity's zero crossing.
    marks.sort(key=lambda m: m.t_start)
    for a, b in zip(marks, marks[1:]):
        if a.phase == "retreat" and b.phase == "approach" and b.t_start < a.t_end:
            sel = (t_v >= a.t_start) & (t_v <= b.t_end)
            up = np.nonzero(v[sel] > 0)[0]
            cut = float(t_v[sel][up[0]]) if up.size else b.t_start
            a.t_end = b.t_start = min(max(cut, a.t_start), b.t_end)
    return _fill_free(marks, t_start, t_end)


def _fill_free(marks: list[Phase], t_start: float, t_end: float) -> list[Phase]:
    phases: list[Phase] = []
    cursor = t_start
    for ph in sorted(marks, key=lambda m: m.t_start):
        start = max(ph.t_start, cursor)
        if start >= ph.t_end:
            continue
        if start > cursor:
            phases.append(Phase("free", cursor, start))
        phases.append(Phase(ph.phase, start, ph.t_end))
        cursor = ph.t_end
    if cursor < t_end:
        phases.append(Phase("free", cursor, t_end))
    return phases


def _state_disagreements(state: Signal, impacts: list[Impact], contacts: list[ContactSpan],
                         tolerance: float = 0.02) -> list[str]:
    """Where the controller's logged state and the force signal tell different stories."""
    notes = []
    t, codes = state.t, state.values.astype(int)
    impact = ControllerState.IMPACT
    entries = t[1:][(codes[1:] == impact) & (codes[:-1] != impact)]
    onsets = np.array([imp.pulses[0].t_onset for imp in impacts]) if impacts else np.empty(0)
    for onset in onsets:
        near = entries[(entries >= onset - tolerance) & (entries <= onset + tolerance + 0.01)]
        if near.size == 0:
            later = entries[entries > onset]
            when = f"at {later[0]:.3f} s" if later.size else "never"
            notes.append(f"controller state: impact at {onset:.3f} s in the force, "
                         f"but the state entered 'impact' {when}")
    for entry in entries:
        if onsets.size == 0 or np.min(np.abs(onsets - entry)) > tolerance + 0.01:
            notes.append(f"controller state: 'impact' at {entry:.3f} s with no force onset "
                         f"within {tolerance * 1e3:.0f} ms")
    in_contact = codes == ControllerState.CONTACT
    edges = np.diff(np.concatenate([[0], in_contact.astype(np.int8), [0]]))
    for s, e in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1):
        t0, t1 = t[s], t[e]
        if t1 - t0 >= CONTACT_MIN_S and not any(c.t_start < t1 and c.t_end > t0 for c in contacts):
            notes.append(f"controller state: 'contact' {t0:.3f}–{t1:.3f} s without a sustained force")
    for c in contacts:
        overlap = in_contact & (t >= c.t_start) & (t <= c.t_end)
        if not overlap.any():
            notes.append(f"controller state: sustained force {c.t_start:.3f}–{c.t_end:.3f} s, "
                         "but the state never was 'contact'")
    return notes


HOVER_MARGIN_S = (0.05, 0.25)  # a pulse's hover: the state before its onset and after its end
HOVER_FACTOR = 2.0  # in a hover the controller never reacted to, a pulse needs this × the onset threshold
MAX_RISE_S = 0.05  # ... and to pass the threshold this soon after its onset (a touch rises in ms)
STILL_TOUCHING_Z = 3.0  # a drop's mean force this many standard errors above the baseline: still touching


def _state_through(state: Signal, t0: float, t1: float, code: ControllerState) -> bool:
    """Whether the logged state is `code` from `t0` (the sample before it on) to `t1`."""
    t = state.t
    lo = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
    hi = int(np.searchsorted(t, t1, side="right"))
    codes = state.values[lo:hi]
    return codes.size > 0 and bool(np.all(codes == code))


def _still_touching(corrected: np.ndarray, before: Pulse, after: Pulse, noise: float) -> bool:
    """Whether the force between two pulses sat above its baseline (its mean more than
    STILL_TOUCHING_Z standard errors up): the tool never left, the force only dipped
    under the detector's threshold. After a bounce the state may read `contact` (the
    force was still above F_off at the window's end) through a free flight the
    contract makes a new impact: the sweep's drawn windows had 5 touches 50–53 ms
    after a bounce joined to it, their drops' force at −2.6 to +1.2 standard errors;
    a held foam contact's dip, truly touching, sat at +7.4."""
    drop = corrected[before.i1 + 1 : after.i0]
    return drop.size > 0 and float(np.mean(drop)) > STILL_TOUCHING_Z * max(noise, 1e-9) / math.sqrt(drop.size)


def _touch_in_hover(t: np.ndarray, corrected: np.ndarray, pulse: Pulse) -> bool:
    """The stronger case a pulse in an unreacting hover must make: a clear peak, reached fast."""
    if pulse.peak_force_n < HOVER_FACTOR * pulse.on_n:
        return False
    above = np.nonzero(corrected[pulse.i0 : pulse.i1 + 1] > pulse.on_n)[0]
    return above.size > 0 and t[pulse.i0 + above[0]] - pulse.t_onset <= MAX_RISE_S


def segment(flight: Flight, params: SegmentParams, sign: float | None = None) -> Segmentation:
    """Pulses, impacts, contacts and phases of a flight (the force must have samples)."""
    force = flight.signals["force"]
    t = force.t
    raw = np.asarray(force.values, dtype=np.float64)  # no copy of a float64 signal
    warnings: list[str] = []
    if sign is None:
        sign = orient(raw)
        if sign < 0:
            warnings.append("the force was logged with compression negative; its sign was reversed")
    f = raw if sign == 1.0 else sign * raw
    pulses, base, noise = find_pulses(t, f, params)
    corrected = f - base
    state = flight.get("state")
    if state is not None and len(state):
        weak = [p for p in pulses if not _touch_in_hover(t, corrected, p) and _state_through(
            state, p.t_onset - HOVER_MARGIN_S[0], p.t_separation + HOVER_MARGIN_S[1], ControllerState.HOVER)]
        if weak:
            pulses = [p for p in pulses if p not in weak]
            warnings.append(f"{len(weak)} force pulse{'s' if len(weak) > 1 else ''} during a logged hover that the "
                            "controller never reacted to, too weak or too slow to be a touch, "
                            f"{'were' if len(weak) > 1 else 'was'} left out (largest "
                            f"{max(p.peak_force_n for p in weak):.2f} N)")
    held = None
    if state is not None and len(state) and pulses:
        held = np.array([k > 0 and _still_touching(corrected, pulses[k - 1], p, noise)
                         and _state_through(state, pulses[k - 1].t_separation, p.t_onset, ControllerState.CONTACT)
                         for k, p in enumerate(pulses)])
    impacts = group_impacts(pulses, t, params.bounce_gap_s, held)
    contacts = find_contacts(t, corrected, impacts, params)
    t_start, t_end = 0.0, max(flight.source.duration_s, float(t[-1]) if t.size else 0.0)
    if state is not None and len(state):
        phases = _phases_from_state(state, t_end)
        if phases and phases[0].t_start > t_start:
            phases.insert(0, Phase("free", t_start, phases[0].t_start))
        source = "controller state"
        warnings += _state_disagreements(state, impacts, contacts)
    else:
        phases = _phases_from_signals(flight, impacts, contacts, t_start, t_end, params.impact_window_s)
        source = "signals"
    return Segmentation(f, t, sign, noise, base, pulses, impacts, contacts, phases, source, warnings)
