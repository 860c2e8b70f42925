"""A contact's force against its set-point (physics.md §3, contract.md's `contact`):
the mean and the RMS error over its steady part only, from the moment the force is
steady, so the impact's transient is not counted."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.control import TARE_WINDOW_S
from .segment import ContactSpan, Segmentation


@dataclass
class ContactMetrics:
    span: ContactSpan
    mean_force_n: float | None  # over the steady part: None when the force never became steady
    force_error_rms_n: float | None
    noise_floor_n: float
    time_to_steady_s: float | None  # from the onset of the impact that began the contact
    desired_force_n: float
    desired_from: str
    t_steady: float | None = None  # when the steady part begins (report time, s)
    t_unsteady: float | None = None  # ... and when it ends, the retreat's start

    @property
    def steady_duration_s(self) -> float:
        if self.t_steady is None or self.t_unsteady is None:
            return 0.0
        return max(self.t_unsteady - self.t_steady, 0.0)


def controller_desired_force(seg: Segmentation) -> tuple[float, str] | None:
    """`F_d` as the controller held it, where no vehicle file gives it. Its force loop
    holds the force it sees, the raw sample less its tare (the mean of the flight's
    first 0.1 s, physics.md §4), at `F_d` on average; our bias-corrected force is the
    true one, which sits off `F_d` by however far the sensor's bias has drifted from
    the tare. About the contact's own median that offset is lost: on the validation
    flights the steady-part RMS came out 28% off the truth's (median), 7% with this.
    The median of the seen force over the contacts' second halves, pooled (one `F_d` a
    flight); None when the log's first 0.1 s is not free flight, or there is no contact."""
    t = seg.t
    if not seg.contacts or t.size == 0:
        return None
    tare_window = t < t[0] + TARE_WINDOW_S
    if seg.pulses and seg.pulses[0].t_onset < t[0] + TARE_WINDOW_S:
        return None  # the tare would hold a touch
    tare = float(np.mean(seg.force[tare_window]))
    halves = []
    for span in seg.contacts:
        seen = seg.force[(t >= span.t_start) & (t <= span.t_end)] - tare
        halves.append(seen[seen.size // 2:])
    seen = np.concatenate(halves)
    if seen.size == 0:
        return None
    return float(np.median(seen)), ("median over the contacts' second halves of the force as the controller "
                                    "saw it (less its tare, the mean of the log's first 0.1 s)")


def contact_metrics(seg: Segmentation, span: ContactSpan, desired: tuple[float, str] | None) -> ContactMetrics:
    """The paper's contact figures on the measured (bias-corrected) force, against
    `desired` (`F_d` and where it came from). The mean and the error RMS cover the
    steady part only (physics.md §3): the impact's transient at the start of a contact,
    and the retreat's unloading at its end, are not force-tracking errors."""
    t, f = seg.t, seg.corrected
    sel = (t >= span.t_start) & (t <= span.t_end)
    fs, ts = f[sel], t[sel]
    if desired is None:
        half = fs[fs.size // 2:]
        f_d, how = float(np.median(half)), "median force of the contact's second half"
    else:
        f_d, how = desired
    onset = (seg.impacts[span.impact_index].pulses[0].t_onset if span.impact_index is not None
             else span.t_start)
    tol = max(0.05 * f_d, 3 * seg.noise_n)
    t_steady = None
    # The rule is tested on a 10 ms moving mean: on raw samples a 3σ band is left by
    # noise alone somewhere in most 0.2 s windows.
    n_avg = max(1, int(round(0.01 / max(float(np.median(np.diff(ts))) if ts.size > 1 else 0.01, 1e-6))))
    smooth = np.convolve(fs, np.ones(n_avg) / n_avg, mode="same") if fs.size >= n_avg else fs
    ok = np.abs(smooth - f_d) <= tol
    run_start = None
    for ti, flag in zip(ts, ok):
        if flag:
            run_start = ti if run_start is None else run_start
            if ti - run_start >= 0.2:
                t_steady = float(run_start)
                break
        else:
            run_start = None
    if t_steady is None:
        return ContactMetrics(span, None, None, seg.noise_n, None, f_d, how)
    # It ends where the force leaves the band for the last time: the retreat's unloading
    # (tens of ms from F_d down to F_off) is no more a tracking error than the impact.
    t_left = float(ts[np.nonzero(ok)[0][-1]])
    part = fs[(ts >= t_steady) & (ts <= t_left)]
    return ContactMetrics(span, float(np.mean(part)), float(np.sqrt(np.mean((part - f_d) ** 2))),
                          seg.noise_n, t_steady - onset, f_d, how, t_steady, t_left)
