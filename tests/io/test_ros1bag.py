"""ROS 1 bags through their own records: the fast path against rosbags' reader, on
bags written by rosbags' own writer (uncompressed, bz2, lz4), and the chunk scan of a
bag without its index."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from inspectfly_logs.io import baglog, choose_signals, open_log, read_flight, ros1bag

FRAMES = ["", "a", "abc", "abcd", "tool", "base_link", "a_rather_long_frame_name"]


def _write_bag(path, n=900, compression=None):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    vec = T["geometry_msgs/msg/Vector3"]
    rng = np.random.default_rng(7)
    w = Writer(path)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression))
    with w:
        cw = w.add_connection("/ft_sensor/wrench", "geometry_msgs/msg/WrenchStamped", typestore=ts)
        cv = w.add_connection("/state_estimator/twist", "geometry_msgs/msg/TwistStamped", typestore=ts)
        cs = w.add_connection("/controller/state", "std_msgs/msg/String", typestore=ts)
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 1_000_000
            v = rng.normal(size=6)
            v[1] += 30.0 if 400 <= i < 420 else 0.0
            hdr = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](
                sec=t // 10**9, nanosec=t % 10**9), frame_id=FRAMES[i % len(FRAMES)])
            w.write(cw, t, ts.serialize_ros1(T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=T[
                "geometry_msgs/msg/Wrench"](force=vec(x=v[0], y=v[1], z=v[2]), torque=vec(x=v[3], y=v[4], z=v[5]))),
                "geometry_msgs/msg/WrenchStamped"))
            if i % 5 == 0:
                w.write(cv, t + 13, ts.serialize_ros1(T["geometry_msgs/msg/TwistStamped"](header=hdr, twist=T[
                    "geometry_msgs/msg/Twist"](linear=vec(x=v[3], y=v[4], z=v[5]), angular=vec(x=0.0, y=0.0, z=0.0))),
                    "geometry_msgs/msg/TwistStamped"))
                state = "approach" if i < 400 else "retreat"
                w.write(cs, t + 2, ts.serialize_ros1(T["std_msgs/msg/String"](data=state), "std_msgs/msg/String"))


def _read(path, time="log"):
    reader = open_log(path, time)
    return read_flight(reader, choose_signals(reader, {}))


def _same(a, b):
    assert set(a.signals) == set(b.signals) >= {"force", "velocity", "state"}
    for role in b.signals:
        np.testing.assert_array_equal(a.signals[role].t_ns, b.signals[role].t_ns, err_msg=role)
        np.testing.assert_array_equal(a.signals[role].values, b.signals[role].values, err_msg=role)


@pytest.mark.parametrize("compression", [None, "BZ2", "LZ4"])
def test_fast_path_equals_rosbags(tmp_path, monkeypatch, compression):
    bag = tmp_path / "f.bag"
    _write_bag(bag, compression=compression)
    calls = []
    real = ros1bag.read_connections
    monkeypatch.setattr(ros1bag, "read_connections", lambda *a: calls.append(1) or real(*a))
    fast = _read(bag)
    assert calls
    monkeypatch.setattr(baglog.BagLog, "_read_fast", lambda self, collector: set(collector.wanted))
    slow = _read(bag)
    _same(fast, slow)
    assert fast.source.warnings == slow.source.warnings


def _unindex(bag, keep_fraction=1.0):
    """The bag as a recorder killed before closing it leaves it: no index, maybe cut."""
    data = bytearray(bag.read_bytes())
    with bag.open("rb") as fh:
        fh.seek(len(ros1bag.MAGIC))
        header, _ = ros1bag.read_record(fh)
    index_pos = struct.unpack("<Q", header["index_pos"])[0]
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = b"\0" * 8
    del data[index_pos:]
    cut = int(len(data) * keep_fraction)
    bag.write_bytes(bytes(data[:cut]))


def test_a_bag_without_its_index_is_scanned(tmp_path):
    bag = tmp_path / "f.bag"
    _write_bag(bag, compression="LZ4")
    whole = _read(bag)
    _unindex(bag)
    scanned = _read(bag)
    _same(scanned, whole)
    assert scanned.source.format.startswith("ROS 1 bag (no index")
    assert scanned.source.recovered["messages_read"] == 900 + 2 * 180
    assert any("scanning" in w for w in scanned.source.warnings)
    # The velocity's frame is still checked (its first payload's frame_id: "" here, so a warning).
    assert [w for w in scanned.source.warnings if "velocity on" in w] == \
        [w for w in whole.source.warnings if "velocity on" in w]


def test_a_cut_unindexed_bag_gives_what_it_holds(tmp_path, cli):
    bag = tmp_path / "f.bag"
    _write_bag(bag)  # uncompressed: chunks of about 768 KiB hold everything here, so a cut is inside one
    _unindex(bag, keep_fraction=0.6)
    flight = _read(bag)
    assert flight.source.recovered["stopped_at"]
    n = len(flight.signals["force"])
    assert 0 < n < 900
    result = cli("info", str(bag))
    assert result.returncode == 0 and "/ft_sensor/wrench" in result.stdout


def test_header_time_reads_stamps(tmp_path):
    bag = tmp_path / "f.bag"
    _write_bag(bag, n=300)
    flight = _read(bag, "header")
    assert np.all(np.diff(flight.signals["force"].t_ns) == 1_000_000)
    assert np.array_equal(flight.signals["velocity"].t_ns, flight.signals["force"].t_ns[::5])
