"""A Rerun recording of a segmented flight.

Every time series goes in with `send_columns`, a slice of `CHUNK_ROWS` samples at a
time, each flushed to the sink, so a long 1 kHz log is written in bulk and streamed
to the file rather than held by the SDK (the memory a recording adds stays near
150 MB for a 5- or a 30-minute log; see benchmarks/recording.py). Two timelines:
`timestamp` (the log's own time, when the log has an epoch — a CSV has none) and
`flight_time` (seconds from the log's origin, the report's times). Along the normal,
positive points toward the surface and the force is compression-positive
(physics.md §1).

Entities:

- `/force/{raw,corrected,command}`, `/force/model/impact_NNN` (the fitted contact
  model), `/force/{onset,separation,peak}` (markers); `/velocity/normal`;
  `/position/{normal,off_axis,altitude}`; `/acceleration/normal` (an IMU, when given);
- `/phases` (the analysis' phases, a state series), `/phases/controller` (the logged
  controller state); `/events/{phases,impacts,surface}` (text logs); `/surface` (the
  verdict as a document);
- `/world/{path,surface,impacts,vehicle}`: the 3-D path coloured by phase, the surface
  where it was found, the touch points and the vehicle at the time cursor;
- with a replay: `/force/replay_command`, `/phases/replay`; with a what-if:
  `/force/what_if`, `/velocity/what_if`, `/phases/what_if`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, cast

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..analysis.analyze import Analysis
from ..analysis.pulse_fit import fitted_force
from ..flight import STATE_NAMES, Signal
from ..report.analysis import Report, pulse_summary, verdict_text
from . import check_display, check_rrd_target

APPLICATION_ID = "inspectfly"
CHUNK_ROWS = 100_000
PHASE_COLORS = {"free": (150, 150, 150), "hover": (150, 150, 150), "approach": (31, 119, 180),
                "impact": (214, 39, 40), "contact": (44, 160, 44), "retreat": (255, 127, 14)}
SERIES_COLORS = {"raw": (170, 170, 170), "corrected": (31, 119, 180), "command": (255, 127, 14),
                 "model": (214, 39, 40), "replay_command": (148, 103, 189), "what_if": (44, 160, 44)}


class _Writer:
    """Sends columns on the recording's two timelines."""

    def __init__(self, rec: rr.RecordingStream, origin_ns: int | None) -> None:
        self.rec = rec
        self.origin_ns = origin_ns

    def indexes(self, t_ns: np.ndarray) -> list[rr.TimeColumn]:
        t_ns = np.asarray(t_ns, dtype=np.int64)
        cols = [rr.TimeColumn("flight_time", duration=t_ns.astype("timedelta64[ns]"))]
        if self.origin_ns is not None:
            cols.append(rr.TimeColumn("timestamp", timestamp=(t_ns + self.origin_ns).astype("datetime64[ns]")))
        return cols

    def scalars(self, path: str, t_ns: np.ndarray, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        for lo in range(0, t_ns.shape[0], CHUNK_ROWS):
            hi = lo + CHUNK_ROWS
            self.rec.send_columns(path, indexes=self.indexes(t_ns[lo:hi]),
                                  columns=rr.Scalars.columns(scalars=values[lo:hi]))
            self.rec.flush()  # to the sink now: the SDK's memory stays the same however long the log

    def series(self, path: str, t_ns: np.ndarray, values: np.ndarray, name: str, color: tuple[int, int, int],
               points: bool = False, marker: str = "circle") -> None:
        style = (rr.SeriesPoints(names=name, colors=[color], markers=[cast(Any, marker)], marker_sizes=[4.0]) if points
                 else rr.SeriesLines(names=name, colors=[color], widths=[1.5]))
        self.rec.log(path, style, static=True)
        self.scalars(path, t_ns, values)

    def states(self, path: str, t_ns: np.ndarray, names: list[str]) -> None:
        self.rec.log(path, rr.StateConfiguration(values=list(PHASE_COLORS), labels=list(PHASE_COLORS),
                                                 colors=[_rgba(c) for c in PHASE_COLORS.values()]), static=True)
        if len(names):
            self.rec.send_columns(path, indexes=self.indexes(t_ns), columns=rr.StateChange.columns(state=names))

    def text(self, path: str, t_ns: np.ndarray, texts: list[str], levels: list[str]) -> None:
        if texts:
            self.rec.send_columns(path, indexes=self.indexes(t_ns),
                                  columns=rr.TextLog.columns(text=texts, level=levels))


def _rgba(c: tuple[int, int, int]) -> int:
    return (c[0] << 24) | (c[1] << 16) | (c[2] << 8) | 0xFF


def _ns(t_s: np.ndarray | list[float]) -> np.ndarray:
    return np.rint(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def _changes(t_ns: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """A state signal as its changes: the first sample and every one that differs."""
    codes = np.asarray(codes).astype(np.int64)
    if codes.size == 0:
        return t_ns[:0], []
    keep = np.concatenate([[True], codes[1:] != codes[:-1]])
    names = [STATE_NAMES[c] if 0 <= c < len(STATE_NAMES) else f"code {c}" for c in codes[keep].tolist()]
    return t_ns[keep], names


def blueprint(has_imu: bool = False) -> rrb.Blueprint:
    """Force, velocity and position on one linked time axis, the phases, the 3-D path and the events."""
    link = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/force", name="normal force (N)", axis_x=link),
                rrb.TimeSeriesView(origin="/velocity", name="normal velocity (m/s)", axis_x=link),
                rrb.TimeSeriesView(origin="/position", name="position (m)", axis_x=link),
                rrb.TimeSeriesView(origin="/acceleration", name="IMU acceleration (m/s²)", axis_x=link,
                                   visible=has_imu),
                rrb.StateTimelineView(origin="/phases", name="phases"),
                row_shares=[3, 2, 2, 1, 1] if has_imu else [3, 2, 2, 0, 1],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(origin="/world", name="path and surface"),
                rrb.TextLogView(origin="/events", name="events"),
                rrb.TextDocumentView(origin="/surface", name="surface"),
                row_shares=[3, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="flight_time"),
    )


def log_analysis(rec: rr.RecordingStream, an: Analysis, report: Report) -> None:
    """The segmented flight: signals, phases, impacts with their fits, the surface, the 3-D path."""
    flight, seg = an.flight, an.segmentation
    w = _Writer(rec, flight.source.start_time_ns)
    force = flight.signals["force"]
    f_ns = force.t_ns if len(force) == seg.t.size else _ns(seg.t)
    w.series("/force/raw", f_ns, seg.force, "raw (oriented, bias included)", SERIES_COLORS["raw"])
    w.series("/force/corrected", f_ns, seg.corrected, "bias-corrected", SERIES_COLORS["corrected"])
    command = flight.get("command")
    if command is not None and len(command):
        w.series("/force/command", command.t_ns, command.values, "controller command", SERIES_COLORS["command"])
    vel = flight.get("velocity")
    if vel is not None and len(vel):
        w.series("/velocity/normal", vel.t_ns, vel.values, "normal velocity", SERIES_COLORS["corrected"])
    for role, path, name, color in (("position", "/position/normal", "normal", (31, 119, 180)),
                                    ("x", "/position/off_axis", "off-axis (x)", (255, 127, 14)),
                                    ("z", "/position/altitude", "altitude (z)", (44, 160, 44))):
        sig = flight.get(role)
        if sig is not None and len(sig):
            w.series(path, sig.t_ns, sig.values, name, color)
    imu = flight.get("imu")
    if imu is not None and len(imu):
        w.series("/acceleration/normal", imu.t_ns, imu.values, "IMU acceleration", (148, 103, 189))
    state = flight.get("state")
    if state is not None and len(state):
        w.states("/phases/controller", *_changes(state.t_ns, state.values))
    _log_phases(w, report)
    _log_impacts(w, an, report)
    rec.log("/surface", rr.TextDocument(_surface_markdown(report), media_type="text/markdown"), static=True)
    _log_world(rec, w, an)


def _log_phases(w: _Writer, report: Report) -> None:
    phases = report["phases"]
    t = _ns([p["t_start"] for p in phases])
    w.states("/phases", t, [p["phase"] for p in phases])
    w.text("/events/phases", t, [f"{p['phase']} {p['t_start']:.3f} – {p['t_end']:.3f} s" for p in phases],
           ["DEBUG"] * len(phases))


def _log_impacts(w: _Writer, an: Analysis, report: Report) -> None:
    seg = an.segmentation
    onsets, separations, peaks, peak_values = [], [], [], []
    times, texts, levels = [], [], []
    for k, (imp, rep) in enumerate(zip(an.impacts, report["impacts"]), 1):
        label = f"impact {k}"
        model_t, model_f = [], []
        for b, (p, d) in enumerate(zip(imp, [rep] + rep["bounces"])):
            name = label if b == 0 else f"{label}, bounce {b}"
            onsets.append(p.t_onset)
            times.append(p.t_onset)
            texts.append(f"{name} onset at {p.t_onset:.4f} s: {pulse_summary(d)}")
            levels.append("WARN" if d["cor"] is None and not d["held"] else "INFO")
            if p.t_separation is not None:
                separations.append(p.t_separation)
                times.append(p.t_separation)
                v_out = d["rebound_velocity_mps"]
                texts.append(f"{name} separation at {p.t_separation:.4f} s after {1e3 * d['duration_s']:.1f} ms"
                             + (f": v⁺ {v_out:.3f} m/s" if v_out is not None else ""))
                levels.append("INFO")
            i_peak = p.pulse.i0 + int(np.argmax(seg.corrected[p.pulse.i0 : p.pulse.i1 + 1]))
            peaks.append(float(seg.t[i_peak]))
            peak_values.append(float(seg.corrected[i_peak]))
            fitted = fitted_force(seg, p.pulse, p.fit)
            if fitted is not None:
                model_t.append(fitted[0])
                model_f.append(fitted[1])
        if model_t:
            t = np.concatenate(model_t)
            order = np.argsort(t, kind="stable")
            w.series(f"/force/model/impact_{k:03d}", _ns(t[order]), np.concatenate(model_f)[order],
                     f"model fit, {label}", SERIES_COLORS["model"])
    if onsets:
        w.series("/force/onset", _ns(onsets), np.zeros(len(onsets)), "onset", (0, 0, 0), points=True)
        w.series("/force/peak", _ns(peaks), np.array(peak_values), "peak", (214, 39, 40), points=True,
                 marker="diamond")
    if separations:
        w.series("/force/separation", _ns(separations), np.zeros(len(separations)), "separation",
                 (120, 120, 120), points=True, marker="cross")
    order = np.argsort(times, kind="stable")
    w.text("/events/impacts", _ns(times)[order], [texts[i] for i in order], [levels[i] for i in order])
    w.text("/events/surface", _ns([0.0]), [f"surface: {verdict_text(report)}"], ["INFO"])


def _surface_markdown(report: Report) -> str:
    s = report["surface"]
    lines = [f"**{verdict_text(report)}**", "", f"{len(report['impacts'])} impacts, {s['pulses_used']} pulses used."]
    if s.get("probabilities"):
        lines += ["", "| material | probability |", "| --- | --- |"]
        lines += [f"| {m} | {p:.3f} |" for m, p in sorted(s["probabilities"].items(), key=lambda kv: -kv[1])]
    return "\n".join(lines)


def _path(an: Analysis) -> tuple[np.ndarray, np.ndarray] | None:
    """World points (x off-axis, y normal, z altitude) on the normal position's clock."""
    pos = an.flight.get("position")
    if pos is None or len(pos) < 2:
        return None
    t = pos.t
    cols = []
    for role in ("x", "position", "z"):
        sig: Signal | None = an.flight.get(role)
        if role == "position":
            cols.append(pos.values)
        elif sig is not None and len(sig) > 1:
            cols.append(np.interp(t, sig.t, sig.values))
        else:
            cols.append(np.zeros_like(t))
    return pos.t_ns, np.column_stack(cols)


def _log_world(rec: rr.RecordingStream, w: _Writer, an: Analysis) -> None:
    path = _path(an)
    if path is None:
        return
    t_ns, xyz = path
    t = t_ns * 1e-9
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    strips, colors, labels = [], [], []
    for ph in an.segmentation.phases:
        lo = max(int(np.searchsorted(t, ph.t_start)) - 1, 0)
        hi = int(np.searchsorted(t, ph.t_end, side="right"))
        if hi - lo >= 2:
            strips.append(xyz[lo:hi])
            colors.append(PHASE_COLORS.get(ph.phase, (0, 0, 0)))
            labels.append(ph.phase)
    if strips:
        rec.log("/world/path", rr.LineStrips3D(strips, colors=colors, radii=[0.002]), static=True)
    onsets = [imp[0].t_onset for imp in an.impacts]
    if onsets:
        touch = np.column_stack([np.interp(onsets, t, xyz[:, i]) for i in range(3)])
        rec.log("/world/impacts", rr.Points3D(touch, radii=[0.006], colors=[PHASE_COLORS["impact"]],
                                              labels=[f"impact {k}" for k in range(1, len(onsets) + 1)]),
                static=True)
        centre = np.median(touch, axis=0)
        span = np.ptp(xyz[:, [0, 2]], axis=0)
        half = np.maximum(span / 2 + 0.1, 0.2)
        material = an.classification.material or "surface"
        rec.log("/world/surface", rr.Boxes3D(centers=[centre], half_sizes=[[half[0], 0.002, half[1]]],
                                             colors=[(139, 94, 60, 120)], labels=[material],
                                             fill_mode="solid"), static=True)
    step = max(1, int(round(t.size / max(t[-1] - t[0], 1e-9) / 50.0)))  # the vehicle at about 50 Hz
    sel = slice(0, None, step)
    sub_t, sub_xyz = t_ns[sel], xyz[sel]
    for lo in range(0, sub_t.shape[0], CHUNK_ROWS):
        part = sub_xyz[lo : lo + CHUNK_ROWS]
        rec.send_columns("/world/vehicle", indexes=w.indexes(sub_t[lo : lo + CHUNK_ROWS]),
                         columns=rr.Points3D.columns(positions=part).partition(np.ones(len(part), dtype=np.int32)))
    rec.log("/world/vehicle", rr.Points3D.from_fields(radii=[0.01], colors=[(0, 0, 0)]), static=True)


def log_replay(rec: rr.RecordingStream, an: Analysis, replay: Any = None,
               what_if: Analysis | None = None) -> None:
    """The replayed controller and a what-if flight, beside the logged signals."""
    w = _Writer(rec, an.flight.source.start_time_ns)
    if replay is not None:
        t_ns = _ns(replay.t)
        w.series("/force/replay_command", t_ns, replay.command, "replayed command", SERIES_COLORS["replay_command"])
        w.states("/phases/replay", *_changes(t_ns, replay.state))
    if what_if is not None:  # the what-if flight's own analysis
        sim = what_if
        s = sim.segmentation
        w.series("/force/what_if", _ns(s.t), s.corrected, "what-if force", SERIES_COLORS["what_if"])
        vel = sim.flight.get("velocity")
        if vel is not None and len(vel):
            w.series("/velocity/what_if", vel.t_ns, vel.values, "what-if velocity", SERIES_COLORS["what_if"])
        phases = s.phases
        w.states("/phases/what_if", _ns([p.t_start for p in phases]), [p.phase for p in phases])


def _new_stream() -> rr.RecordingStream:
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.set_log_time_enabled(False)  # only the log's clocks: no wall-clock or tick timelines
    rec.set_log_tick_enabled(False)
    return rec


def _send(rec: rr.RecordingStream, an: Analysis, report: Report, replay: Any,
          what_if: Analysis | None) -> None:
    """Everything, to whichever sink the stream has (a file, or the viewer)."""
    rec.send_recording_name(Path(an.flight.source.path).name)
    if an.flight.source.start_time_ns is not None:
        rec.send_recording_start_time_nanos(int(an.flight.source.start_time_ns))
    log_analysis(rec, an, report)
    log_replay(rec, an, replay, what_if)
    rec.flush()


def write_recording(path: Path, an: Analysis, report: Report, replay: Any = None,
                    what_if: Analysis | None = None) -> Path:
    """The recording written to `path` whole, or not at all (a temporary file beside it, renamed)."""
    check_rrd_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:  # an unwritable place fails here, before any work
        tmp.open("wb").close()
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write the recording ({exc.strerror})", str(path)) from None
    rec = _new_stream()
    try:
        rec.save(tmp, default_blueprint=blueprint(an.flight.get("imu") is not None))
        _send(rec, an, report, replay, what_if)
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def open_viewer(an: Analysis, report: Report, replay: Any = None,
                what_if: Analysis | None = None) -> None:
    """Spawn the Rerun viewer and stream the recording to it."""
    check_display()
    rec = _new_stream()
    rec.spawn(default_blueprint=blueprint(an.flight.get("imu") is not None))
    _send(rec, an, report, replay, what_if)



def write_batch_recording(path: Path, parts: list[Path | str], summary_markdown: str) -> Path:
    """One file with every flight's recording (each its own recording id and default
    blueprint, as written by `write_recording`) and a summary recording with the batch's
    table, merged by Rerun's own `rrd merge`; written whole or not at all."""
    import subprocess
    import tempfile

    check_rrd_target(path)
    with tempfile.TemporaryDirectory(prefix=f".{path.name}.", dir=path.parent) as tmp:
        summary = Path(tmp) / "summary.rrd"
        rec = _new_stream()
        rec.save(summary, default_blueprint=rrb.Blueprint(rrb.TextDocumentView(origin="/summary", name="batch")))
        rec.send_recording_name("inspectfly batch")
        rec.log("/summary", rr.TextDocument(summary_markdown, media_type=rr.MediaType.MARKDOWN), static=True)
        rec.flush()
        rec.disconnect()
        merged = Path(tmp) / "merged.rrd"
        cmd = [sys.executable, "-m", "rerun_cli", "rrd", "merge", str(summary), *map(str, parts), "-o", str(merged)]
        done = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
        if done.returncode != 0 or not merged.is_file():
            last = (done.stderr.strip().splitlines() or ["no message"])[-1]
            raise OSError(f"rerun could not merge the recordings: {last}")
        os.replace(merged, path)
    return path
