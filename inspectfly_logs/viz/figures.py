"""The report's figures, like the paper's: the three-stage plot of a flight, one
close-up per impact with the fitted model, and the bounces' velocity traces.

matplotlib's object API (`Figure`, no pyplot): no global state, no backend to choose,
no display needed. Each PNG is written whole or not at all.
"""

from __future__ import annotations

import io
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..analysis.analyze import Analysis
from ..analysis.pulse_fit import fitted_force
from ..io.atomic import atomic_write
from ..parallel import fork_map
from ..report.analysis import PhaseRow, Report, pulse_summary, verdict_text

PHASE_COLORS = {"free": "#969696", "approach": "#1f77b4", "impact": "#d62728", "contact": "#2ca02c",
                "retreat": "#ff7f0e"}
MAX_LINE_POINTS = 20_000  # beyond this a trace is drawn as its min/max envelope per bin
DPI = 110


def envelope(t: np.ndarray, v: np.ndarray, bins: int = MAX_LINE_POINTS // 2) -> tuple[np.ndarray, np.ndarray]:
    """A long trace as the minimum and maximum of each bin, in time order: every peak
    (an impact lasts a few samples) survives, at a fraction of the points."""
    if t.size <= 2 * bins:
        return t, v
    size = -(-t.size // bins)
    padded = np.pad(v, (0, bins * size - v.size), mode="edge").reshape(bins, size)
    offsets = np.arange(bins) * size
    i_lo, i_hi = offsets + padded.argmin(axis=1), offsets + padded.argmax(axis=1)
    idx = np.minimum(np.column_stack([np.minimum(i_lo, i_hi), np.maximum(i_lo, i_hi)]).ravel(), t.size - 1)
    return t[idx], v[idx]


def _save(fig: Figure, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    def write(handle) -> None:
        handle.write(buf.getvalue())

    atomic_write(path, write, binary=True)
    return path


def _title(lines: list[str], width: int = 120) -> str:
    return "\n".join(textwrap.fill(line, width, subsequent_indent="    ") for line in lines)


def _phase_marks(ax, phases: list[PhaseRow], labels: bool = False) -> None:
    total = max((p["t_end"] for p in phases), default=1.0) - min((p["t_start"] for p in phases), default=0.0)
    for p in phases:
        ax.axvspan(p["t_start"], p["t_end"], color=PHASE_COLORS.get(p["phase"], "#999999"), alpha=0.08, lw=0)
        ax.axvline(p["t_start"], color="0.35", ls="--", lw=0.7)
        if labels and p["t_end"] - p["t_start"] > 0.04 * total:
            ax.text(0.5 * (p["t_start"] + p["t_end"]), 1.02, p["phase"], transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=7, color=PHASE_COLORS.get(p["phase"], "0.3"))


def flight_figure(an: Analysis, report: Report, path: Path) -> Path:
    """Position, velocity and force against time, the phase boundaries dashed."""
    fl, seg = an.flight, an.segmentation
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    pos, vel, cmd = fl.get("position"), fl.get("velocity"), fl.get("command")
    for ax, sig, label in ((axes[0], pos, "normal position (m)"), (axes[1], vel, "normal velocity (m/s)")):
        if sig is not None and len(sig):
            ax.plot(*envelope(sig.t, sig.values), color="#1f77b4", lw=0.9)
        else:
            ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center", color="0.5")
        ax.set_ylabel(label)
    axes[2].plot(*envelope(seg.t, seg.corrected), color="#1f77b4", lw=0.9, label="force (bias-corrected)")
    if cmd is not None and len(cmd):
        axes[2].plot(*envelope(cmd.t, cmd.values), color="#ff7f0e", lw=0.9, label="command")
    for imp in an.impacts:
        axes[2].axvline(imp[0].t_onset, color="#d62728", lw=0.8, alpha=0.6)
    axes[2].set_ylabel("normal force (N)")
    axes[2].set_xlabel("time from the log's origin (s)")
    axes[2].legend(loc="upper right", fontsize=8)
    for k, ax in enumerate(axes):
        _phase_marks(ax, report["phases"], labels=k == 0)
        ax.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(_title([f"{Path(report['source']['path']).name}: {len(an.impacts)} impacts",
                          f"surface: {verdict_text(report)}"]), fontsize=9)
    return _save(fig, path)


def impact_figure(an: Analysis, report: Report, k: int, path: Path) -> Path:
    """Impact k (from 0): the measured force with the fitted model, and the velocity."""
    seg, imp, rep = an.segmentation, an.impacts[k], report["impacts"][k]
    t0 = imp[0].t_onset
    last = imp[-1]
    t1 = last.t_separation if last.t_separation is not None else last.t_onset + 0.3
    lo, hi = t0 - 0.04, t1 + 0.04
    fig = Figure(figsize=(8, 6))  # fixed margins: constrained layout would double the cost of each
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.09, top=0.9, hspace=0.08)
    ax_f, ax_v = fig.subplots(2, 1, sharex=True, height_ratios=[3, 2])
    sel = (seg.t >= lo) & (seg.t <= hi)
    ax_f.plot(seg.t[sel], seg.corrected[sel], ".-", color="#1f77b4", ms=3, lw=0.7, label="measured")
    for b, p in enumerate(imp):
        fitted = fitted_force(seg, p.pulse, p.fit)
        if fitted is not None:
            ax_f.plot(*fitted, color="#d62728", lw=1.4, label="fitted model" if b == 0 else None)
        for ax in (ax_f, ax_v):
            ax.axvline(p.t_onset, color="0.3", ls="--", lw=0.8)
            if p.t_separation is not None:
                ax.axvline(p.t_separation, color="0.3", ls=":", lw=0.8)
    cmd = an.flight.get("command")
    if cmd is not None and len(cmd):
        c_sel = (cmd.t >= lo) & (cmd.t <= hi)
        ax_f.step(cmd.t[c_sel], cmd.values[c_sel], where="post", color="#ff7f0e", lw=0.9, label="command")
    ax_f.set_ylabel("normal force (N)")
    ax_f.legend(loc="upper right", fontsize=8)
    vel = an.flight.get("velocity")
    if vel is not None and len(vel):
        v_sel = (vel.t >= lo) & (vel.t <= hi)
        ax_v.plot(vel.t[v_sel], vel.values[v_sel], ".-", color="#2ca02c", ms=3, lw=0.7)
        ax_v.axhline(0.0, color="0.6", lw=0.6)
    else:
        ax_v.text(0.5, 0.5, "no velocity logged", transform=ax_v.transAxes, ha="center", color="0.5")
    ax_v.set_ylabel("normal velocity (m/s)")
    ax_v.set_xlabel("time from the log's origin (s)  (dashed: onset, dotted: separation)")
    for ax in (ax_f, ax_v):
        ax.grid(True, lw=0.3, alpha=0.5)
    lines = [f"impact {k + 1} at {t0:.3f} s: {pulse_summary(rep)}"]
    lines += [f"bounce {b}: {pulse_summary(d)}" for b, d in enumerate(rep["bounces"], 1)]
    fig.suptitle(_title(lines[:4] + (["…"] if len(lines) > 4 else []), width=110), fontsize=8)
    return _save(fig, path)


def bounces_figure(an: Analysis, path: Path) -> Path | None:
    """Every impact's velocity trace on one axis, from its onset: how the bounces compare."""
    vel = an.flight.get("velocity")
    if vel is None or len(vel) < 2 or len(an.impacts) < 2:
        return None
    import matplotlib as mpl

    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.subplots()
    cmap = mpl.colormaps["viridis"]
    n = len(an.impacts)
    for k, imp in enumerate(an.impacts):
        t0 = imp[0].t_onset
        sel = (vel.t >= t0 - 0.15) & (vel.t <= t0 + 0.35)
        ax.plot(vel.t[sel] - t0, vel.values[sel], lw=0.9, color=cmap(k / max(n - 1, 1)),
                label=f"impact {k + 1}" if n <= 10 else None)
    ax.axvline(0.0, color="0.3", ls="--", lw=0.8)
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("time from the impact's onset (s)")
    ax.set_ylabel("normal velocity (m/s)")
    ax.set_title(f"velocity through each of the {n} impacts", fontsize=9)
    ax.grid(True, lw=0.3, alpha=0.5)
    if n <= 10:
        ax.legend(fontsize=7, ncol=2)
    else:
        fig.colorbar(mpl.cm.ScalarMappable(norm=mpl.colors.Normalize(1, n), cmap=cmap), ax=ax, label="impact")
    return _save(fig, path)


PARALLEL_MIN_IMPACTS = 24


def _impact(shared: tuple[Analysis, Report, Path], k: int) -> Path:
    an, report, folder = shared
    return impact_figure(an, report, k, folder / f"impact_{k + 1:03d}.png")


def write_figures(an: Analysis, report: Report, folder: Path) -> dict[str, Any]:
    """Every figure into `folder`; returns what was written, by kind, for report.md to link."""
    folder.mkdir(parents=True, exist_ok=True)
    written: dict[str, Any] = {"flight": flight_figure(an, report, folder / "flight.png")}
    written["impacts"] = fork_map(_impact, list(range(len(an.impacts))), (an, report, folder), PARALLEL_MIN_IMPACTS)
    written["bounces"] = bounces_figure(an, folder / "bounces.png")
    current = {written["flight"], written["bounces"], *written["impacts"]}
    for old in [*folder.glob("impact_*.png"), folder / "bounces.png"]:  # an earlier run's, now stale
        if old not in current and old.exists():
            old.unlink()
    return written
