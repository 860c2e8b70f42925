"""MCAP: the simulator's files, the library's own writer, third-party logs, damage."""

from __future__ import annotations

import json

import numpy as np
import pytest
from analysis_helpers import simulated as simulate_spec
from conftest import CORPUS, FIXTURES

from inspectfly_logs.errors import MissingSignal, UnreadableLog
from inspectfly_logs.io import choose_signals, open_log, read_flight, write_flight


@pytest.fixture(scope="module")
def simulated():
    return simulate_spec({"surface": {"material": "drywall"}, "flight": {"seed": 7},
                                        "sensors": {"force_rate_hz": 611}})


@pytest.fixture(scope="module")
def mcap_path(simulated, tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "flight.mcap"
    write_flight(simulated.flight, path)
    return path


def test_round_trip_is_exact(simulated, mcap_path):
    reader = open_log(mcap_path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert flight.source.format == "mcap" and flight.source.start_time_ns > 0
    for role, original in simulated.flight.signals.items():
        back = flight.signals[role]
        np.testing.assert_array_equal(back.t_ns, original.t_ns, err_msg=role)
        np.testing.assert_array_equal(back.values, original.values, err_msg=role)
    assert flight.signals["force"].selector == "/ft_sensor/wrench.wrench.force.y"


def test_same_impacts_as_csv(simulated, mcap_path, tmp_path):
    from inspectfly_logs.analysis.analyze import analyze_flight
    from inspectfly_logs.config.materials import load_library

    csv_path = tmp_path / "flight.csv"
    write_flight(simulated.flight, csv_path)
    out = []
    for path in (csv_path, mcap_path):
        reader = open_log(path)
        flight = read_flight(reader, choose_signals(reader, {}))
        an = analyze_flight(flight, simulated.scenario.vehicle, load_library())
        out.append([(p.t_onset, p.cor.value, p.k_contact.value) for p in an.pulses])
    assert out[0] == out[1]


def test_library_writer_json_channel_and_selectors(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start()
        schema = w.register_schema("Sample", "jsonschema", b"{}")
        ch = w.register_channel("/probe/ft", "json", schema)
        other = w.register_channel("/probe/force_sensor", "json", schema)
        for i in range(50):
            t = 1_000_000_000 + i * 1_000_000
            msg = {"header": {"stamp": {"sec": 1, "nanosec": i * 1_000_000}}, "data": [0.0, -float(i), 3.0]}
            w.add_message(ch, t, json.dumps(msg).encode(), t)
            w.add_message(other, t, json.dumps({"f": float(i)}).encode(), t)
        w.finish()
    reader = open_log(path)
    assert {t.name for t in reader.topics()} == {"/probe/ft", "/probe/force_sensor"}
    flight = read_flight(reader, choose_signals(reader, {"force": "-/probe/ft.data[1]"}))
    np.testing.assert_array_equal(flight.signals["force"].values, np.arange(50.0))
    np.testing.assert_array_equal(flight.signals["force"].t_ns, np.arange(50) * 1_000_000)
    with pytest.raises(MissingSignal, match="no topic"):
        read_flight(reader, choose_signals(reader, {"force": "/nope.data"}))
    with pytest.raises(MissingSignal, match="no field"):
        read_flight(reader, choose_signals(reader, {"force": "/probe/ft.wrench.force"}))


def test_ambiguous_force_candidates_exit_4(simulated, tmp_path):
    flight = simulated.flight
    path = tmp_path / "two.mcap"
    write_flight(flight, path)
    from mcap_ros2.writer import Writer

    from inspectfly_logs.io.rosmsg import DEFINITIONS

    two = tmp_path / "twice.mcap"
    with two.open("wb") as fh:
        w = Writer(fh)
        schema = w.register_msgdef("geometry_msgs/msg/WrenchStamped", DEFINITIONS["geometry_msgs/msg/WrenchStamped"])
        for topic in ("/left_arm/wrench", "/right_arm/wrench"):
            for i in range(5):
                w.write_message(topic, schema, {"header": {"stamp": {"sec": 1, "nanosec": i}, "frame_id": ""},
                                                "wrench": {"force": {"x": 0.0, "y": 1.0, "z": 0.0},
                                                           "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}},
                                log_time=i + 1, publish_time=i + 1)
        w.finish()
    reader = open_log(two)
    with pytest.raises(MissingSignal, match="several force candidates"):
        read_flight(reader, choose_signals(reader, {}))


@pytest.mark.parametrize("path", sorted(CORPUS.glob("rosbag2/**/*.mcap")), ids=lambda p: p.name)
def test_third_party_mcap_lists_topics_and_has_no_force(cli, path):
    info = cli("info", str(path))
    assert info.returncode == 0, info.stderr
    reader = open_log(path)
    for topic in reader.topics():
        assert topic.name in info.stdout
    result = cli("analyze", str(path), "--mass", "2.5")
    assert result.returncode == 4
    assert "no force signal" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_damaged_files(mcap_path, tmp_path, cli):
    data = mcap_path.read_bytes()
    # Truncated at several points: read up to the damage, and say so.
    for cut in (0.3, 0.6, 0.9):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[: int(len(data) * cut)])
        result = cli("info", str(path), "--format", "json")
        assert result.returncode == 0, result.stderr
        reader = open_log(path)
        assert reader.recovered is not None and reader.recovered["messages"] > 0
    # The analysis goes on with what was recovered: the impact lies before a 90% cut.
    rep = cli("analyze", str(tmp_path / "cut0.9.mcap"), "--mass", "2.5", "--format", "json")
    assert rep.returncode == 0, rep.stderr
    report = json.loads(rep.stdout)
    assert report["source"]["recovered"]["messages"] > 0 and len(report["impacts"]) >= 1
    # A flipped byte in the middle (a chunk whose CRC fails).
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(flipped))
    assert cli("info", str(path)).returncode in (0, 4)
    # Only the magic and the header record: a log with nothing in it; info lists nothing
    # (exit 0, as for an empty bag), analyze finds no force (exit 4).
    header_end = 17 + int.from_bytes(data[9:17], "little")
    path = tmp_path / "head.mcap"
    path.write_bytes(data[: header_end + 3])
    assert cli("info", str(path)).returncode == 0
    cut = cli("analyze", str(path), "--mass", "2.5")
    assert cut.returncode == 4 and len(cut.stderr.strip().splitlines()) == 1
    assert "no force signal" in cut.stderr and "damaged" in cut.stderr  # why nothing was found
    # Nothing of a log: exit 3, one line.
    nothing = (("empty.mcap", b""), ("random.mcap", np.random.default_rng(0).bytes(5000)),
               ("text.mcap", b"this is not an mcap file\n" * 20), ("magic.mcap", b"\x89MCAP0\r\n" + b"\xff" * 9))
    for name, content in nothing:
        path = tmp_path / name
        path.write_bytes(content)
        result = cli("info", str(path))
        assert result.returncode == 3, (name, result.returncode, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


def test_mcap_fixture_analyzes_like_its_truth(cli):
    result = cli("analyze", str(FIXTURES / "wood_bounce.mcap"), "--format", "json")
    assert result.returncode == 0, result.stderr
    rep = json.loads(result.stdout)
    truth = json.loads((FIXTURES / "wood_bounce.truth.json").read_text())
    assert len(rep["impacts"]) == len(truth["impacts"])
    assert rep["surface"]["material"] == "wood"
    assert rep["source"]["start_time_ns"] == 1_767_225_600_000_000_000


def test_unreadable_without_records(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"\x89MCAP0\r\n\xff\xff")
    with pytest.raises(UnreadableLog):
        open_log(path)


@pytest.mark.parametrize("frame,expected", [("base_link", None), ("odom", "world frame"),
                                            ("sensor_7", "no known frame")])
def test_velocity_frame_is_said(tmp_path, frame, expected):
    from mcap_ros2.writer import Writer

    from inspectfly_logs.io.rosmsg import DEFINITIONS

    path = tmp_path / "frames.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        sw = w.register_msgdef("geometry_msgs/msg/WrenchStamped", DEFINITIONS["geometry_msgs/msg/WrenchStamped"])
        st = w.register_msgdef("geometry_msgs/msg/TwistStamped", DEFINITIONS["geometry_msgs/msg/TwistStamped"])
        zero = {"x": 0.0, "y": 0.0, "z": 0.0}
        for i in range(20):
            stamp = {"sec": 1, "nanosec": i}
            force = {"x": 0.0, "y": float(i), "z": 0.0}
            w.write_message("/ft/wrench", sw, {"header": {"stamp": stamp, "frame_id": "tool"},
                                               "wrench": {"force": force, "torque": zero}},
                            log_time=i + 1, publish_time=i + 1)
            w.write_message("/twist", st, {"header": {"stamp": stamp, "frame_id": frame},
                                           "twist": {"linear": {"x": 0.0, "y": 0.2, "z": 0.0}, "angular": zero}},
                            log_time=i + 1, publish_time=i + 1)
        w.finish()
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    notes = [w for w in flight.source.warnings if "velocity on /twist" in w]
    if expected is None:
        assert notes == []
    else:
        assert len(notes) == 1 and expected in notes[0]


@pytest.mark.parametrize("summary", [True, False])
def test_reading_goes_on_past_a_bad_chunk(simulated, mcap_path, tmp_path, summary):
    """A chunk whose bytes are damaged is skipped; the chunks after it are still read,
    with the summary (the fast path and the library) and without it (the in-order walk)."""
    from mcap.reader import make_reader

    data = bytearray(mcap_path.read_bytes())
    with mcap_path.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 4
    bad = chunks[len(chunks) // 2]
    at = bad.chunk_start_offset + bad.chunk_length - bad.compressed_size // 2
    data[at : at + 16] = bytes(16)  # zeros in the middle of its compressed records
    if not summary:
        data = data[: chunks[-1].chunk_start_offset + chunks[-1].chunk_length]  # no summary, no footer
    path = tmp_path / "bad_chunk.mcap"
    path.write_bytes(bytes(data))
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    force = flight.signals["force"]
    original = simulated.flight.signals["force"]
    t_bad = (bad.message_start_time - reader.origin, bad.message_end_time - reader.origin)
    inside = (original.t_ns >= t_bad[0]) & (original.t_ns <= t_bad[1])
    assert flight.source.recovered["chunks_skipped"] == 1
    assert any("damaged chunks" in w for w in flight.source.warnings)
    assert 0 <= len(force) - int((~inside).sum()) <= 2  # everything but the bad chunk's messages
    assert force.t_ns[-1] > t_bad[1] and len(force) < len(original)
    state = simulated.flight.signals["state"]
    s_inside = (state.t_ns >= t_bad[0]) & (state.t_ns <= t_bad[1])
    # The library's path read on past it too (a message at a chunk's edge may sit in its neighbour).
    assert 0 <= len(flight.signals["state"]) - int((~s_inside).sum()) <= 2
    assert flight.signals["state"].t_ns[-1] > t_bad[1]


def test_a_schema_its_decoder_cannot_parse_loses_its_topic_alone(mcap_path, tmp_path, monkeypatch):
    """mcap-ros2-support parses a schema's text to decode its messages; a damaged one
    (the fuzzer's flipped byte in a separator line) raised its parser's own
    InvalidFieldDefinition, an internal error. Now that channel's messages are skipped."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from inspectfly_logs.io import mcaplog

    path = tmp_path / "bad_schema.mcap"
    with mcap_path.open("rb") as src, path.open("wb") as dst:
        w = Writer(dst)
        w.start("ros2", "test")
        ids: dict[int, int] = {}
        for schema, channel, message in make_reader(src).iter_messages():
            if channel.id not in ids:
                text = schema.data.replace(b"=====\n", b"==<==\n", 1) if "Twist" in schema.name else schema.data
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                     w.register_schema(schema.name, schema.encoding, text))
            w.add_message(ids[channel.id], message.log_time, message.data, message.publish_time)
        w.finish()
    monkeypatch.setattr(mcaplog.McapLog, "_decode_fast", lambda self, collector: set(collector.wanted))
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert "velocity" not in flight.signals and len(flight.signals["force"]) > 1000
    assert any("velocity signal /state_estimator/twist" in w and "left out" in w for w in flight.source.warnings)


def test_receive_times_that_lag_their_stamps_are_put_back_on_the_stamps(simulated, tmp_path):
    """A recorder logs each topic a few ms after its stamps, with jitter (a fraction of a
    force sample): in receive time a pulse is distorted and the force and the velocity
    are offset. `--time log` places the samples at their stamps, carried onto the log
    clock by the force's median lag; `--time receive` keeps the receive times."""
    from inspectfly_logs.analysis.analyze import analyze_flight
    from inspectfly_logs.config.materials import load_library
    from inspectfly_logs.io.mcaplog import write_mcap

    path = tmp_path / "late.mcap"
    lags = {"force": (0.004, 0.0004), "velocity": (0.007, 0.001), "position": (0.002, 0.0005),
            "command": (0.004, 0.0004), "state": (0.004, 0.0004)}  # the last two without stamps
    write_mcap(simulated.flight, path, receive_lag_s=lags, seed=3)
    results = {}
    for time in ("log", "receive"):
        reader = open_log(path, time)
        flight = read_flight(reader, choose_signals(reader, {}))
        results[time] = (flight, analyze_flight(flight, simulated.scenario.vehicle, load_library()))
    aligned, an = results["log"]
    force = aligned.signals["force"]
    shift = force.t_ns - simulated.flight.signals["force"].t_ns
    assert np.ptp(shift) == 0  # the stamps, moved by one constant
    received = results["receive"][0].signals["force"].t_ns
    assert abs(np.median(force.t_ns - received)) < 1e5  # ... onto the log clock: the force's receive times
    vel_shift = aligned.signals["velocity"].t_ns - simulated.flight.signals["velocity"].t_ns
    assert np.all(vel_shift == shift[0])  # one clock for both topics
    assert set(aligned.source.stamp_aligned) == {"/ft_sensor/wrench", "/state_estimator/twist",
                                                 "/state_estimator/pose"}
    truth = simulated.truth
    k_true = truth["surface"]["contact_stiffness_n_per_m"]
    est, late = an.pulses[0], results["receive"][1].pulses[0]
    assert est.k_contact.value == pytest.approx(k_true, rel=0.01)
    in_memory = analyze_flight(simulated.flight, simulated.scenario.vehicle, load_library()).pulses[0]
    assert est.cor.value == pytest.approx(in_memory.cor.value, abs=0.005)
    assert est.cor.ci[0] < truth["pulses"][0]["cor"] < est.cor.ci[1]
    assert est.fit.rms_n < 1.5 * simulated.scenario.sensors.force_noise_n
    assert late.fit.rms_n > 3 * est.fit.rms_n  # in receive time the jitter is a misfit
    assert not results["receive"][0].source.stamp_aligned
    # The roles left on clocks of their own, which the analysis measures against the force's
    assert aligned.source.own_clock == ["command", "state"]
    assert results["receive"][0].source.own_clock == ["command", "orientation", "position", "state", "velocity"]


@pytest.mark.parametrize("types", [{"force": "Vector3Stamped", "velocity": "Odometry"},
                                   {"force": "Float64", "command": "WrenchStamped"}])
def test_other_message_types_are_read_back(simulated, tmp_path, types):
    """The sweep's MCAPs log the force, velocity and command as real rigs do."""
    from inspectfly_logs.io.mcaplog import write_mcap

    path = tmp_path / "types.mcap"
    write_mcap(simulated.flight, path, types=types)
    reader = open_log(path)
    reports = choose_signals(reader, {})
    flight = read_flight(reader, reports)
    for role in ("force", "velocity", "command"):
        np.testing.assert_allclose(flight.signals[role].values, simulated.flight.signals[role].values, atol=1e-9)
    for role, kind in types.items():
        assert {"Vector3Stamped": ".vector.", "Odometry": ".twist.twist.", "Float64": ".data",
                "WrenchStamped": "wrench_cmd.wrench"}[kind] in str(reports[role].choice.selector)


def test_a_signal_on_another_clock_hours_off_is_left_out(tmp_path, cli):
    """A node stamping on local time, 5 h off the others' UTC: nothing of its signal
    lines up with the force's pulses, and `replay` ticked its controller over the five
    hours between (9 M ticks: 270 s and 2.3 GB for a 4 s log). A signal none of whose
    samples lies within a minute of the force's span is left out, and said."""
    import dataclasses

    from inspectfly_logs.io.mcaplog import write_mcap

    reader = open_log(FIXTURES / "wood_bounce.mcap")
    whole = read_flight(reader, choose_signals(reader, {}))
    state = whole.signals["state"]
    late = dataclasses.replace(state, t_ns=state.t_ns + 5 * 3600 * 10**9)
    path = tmp_path / "local_time.mcap"
    write_mcap(dataclasses.replace(whole, signals={**whole.signals, "state": late}), path,
               origin_ns=whole.source.start_time_ns)
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {}))
    assert "state" not in flight.signals
    assert any("state signal /controller/state.data lies 5 h after the force's last sample" in w
               for w in flight.source.warnings), flight.source.warnings
    for role in ("force", "velocity", "command"):
        np.testing.assert_array_equal(flight.signals[role].values, whole.signals[role].values)
    assert flight.source.duration_s == pytest.approx(whole.source.duration_s, abs=0.1)  # the flight's, not 5 h
    done = cli("replay", str(path), "--vehicle", str(FIXTURES / "wood_bounce.vehicle.toml"), "--format", "json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["ticks"]["count"] < 10_000, report["ticks"]
