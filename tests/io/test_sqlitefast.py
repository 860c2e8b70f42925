"""The SQLite3 bag fast path (SQL over `messages`, bulk CDR decode) against rosbags'
own reader and decoder, on a bag written by rosbags' own writer."""

from __future__ import annotations

import numpy as np
import pytest

from inspectfly_logs.io import baglog, choose_signals, layouts, open_log, read_flight

FRAMES = ["", "a", "abc", "abcd", "tool", "base_link", "a_rather_long_frame_name"]


def _write_bag(path, n=700, storage="sqlite3"):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    Vector3, Wrench = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Wrench"]
    WrenchStamped, Twist = ts.types["geometry_msgs/msg/WrenchStamped"], ts.types["geometry_msgs/msg/Twist"]
    TwistStamped, Float64 = ts.types["geometry_msgs/msg/TwistStamped"], ts.types["std_msgs/msg/Float64"]
    rng = np.random.default_rng(3)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        cw = w.add_connection("/ft_sensor/wrench", WrenchStamped.__msgtype__, typestore=ts)
        cv = w.add_connection("/state_estimator/twist", TwistStamped.__msgtype__, typestore=ts)
        cc = w.add_connection("/controller/force_cmd", Float64.__msgtype__, typestore=ts)
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 1_000_000
            v = rng.normal(size=6)
            v[1] += 30.0 if 300 <= i < 320 else 0.0  # an excursion along y: the force's axis
            hdr = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=FRAMES[i % len(FRAMES)])
            w.write(cw, t, ts.serialize_cdr(WrenchStamped(header=hdr, wrench=Wrench(
                force=Vector3(x=v[0], y=v[1], z=v[2]), torque=Vector3(x=v[3], y=v[4], z=v[5]))),
                WrenchStamped.__msgtype__))
            if i % 5 == 0:
                hdr = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=FRAMES[(i // 5) % 7])
                w.write(cv, t + 11, ts.serialize_cdr(TwistStamped(header=hdr, twist=Twist(
                    linear=Vector3(x=v[3], y=v[4], z=v[5]), angular=Vector3(x=0.0, y=0.0, z=0.0))),
                    TwistStamped.__msgtype__))
                w.write(cc, t + 5, ts.serialize_cdr(Float64(data=float(v[0])), Float64.__msgtype__))


def _read(path, selectors):
    reader = open_log(path)
    return read_flight(reader, choose_signals(reader, selectors))


@pytest.mark.parametrize("selectors", [{}, {"velocity": "/state_estimator/twist.twist.linear.x",
                                             "command": "-/controller/force_cmd.data"}])
def test_fast_path_equals_rosbags(tmp_path, monkeypatch, selectors):
    bag = tmp_path / "bag"
    _write_bag(bag)
    calls = []
    real = layouts.decode_payloads
    monkeypatch.setattr(layouts, "decode_payloads", lambda *a: calls.append(a[0]) or real(*a))
    fast = _read(bag, selectors)
    assert {"geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/TwistStamped", "std_msgs/msg/Float64"} <= \
        set(calls)
    monkeypatch.setattr(baglog.BagLog, "_read_fast", lambda self, collector: set(collector.wanted))
    slow = _read(bag, selectors)
    assert set(fast.signals) == set(slow.signals) >= {"force", "velocity", "command"}
    for role in slow.signals:
        np.testing.assert_array_equal(fast.signals[role].t_ns, slow.signals[role].t_ns, err_msg=role)
        np.testing.assert_array_equal(fast.signals[role].values, slow.signals[role].values, err_msg=role)
    assert fast.source.warnings == slow.source.warnings  # the velocity's frame is still checked


def test_lone_db3_and_batches(tmp_path, monkeypatch):
    bag = tmp_path / "bag"
    _write_bag(bag, n=350)
    monkeypatch.setattr(baglog, "SQL_BATCH", 64)  # many batches
    db3 = next(bag.glob("*.db3"))
    whole, lone = _read(bag, {}), _read(db3, {})
    for role in whole.signals:
        np.testing.assert_array_equal(whole.signals[role].values, lone.signals[role].values)
    assert len(whole.signals["force"]) == 350


def test_header_time_takes_the_library_path(tmp_path, monkeypatch):
    bag = tmp_path / "bag"
    _write_bag(bag, n=200)
    reader = open_log(bag, "header")
    flight = read_flight(reader, choose_signals(reader, {}))
    t = flight.signals["force"].t_ns
    assert np.all(np.diff(t) == 1_000_000) and t[0] == 0


def test_a_damaged_page_is_read_row_by_row_up_to_it(tmp_path, monkeypatch, cli):
    bag = tmp_path / "bag"
    _write_bag(bag, n=5000)
    whole = _read(bag, {})
    db = next(bag.glob("*.db3"))
    data = bytearray(db.read_bytes())
    mid = (len(data) // 4096 // 2) * 4096
    data[mid : mid + 4096] = b"\xa5" * 4096  # one page of garbage
    db.write_bytes(bytes(data))
    monkeypatch.setattr(baglog, "SQL_BATCH", 1000)  # the damage falls inside a batch
    flight = _read(bag, {})
    force = flight.signals["force"]
    assert 0 < len(force) < len(whole.signals["force"])
    np.testing.assert_array_equal(force.values, whole.signals["force"].values[: len(force)])  # up to it, exactly
    assert len(force) % 1000 != 0  # the batch with the damage was read row by row
    assert "malformed" in flight.source.recovered["stopped_at"]
    assert sum("stopped at damage" in w for w in flight.source.warnings) == 1  # one line for all its topics
    assert flight.source.recovered["messages_read"] > len(force)  # every topic's, not the last one's
    result = cli("info", str(bag))
    assert result.returncode == 0 and "Traceback" not in result.stderr


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_opened_from_metadata_like_rosbags(tmp_path, monkeypatch, storage):
    """SQLite3 and single-file MCAP storage open from metadata.yaml without rosbags (its
    import alone 0.1–0.2 s), with what rosbags reads; and read the same flight."""
    import rosbags.highlevel

    bag = tmp_path / "bag"
    _write_bag(bag, n=300, storage=storage)
    with monkeypatch.context() as without:
        without.setattr(rosbags.highlevel, "AnyReader", None)  # not called: neither to open nor to read
        ours = open_log(bag)
        flight = read_flight(ours, choose_signals(ours, {}))
    monkeypatch.setattr(baglog.BagLog, "_open_metadata", lambda self: False)
    theirs = open_log(bag)
    assert ours.format == theirs.format == "ROS 2 bag directory"
    assert ours.topics() == theirs.topics()
    assert (ours.origin, ours._end) == (theirs.origin, theirs._end)
    again = read_flight(theirs, choose_signals(theirs, {}))
    assert set(flight.signals) == set(again.signals) >= {"force", "velocity"}
    for role in flight.signals:
        np.testing.assert_array_equal(flight.signals[role].values, again.signals[role].values, err_msg=role)


def test_damage_rosbags_meets_part_way_is_damage(tmp_path, monkeypatch):
    """rosbags ≥ 0.11 reads SQLite3 through apsw, whose errors are not sqlite3's: a
    damaged page met part-way through rosbags' reading (a flipped byte in a fuzzed
    copy of fixtures/wood_bounce_ros2) raised apsw.CorruptError, an internal error. It
    is damage: what was read is kept, and said."""
    apsw = pytest.importorskip("apsw")
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    _write_bag(bag, n=2000)
    real = AnyReader.messages

    def breaks_part_way(self, *args, **kwargs):
        for i, item in enumerate(real(self, *args, **kwargs)):
            if i == 1200:
                raise apsw.CorruptError("database disk image is malformed")
            yield item

    monkeypatch.setattr(AnyReader, "messages", breaks_part_way)
    monkeypatch.setattr(baglog.BagLog, "_read_fast", lambda self, collector: set(collector.wanted))
    flight = _read(bag, {})
    assert 0 < len(flight.signals["force"]) < 2000
    assert "CorruptError: database disk image is malformed" in flight.source.recovered["stopped_at"]


def test_a_metadata_topic_without_its_type_is_left_out(tmp_path, cli):
    """A damaged metadata.yaml whose topic lost its type (`type:` and nothing after)
    gave an internal error (None has no rsplit); the bag is opened without it."""
    bag = tmp_path / "bag"
    _write_bag(bag, n=300)
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    assert "type: std_msgs/msg/Float64" in text
    meta.write_text(text.replace("type: std_msgs/msg/Float64", "type:"))
    for command in ("info", "analyze"):
        result = cli(command, str(bag), *(["--mass", "2", "--tool-stiffness", "5e4"] if command == "analyze" else []))
        assert result.returncode in (0, 3, 4), result.stderr
        assert "Traceback" not in result.stderr and "internal error" not in result.stderr
        assert len(result.stderr.strip().splitlines()) <= 3


def _read_with_stamps_changed(tmp_path, update: str):
    """A bag read whole, and read again after `update` ran on its messages table."""
    import sqlite3

    bag = tmp_path / "bag"
    _write_bag(bag, n=700)
    whole = _read(bag, {})
    with sqlite3.connect(next(bag.glob("*.db3"))) as con:
        con.execute(update)
    return whole, _read(bag, {})


def test_a_sample_stamped_far_from_the_rest_is_dropped(tmp_path, cli):
    """A damaged bag's stamps (a fuzzed copy of fixtures/wood_bounce_ros2: 1e18 ns apart)
    asked the analysis for 87 GiB of bins. A sample more than a day from its signal's
    median is damage: dropped, and said; the origin stays the log's."""
    whole, flight = _read_with_stamps_changed(
        tmp_path, "UPDATE messages SET timestamp = 9000000000000000000 WHERE id = (SELECT MIN(id) FROM messages) + 50")
    assert any("stamped more than a day from the others were dropped" in w for w in flight.source.warnings)
    for role, sig in flight.signals.items():
        assert sig.t_ns.max() - sig.t_ns.min() < 10**10, role
    assert flight.source.start_time_ns == whole.source.start_time_ns
    assert len(flight.signals["force"]) >= len(whole.signals["force"]) - 1


def test_a_signal_stamped_days_from_the_force_is_left_out(tmp_path):
    """A fuzzed bag's velocity, most of it stamped 11.6 days late: each signal agreed with
    itself, so no sample was far from its own median, and the replay's controller ticked
    from the first sample to the last (3.7 GiB). A signal more than a day from the
    force's span is not on the flight's clock: left out, and said."""
    whole, flight = _read_with_stamps_changed(
        tmp_path, "UPDATE messages SET timestamp = timestamp + 1000000000000000 WHERE id % 7 != 0 AND topic_id = "
        "(SELECT id FROM topics WHERE name = '/state_estimator/twist')")
    assert "velocity" not in flight.signals
    assert any("velocity signal /state_estimator/twist" in w and "11.6 days from the force's" in w
               for w in flight.source.warnings), flight.source.warnings
    assert flight.source.duration_s == pytest.approx(whole.source.duration_s, abs=0.01)
    for role in ("force", "command"):
        np.testing.assert_array_equal(flight.signals[role].values, whole.signals[role].values)
