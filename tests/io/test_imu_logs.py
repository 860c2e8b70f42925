"""The simulator's IMU in every format it writes, read back as the `imu` role."""

from __future__ import annotations

import numpy as np
import pytest

from inspectfly_logs.io import choose_signals, open_log, read_flight
from inspectfly_logs.sim import scenario_from_dict, simulate
from inspectfly_logs.sim.output import write_simulation


@pytest.fixture(scope="module")
def result():
    return simulate(scenario_from_dict({"sensors": {"imu_rate_hz": 200.0}, "flight": {"seed": 4}}))


@pytest.mark.parametrize("name", ["f.csv", "f.mcap", "f.bag", "bagdir"])
def test_the_imu_is_written_and_read_back(result, tmp_path, name):
    out = tmp_path / name
    write_simulation(result, out)
    reader = open_log(out)
    reports = choose_signals(reader, {})
    assert reports["imu"].choice is not None
    flight = read_flight(reader, reports)
    written, read = result.flight.signals["imu"], flight.signals["imu"]
    assert len(read) == len(written)
    assert np.allclose(read.values, written.values, atol=1e-9)
