from __future__ import annotations

import json

import numpy as np
import pytest
from analysis_helpers import simulated as simulate_spec

from inspectfly_logs.errors import MissingSignal, UnreadableLog, UsageError
from inspectfly_logs.io import choose_signals, open_log, read_flight, write_flight


@pytest.fixture(scope="module")
def simulated():
    spec = {"surface": {"material": "drywall"}, "sensors": {"force_rate_hz": 733}, "flight": {"seed": 5}}
    return simulate_spec(spec)


def test_csv_round_trip_is_exact(simulated, tmp_path):
    path = tmp_path / "flight.csv"
    write_flight(simulated.flight, path)
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert flight.source.format == "csv (inspectfly sim)"
    assert set(flight.signals) == set(simulated.flight.signals)
    for role, original in simulated.flight.signals.items():
        back = flight.signals[role]
        np.testing.assert_array_equal(back.t_ns, original.t_ns, err_msg=role)
        np.testing.assert_array_equal(back.values, original.values, err_msg=role)


def test_generic_csv_needs_selectors_and_negation_works(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("time,fz,speed\n0.0,-1.0,0.1\n0.001,-2.0,\n0.002,-3.0,0.3\n")
    reader = open_log(path)
    with pytest.raises(MissingSignal, match="no force signal"):
        read_flight(reader, choose_signals(reader, {}))
    flight = read_flight(reader, choose_signals(reader, {"force": "-fz", "velocity": "speed"}))
    np.testing.assert_array_equal(flight.signals["force"].values, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(flight.signals["velocity"].t_ns, [0, 2_000_000])
    with pytest.raises(MissingSignal, match="no column 'nope'"):
        read_flight(reader, choose_signals(reader, {"force": "nope"}))


def test_backwards_time_nan_and_duplicates_are_handled_with_warnings(tmp_path):
    path = tmp_path / "messy.csv"
    path.write_text("t,force_n,velocity_mps\n0.002,3.0,\n0.001,nan,0.1\n0.001,2.0,\n0.003,inf,0.2\n")
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    force = flight.signals["force"]
    assert np.all(np.diff(force.t_ns) > 0)
    assert np.all(np.isfinite(force.values))
    text = " ".join(flight.source.warnings)
    assert "sorted" in text and "non-finite" in text


@pytest.mark.parametrize("written", ["nan", "NaN", "NA", "null"])
def test_a_written_nan_is_a_dropped_sample_not_a_missing_one(tmp_path, written):
    # An empty cell is a row without that signal; a written nan is a damaged sample.
    path = tmp_path / "nan.csv"
    path.write_text(f"t,force_n,velocity_mps\n0.000,1.0,\n0.001,{written},0.1\n0.002,2.0,\n0.003,3.0,0.2\n")
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert flight.signals["force"].values.tolist() == [1.0, 2.0, 3.0]
    assert flight.signals["velocity"].values.tolist() == [0.1, 0.2]
    assert any(w.startswith("1 non-finite, absurd or non-numeric force samples") for w in flight.source.warnings)
    assert not any("velocity samples" in w for w in flight.source.warnings)


@pytest.mark.parametrize("content", [b"", b"\x00\x01\x02garbage" * 50, b"hello world, this is prose\nnot a log\n"])
def test_not_a_log(tmp_path, content):
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    with pytest.raises(UnreadableLog):
        reader = open_log(path)
        read_flight(reader, choose_signals(reader, {"force": "x"}))


def test_missing_path_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError):
        open_log(tmp_path / "nope.csv")


def test_unknown_output_format(simulated, tmp_path):
    with pytest.raises(UsageError):
        write_flight(simulated.flight, tmp_path / "f.xyz")


def test_epoch_times_are_read_by_their_magnitude():
    from inspectfly_logs.io.csvlog import times_ns

    ns = np.array([1_600_000_000_000_000_123, 1_600_000_000_001_000_123], dtype=np.int64)
    t, unit = times_ns(ns)
    assert unit == "ns" and (t == ns).all()  # integers stay exact (a float would round to 256 ns)
    t, unit = times_ns(np.array([1.6e12, 1.6e12 + 2.5]))
    assert unit == "ms" and (t == [1_600_000_000_000_000_000, 1_600_000_000_002_500_000]).all()
    t, unit = times_ns(np.array([0.0, 0.001, 2.5]))
    assert unit == "s" and (t == [0, 1_000_000, 2_500_000_000]).all()
    t, unit = times_ns(np.array([1.7e9, 1.7e9 + 0.5]))  # seconds since the epoch
    assert unit == "s" and t[1] - t[0] == 500_000_000


@pytest.mark.parametrize("damage", ["1e300", "-1e300", "1.7e9"])
def test_a_time_far_from_the_rest_is_a_dropped_row(simulated, tmp_path, cli, damage):
    """A damaged time cell (1e300 in a column of seconds) made the whole column read as
    ns since the epoch and the analysis overflowed (an internal error); a day's worth
    of distance from the log's median time is damage, dropped with a warning."""
    clean = tmp_path / "clean.csv"
    write_flight(simulated.flight, clean)
    lines = clean.read_text().splitlines()
    for row in (5, len(lines) // 2, len(lines) - 3):
        cells = lines[row].split(",")
        cells[0] = damage
        lines[row] = ",".join(cells)
    path = tmp_path / "damaged.csv"
    path.write_text("\n".join(lines) + "\n")
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert "3 rows with a time more than a day" in " ".join(flight.source.warnings)
    whole = read_flight(open_log(clean), choose_signals(open_log(clean), {}))
    assert flight.signals["force"].t_ns[-1] == pytest.approx(whole.signals["force"].t_ns[-1], abs=2e7)
    vehicle = tmp_path / "vehicle.toml"
    vehicle.write_text("[vehicle]\nmass_kg = 2.0\ntool_stiffness_n_per_m = 50000.0\n")
    result = cli("analyze", str(path), "--vehicle", str(vehicle), "--format", "json")
    assert result.returncode == 0 and "internal error" not in result.stderr, result.stderr


def test_an_absurd_value_is_a_dropped_sample(simulated, tmp_path, cli):
    """1e300 m/s in a damaged CSV's velocity cells overflowed the fits' sums of squares,
    and LAPACK wrote "On entry to DLASCL parameter number 4 had an illegal value" into
    the JSON report on stdout. No measurement is that large: dropped, like a NaN."""
    clean = tmp_path / "clean.csv"
    write_flight(simulated.flight, clean)
    lines = clean.read_text().splitlines()
    column = lines[0].split(",").index("velocity_mps")
    damaged = 0
    for row in range(1, len(lines), 7):
        cells = lines[row].split(",")
        if cells[column]:
            cells[column] = "1e300" if row % 2 else "-1e300"
            lines[row] = ",".join(cells)
            damaged += 1
    path = tmp_path / "damaged.csv"
    path.write_text("\n".join(lines) + "\n")
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert np.abs(flight.signals["velocity"].values).max() < 10.0
    assert any(w.startswith(f"{damaged} non-finite, absurd") for w in flight.source.warnings)
    vehicle = tmp_path / "vehicle.toml"
    vehicle.write_text("[vehicle]\nmass_kg = 2.0\ntool_stiffness_n_per_m = 50000.0\n")
    result = cli("analyze", str(path), "--vehicle", str(vehicle), "--format", "json")
    assert result.returncode == 0, result.stderr
    json.loads(result.stdout)  # the report alone on stdout
    assert "RuntimeWarning" not in result.stderr
