"""`inspectfly calibrate`: a library from labelled simulated flights, tested on held-out ones."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import run_cli, write_flight

from inspectfly_logs.batch.calibrate import _region, split
from inspectfly_logs.config.materials import load_library

MATERIALS = ("foam", "cardboard", "wood")
PER_MATERIAL = 7


@pytest.fixture(scope="module")
def labelled(tmp_path_factory) -> Path:
    """Flights on surfaces drawn at random inside each material's range, and their labels."""
    root = tmp_path_factory.mktemp("labelled")
    rows = ["log,material"]
    for m in MATERIALS:
        for k in range(PER_MATERIAL):
            write_flight(root / f"{m}_{k}.csv", m, 300 + k, draw="random")
            rows.append(f"{m}_{k}.csv,{m}")
    (root / "labels.csv").write_text("\n".join(rows) + "\n")
    return root


def test_calibration_recovers_the_materials_and_classifies_held_out_flights(labelled: Path, tmp_path: Path) -> None:
    out = tmp_path / "library.toml"
    result = run_cli("calibrate", str(labelled), "--labels", str(labelled / "labels.csv"), "--out", str(out),
                     "--test-fraction", "0.3", "--seed", "4", "--format", "json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["flights"] == 21 and report["failed"] == 0 and report["held_out"] == 6
    calibrated = load_library(out)  # the file is a --materials library as it stands
    assert list(calibrated) == ["wood", "cardboard", "foam"]  # the analysis library's order
    truth_ranges = load_library()
    for name, mat in calibrated.items():
        lo, hi = mat.cor_range
        true_lo, true_hi = truth_ranges[name].cor_range
        assert abs(lo - true_lo) < 0.06 and abs(hi - true_hi) < 0.06, (name, mat.cor_range)
        assert mat.stiffness_range[0] < truth_ranges[name].stiffness_range[1]
        assert "calibrated from" in mat.source
    held = report["evaluation"]["calibrated"]["confusion"]
    assert held["logs"] == 6 and held["correct"] >= 5, report["evaluation"]
    # the calibrated library is usable as it is
    again = run_cli("analyze", str(labelled / "cardboard_0.csv"), "--materials", str(out), "--format", "json")
    assert again.returncode == 0 and json.loads(again.stdout)["surface"]["material"] == "cardboard"


def test_a_region_is_the_box_its_estimates_came_from() -> None:
    lo, hi = _region([0.30, 0.32, 0.34], [0.001] * 3, 0.01)
    assert (lo, hi) == pytest.approx((0.28, 0.36))  # R/(n−1) beyond each end
    lo, hi = _region([0.5], [0.02], 0.01)
    assert (lo, hi) == pytest.approx((0.5 - 1.96 * 0.02, 0.5 + 1.96 * 0.02), rel=1e-3)  # one flight: its interval


def test_held_out_flights_are_drawn_per_material() -> None:
    rows = [{"label": m, "name": f"{m}{k}"} for m in ("a", "b") for k in range(4)] + [{"label": "c", "name": "c0"}]
    train, test = split(rows, 0.5, seed=1)
    assert sorted(r["label"] for r in test) == ["a", "a", "b", "b"]  # the lone c stays to learn from
    assert {r["name"] for r in train} | {r["name"] for r in test} == {r["name"] for r in rows}
    assert split(rows, 0.5, seed=1) == (train, test)


def test_calibrate_needs_labels_and_a_toml(labelled: Path, tmp_path: Path) -> None:
    for args in (["calibrate", str(labelled), "--out", str(tmp_path / "x.toml")],
                 ["calibrate", str(labelled), "--labels", str(labelled / "labels.csv"), "--out", str(tmp_path)],
                 ["calibrate", str(labelled), "--labels", str(labelled / "labels.csv"), "--out",
                  str(tmp_path / "x.toml"), "--test-fraction", "1.5"]):
        result = run_cli(*args)
        assert result.returncode == 2, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1
