"""ROS bags: round trips through rosbags' writers, the same impacts in every format,
every third-party entry of the corpus, a directory without metadata, damage."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from analysis_helpers import simulated as simulate_spec
from conftest import CORPUS, FIXTURES

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.io import choose_signals, open_log, read_flight, write_flight


@pytest.fixture(scope="module")
def simulated():
    return simulate_spec({"surface": {"material": "cardboard"}, "flight": {"seed": 12},
                                        "sensors": {"force_rate_hz": 577}})


@pytest.fixture(scope="module")
def written(simulated, tmp_path_factory):
    base = tmp_path_factory.mktemp("bags")
    paths = {"csv": base / "f.csv", "mcap": base / "f.mcap", "ros1": base / "f.bag",
             "ros2_sqlite3": base / "sq", "ros2_mcap": base / "mc"}
    for name, path in paths.items():
        write_flight(simulated.flight, path, "mcap" if name == "ros2_mcap" else "sqlite3")
    return paths


@pytest.mark.parametrize("name", ["ros1", "ros2_sqlite3", "ros2_mcap"])
def test_bag_round_trip_is_exact(simulated, written, name):
    reader = open_log(written[name])
    flight = read_flight(reader, choose_signals(reader, {}))
    assert flight.source.start_time_ns > 0
    for role, original in simulated.flight.signals.items():
        back = flight.signals[role]
        np.testing.assert_array_equal(back.t_ns, original.t_ns, err_msg=f"{name} {role}")
        np.testing.assert_array_equal(back.values, original.values, err_msg=f"{name} {role}")


@pytest.mark.parametrize("name", ["ros1", "ros2_sqlite3", "ros2_mcap"])
def test_a_bags_fixed_layout_topics_are_decoded_in_bulk(written, name):
    """MCAP storage too goes through the MCAP fast path (rosbags decodes it message by
    message: 0.5 s of a 15 s validation flight's 1.3)."""
    reader = open_log(written[name])
    reports = choose_signals(reader, {})
    read_flight(reader, reports)
    topics = {t.name for t in reader.topics()}
    wanted = {t for t in topics for role in ("force", "velocity")
              if reports[role].choice.selector.path.startswith(t + ".")}
    assert len(wanted) == 2 and wanted <= reader.decoded_fast


def test_same_impacts_in_every_format(simulated, written):
    results = {}
    for name, path in written.items():
        reader = open_log(path)
        an = analyze_flight(read_flight(reader, choose_signals(reader, {})), simulated.scenario.vehicle,
                            load_library())
        results[name] = [(p.t_onset, p.cor.value, p.k_contact.value, p.cor_surface.value) for p in an.pulses]
    first = results["csv"]
    assert first
    assert all(r == first for r in results.values()), results


@pytest.mark.parametrize("name", ["ros1.bag", "sqlite3", "mcap"])
def test_a_rigs_log_reads_back_alike_from_a_bag_and_an_mcap(simulated, tmp_path, name):
    """As the sweep writes them: receive times trailing the stamps, a force without
    torque, an Odometry velocity (header 'map', child 'base_link'), the command as a
    wrench. A bag is read as the MCAP of the same messages is: every signal on the same
    clock, the same topics aligned on their stamps, the velocity in the body frame."""
    from inspectfly_logs.io.bagwrite import write_bag
    from inspectfly_logs.io.mcaplog import write_mcap

    lags = {role: (0.002 + 0.001 * k, 0.0004) for k, role in enumerate(("force", "velocity", "position",
                                                                          "state", "command"))}
    types = {"force": "Vector3Stamped", "velocity": "Odometry", "command": "WrenchStamped"}
    write_mcap(simulated.flight, tmp_path / "f.mcap", receive_lag_s=lags, seed=4, types=types)
    write_bag(simulated.flight, tmp_path / name, storage="mcap" if name == "mcap" else "sqlite3",
              receive_lag_s=lags, seed=4, types=types)
    read = {}
    for path in (tmp_path / "f.mcap", tmp_path / name):
        reader = open_log(path)
        read[path.name] = read_flight(reader, choose_signals(reader, {}))
    mcap, bag = read["f.mcap"], read[name]
    assert set(bag.signals) == set(mcap.signals) >= {"force", "velocity", "command", "state"}
    for role, signal in mcap.signals.items():
        np.testing.assert_array_equal(bag.signals[role].t_ns, signal.t_ns, err_msg=role)
        np.testing.assert_array_equal(bag.signals[role].values, signal.values, err_msg=role)
    assert bag.source.stamp_aligned == mcap.source.stamp_aligned == [
        "/controller/wrench_cmd", "/ft_sensor/wrench", "/state_estimator/twist"]  # the pose: the Odometry's
    assert bag.source.own_clock == mcap.source.own_clock == ["state"]
    assert not any("frame" in w for w in bag.source.warnings), bag.source.warnings


def test_directory_without_metadata_is_read_from_its_storage(written, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(written["ros2_sqlite3"], bare)
    (bare / "metadata.yaml").unlink()
    reader = open_log(bare)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert len(flight.signals["force"]) > 0
    assert any("storage file" in w for w in flight.source.warnings)


CORPUS_ENTRIES = sorted((CORPUS / "rosbag2").iterdir()) if (CORPUS / "rosbag2").exists() else []


def test_the_rosbag2_corpus_is_there():
    """The corpus tests below would vanish without it: fail instead."""
    assert CORPUS_ENTRIES, f"the shared corpus is missing ({CORPUS / 'rosbag2'}): ../shared must be beside the project"


@pytest.mark.parametrize("path", CORPUS_ENTRIES, ids=lambda p: p.name)
def test_every_corpus_entry_lists_topics_and_has_no_force(cli, path):
    info = cli("info", str(path))
    assert info.returncode == 0, info.stderr
    for topic in open_log(path).topics():
        assert topic.name in info.stdout
    result = cli("analyze", str(path), "--mass", "2.5")
    assert result.returncode == 4, result.stderr
    assert "no force signal" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_damaged_bags_give_one_line(cli, written, tmp_path):
    data = written["ros1"].read_bytes()
    for cut in (0.5, 0.95):
        path = tmp_path / f"cut{cut}.bag"
        path.write_bytes(data[: int(len(data) * cut)])
        result = cli("info", str(path))
        assert result.returncode in (0, 3, 4), result.stderr
        assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) <= 1
    db3 = next(written["ros2_sqlite3"].glob("*.db3"))
    path = tmp_path / "cut.db3"
    path.write_bytes(db3.read_bytes()[:4096])
    result = cli("info", str(path))
    assert result.returncode in (0, 3, 4) and "Traceback" not in result.stderr


def test_bag_fixtures(cli):
    for name in ("wood_bounce.bag", "wood_bounce_ros2"):
        result = cli("analyze", str(FIXTURES / name), "--format", "json")
        assert result.returncode == 0, result.stderr
