"""The Rerun recording, read back with Rerun's own reader (`rerun.chunk.RrdReader`) and
checked against the analysis the same command reports in JSON."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES

from inspectfly_logs.io import choose_signals, open_log, read_flight

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402


def read_rrd(path: Path) -> dict[str, dict]:
    """Per entity: time columns (ns) and data columns of every temporal row, in time
    order; static components; and the timelines seen."""
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1  # the default layout travels with the file
    out: dict[str, dict] = defaultdict(lambda: {"static": {}, "columns": defaultdict(list), "timelines": set()})
    for chunk in reader.stream().to_chunks():
        entry = out[chunk.entity_path]
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        if chunk.is_static:
            for n in names:
                entry["static"][n] = batch.column(n).to_pylist()
            continue
        entry["timelines"] |= set(chunk.timeline_names)
        for n in names:
            col = batch.column(n)
            if n in chunk.timeline_names:
                entry["columns"][n].extend(col.cast("int64").to_pylist())
            else:
                entry["columns"][n].extend(col.to_pylist())
    for entry in out.values():
        cols = entry["columns"]
        if "flight_time" in cols:
            order = np.argsort(cols["flight_time"], kind="stable")
            for n in list(cols):
                cols[n] = [cols[n][i] for i in order]
    return dict(out)


def _analyze(cli, log: Path, rrd: Path, *extra: str) -> dict:
    result = cli("analyze", str(log), "--rerun", str(rrd), "--format", "json", *extra)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _same_times(ns: list[int], seconds: list[float]) -> bool:
    """Recording times (exact ns) against the report's (9 significant digits)."""
    return len(ns) == len(seconds) and all(abs(a * 1e-9 - b) <= 1e-8 * max(1.0, abs(b)) for a, b in zip(ns, seconds))


@pytest.fixture(scope="module")
def bounce(tmp_path_factory):
    from conftest import run_cli

    rrd = tmp_path_factory.mktemp("rrd") / "wood_bounce.rrd"
    report = _analyze(run_cli, FIXTURES / "wood_bounce.mcap", rrd)
    return report, read_rrd(rrd)


def test_signals_on_both_timelines(bounce):
    report, rrd = bounce
    reader = open_log(FIXTURES / "wood_bounce.mcap")
    flight = read_flight(reader, choose_signals(reader, {}))
    origin = report["source"]["start_time_ns"]
    assert origin is not None
    for entity, role in (("/force/raw", "force"), ("/force/corrected", "force"), ("/force/command", "command"),
                         ("/velocity/normal", "velocity"), ("/position/normal", "position"),
                         ("/position/off_axis", "x"), ("/position/altitude", "z")):
        cols, sig = rrd[entity]["columns"], flight.signals[role]
        assert rrd[entity]["timelines"] == {"flight_time", "timestamp"}  # no wall-clock timelines
        assert len(cols["Scalars:scalars"]) == len(sig), entity
        assert cols["flight_time"][0] == sig.t_ns[0] and cols["flight_time"][-1] == sig.t_ns[-1]
        assert cols["timestamp"][0] == origin + sig.t_ns[0] and cols["timestamp"][-1] == origin + sig.t_ns[-1]
    raw = np.array([v[0] for v in rrd["/force/raw"]["columns"]["Scalars:scalars"]])
    corrected = np.array([v[0] for v in rrd["/force/corrected"]["columns"]["Scalars:scalars"]])
    assert report["force"]["sign"] * flight.signals["force"].values == pytest.approx(raw)
    assert np.median(corrected) == pytest.approx(0.0, abs=3 * report["force"]["noise_floor_n"])
    assert rrd["/force/raw"]["static"]["SeriesLines:names"] == [["raw (oriented, bias included)"]]


def test_phases_as_states_and_events(bounce):
    report, rrd = bounce
    phases = report["phases"]
    states = rrd["/phases"]["columns"]
    assert [s[0] for s in states["StateChange:state"]] == [p["phase"] for p in phases]
    assert _same_times(states["flight_time"], [p["t_start"] for p in phases])
    events = rrd["/events/phases"]["columns"]
    assert len(events["TextLog:text"]) == len(phases)
    assert events["TextLog:text"][0][0].startswith(phases[0]["phase"])
    logged = rrd["/phases/controller"]["columns"]["StateChange:state"]
    assert {s[0] for s in logged} <= {"hover", "approach", "impact", "contact", "retreat"}


def test_impacts_marked_with_their_estimates(bounce):
    report, rrd = bounce
    pulses = [p for imp in report["impacts"] for p in [imp, *imp["bounces"]]]
    assert pulses
    onsets = rrd["/force/onset"]["columns"]["flight_time"]
    assert _same_times(onsets, sorted(p["t_onset"] for p in pulses))
    seps = rrd["/force/separation"]["columns"]["flight_time"]
    assert _same_times(seps, sorted(p["t_separation"] for p in pulses if p["t_separation"] is not None))
    texts = [t[0] for t in rrd["/events/impacts"]["columns"]["TextLog:text"]]
    first = report["impacts"][0]
    assert texts[0].startswith("impact 1 onset")
    assert f"CoR {first['cor']:.3f}" in texts[0] and "K_t" in texts[0] and "K_e" in texts[0]
    assert sum("separation" in t for t in texts) == len(seps)
    verdict = rrd["/events/surface"]["columns"]["TextLog:text"][0][0]
    assert report["surface"]["material"] in verdict
    assert report["surface"]["material"] in rrd["/surface"]["static"]["TextDocument:text"][0][0]


def test_fitted_model_overlays_the_pulse(bounce):
    report, rrd = bounce
    model = rrd["/force/model/impact_001"]["columns"]
    t_model = np.array(model["flight_time"])
    f_model = np.array([v[0] for v in model["Scalars:scalars"]])
    forced = rrd["/force/corrected"]["columns"]
    t_meas = np.array(forced["flight_time"])
    f_meas = np.array([v[0] for v in forced["Scalars:scalars"]])
    # The model is drawn at the measured samples of the pulse and matches them.
    idx = np.searchsorted(t_meas, t_model)
    assert np.array_equal(t_meas[idx], t_model)
    resid = f_model - f_meas[idx]
    peak = report["impacts"][0]["peak_force_n"]
    assert f_model.max() == pytest.approx(peak, rel=0.05)
    assert np.sqrt(np.mean(resid**2)) < 0.02 * peak
    assert t_model[0] <= _ns(report["impacts"][0]["t_onset"]) <= t_model[-1]


def test_world_path_surface_and_vehicle(bounce):
    report, rrd = bounce
    path = rrd["/world/path"]["static"]
    strips = path["LineStrips3D:strips"][0]
    assert len(strips) >= len(report["phases"]) - 1
    colors = path["LineStrips3D:colors"][0]
    assert len(set(colors)) >= 3  # coloured by phase
    surface = rrd["/world/surface"]["static"]
    assert surface["Boxes3D:labels"][0] == [report["surface"]["material"]]
    touch = rrd["/world/impacts"]["static"]["Points3D:positions"][0]
    assert len(touch) == len(report["impacts"])
    # The surface sits where the vehicle was at the touch, along the normal (world y).
    assert surface["Boxes3D:centers"][0][0][1] == pytest.approx(touch[0][1], abs=1e-6)
    vehicle = rrd["/world/vehicle"]["columns"]
    assert 0.0 < len(vehicle["flight_time"]) <= 60 * report["source"]["duration_s"]


def test_csv_has_flight_time_only_and_several_impacts(cli, tmp_path):
    rrd = tmp_path / "multi.rrd"
    report = _analyze(cli, FIXTURES / "wood_multi.csv", rrd)
    data = read_rrd(rrd)
    assert data["/force/raw"]["timelines"] == {"flight_time"}  # a CSV has no epoch
    models = sorted(e for e in data if e.startswith("/force/model/"))
    assert models == [f"/force/model/impact_{k:03d}" for k in range(1, len(report["impacts"]) + 1)]
    assert len(report["impacts"]) >= 2


def test_replay_and_what_if_join_the_recording(cli, tmp_path):
    rrd = tmp_path / "replay.rrd"
    result = cli("replay", str(FIXTURES / "cardboard_contact.csv"), "--what-if", "--rerun", str(rrd),
                 "--format", "json")
    assert result.returncode == 0, result.stderr
    rep = json.loads(result.stdout)
    data = read_rrd(rrd)
    assert len(data["/force/replay_command"]["columns"]["flight_time"]) == rep["ticks"]["count"]
    replayed = [s[0] for s in data["/phases/replay"]["columns"]["StateChange:state"]]
    assert replayed == [s["state"] for s in rep["states"]]
    assert data["/force/what_if"]["columns"]["Scalars:scalars"]
    assert data["/phases/what_if"]["columns"]["StateChange:state"]
    assert "/force/corrected" in data and "/events/impacts" in data


def test_view_saves_headless_and_refuses_without_a_display(cli, tmp_path):
    rrd = tmp_path / "view.rrd"
    result = cli("view", str(FIXTURES / "wood_bounce.csv"), "--save", str(rrd))
    assert result.returncode == 0, result.stderr
    assert "/force/raw" in read_rrd(rrd)
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if sys.platform.startswith("linux"):
        exe = Path(sys.executable).with_name("inspectfly")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "inspectfly_logs.cli"]
        res = subprocess.run([*cmd, "view", str(FIXTURES / "wood_bounce.csv")], capture_output=True, text=True,
                             env=env, timeout=120)
        assert res.returncode == 2
        assert "--save" in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("target", ["flight.txt", "folder.rrd/"])
def test_a_recording_is_an_rrd_file(cli, tmp_path, target):
    if target.endswith("/"):
        (tmp_path / target).mkdir()
    result = cli("analyze", str(FIXTURES / "wood_bounce.csv"), "--rerun", str(tmp_path / target))
    assert result.returncode == 2
    assert ".rrd" in result.stderr and "Traceback" not in result.stderr


def test_unwritable_recording_is_one_line_and_leaves_nothing(cli, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = cli("analyze", str(FIXTURES / "wood_bounce.csv"), "--rerun", str(blocker / "out.rrd"))
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_flight_without_impacts_still_records(cli, tmp_path):
    lines = (FIXTURES / "wood_bounce.csv").read_text().splitlines()
    log = tmp_path / "hover.csv"
    log.write_text("\n".join([lines[0]] + [r for r in lines[1:] if float(r.split(",")[0]) < 2.0]) + "\n")
    rrd = tmp_path / "hover.rrd"
    report = _analyze(cli, log, rrd, "--vehicle", str(FIXTURES / "wood_bounce.vehicle.toml"))
    assert report["impacts"] == []
    data = read_rrd(rrd)
    assert "/events/impacts" not in data and not any(e.startswith("/force/model") for e in data)
    assert "/world/surface" not in data and "/world/path" in data
    assert [s[0] for s in data["/phases"]["columns"]["StateChange:state"]] == [p["phase"] for p in report["phases"]]
    assert "no surface estimate" in data["/events/surface"]["columns"]["TextLog:text"][0][0]


def test_view_with_the_replay(cli, tmp_path):
    rrd = tmp_path / "view.rrd"
    result = cli("view", str(FIXTURES / "wood_bounce.mcap"), "--save", str(rrd), "--replay")
    assert result.returncode == 0, result.stderr
    data = read_rrd(rrd)
    assert data["/force/replay_command"]["columns"]["flight_time"]
    assert data["/phases/replay"]["columns"]["StateChange:state"]
    assert "/force/what_if" not in data


def test_open_viewer_streams_the_same_recording(tmp_path, monkeypatch):
    """`view` without --save: the viewer is spawned and the recording streamed to it.
    There is no screen here, so the spawn is redirected to a file and read back."""
    import rerun as rr

    from inspectfly_logs.options import AnalyzeOptions
    from inspectfly_logs.pipeline import analyze_log
    from inspectfly_logs.report.analysis import build_report
    from inspectfly_logs.viz import recording

    target = tmp_path / "spawned.rrd"
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(rr.RecordingStream, "spawn",
                        lambda self, **kw: self.save(target, default_blueprint=kw.get("default_blueprint")))
    an, signals, vehicle_from = analyze_log(FIXTURES / "wood_bounce.mcap", AnalyzeOptions({}))
    recording.open_viewer(an, build_report(an, signals, vehicle_from))
    data = read_rrd(target)
    assert len(data["/force/raw"]["columns"]["Scalars:scalars"]) == len(an.flight.signals["force"])
    assert "/events/impacts" in data and "/world/path" in data
