"""The bulk CDR decoder against the library's decoder, message by message."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

from inspectfly_logs.io import choose_signals, layouts, mcapfast, open_log, read_flight
from inspectfly_logs.io.rosmsg import DEFINITIONS

FRAMES = ["", "a", "abc", "abcd", "tool", "base_link", "a_rather_long_frame_name"]


def _write(path, n=400, chunk_size=4096):
    rng = np.random.default_rng(1)
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        sw = w.register_msgdef("geometry_msgs/msg/WrenchStamped", DEFINITIONS["geometry_msgs/msg/WrenchStamped"])
        sp = w.register_msgdef("geometry_msgs/msg/PoseStamped", DEFINITIONS["geometry_msgs/msg/PoseStamped"])
        sf = w.register_msgdef("std_msgs/msg/Float64", DEFINITIONS["std_msgs/msg/Float64"])
        for i in range(n):
            t = 10**18 + i * 1_000_000
            stamp = {"sec": int(t // 10**9), "nanosec": int(t % 10**9)}
            v = rng.normal(size=7)
            w.write_message("/ft/wrench", sw, {"header": {"stamp": stamp, "frame_id": FRAMES[i % len(FRAMES)]},
                                               "wrench": {"force": {"x": v[0], "y": v[1], "z": v[2]},
                                                          "torque": {"x": v[3], "y": v[4], "z": v[5]}}},
                            log_time=t, publish_time=t)
            if i % 3 == 0:
                w.write_message("/pose", sp, {"header": {"stamp": stamp, "frame_id": FRAMES[(i // 3) % len(FRAMES)]},
                                              "pose": {"position": {"x": v[0], "y": v[1], "z": v[2]},
                                                       "orientation": {"x": v[3], "y": v[4], "z": v[5], "w": v[6]}}},
                                log_time=t + 7, publish_time=t + 7)
                w.write_message("/cmd", sf, {"data": float(v[6])}, log_time=t + 3, publish_time=t + 3)
        w.finish()


def _library(path, topic, fields):
    out_t, out_v = [], []
    with path.open("rb") as fh:
        for _, _, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[topic]):
            obj = decoded
            for f in fields:
                obj = getattr(obj, f)
            out_t.append(message.log_time)
            out_v.append(obj)
    return np.array(out_t), np.array(out_v)


@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_a_channels_first_payload_is_the_librarys_first_message(tmp_path, chunk_size):
    """first_payload (a velocity's frame, read off one payload) finds a channel's first
    message through the indexes, in whichever chunk it begins; None for no channel."""
    path = tmp_path / "f.mcap"
    _write(path, chunk_size=chunk_size)
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
        for cid, channel in summary.channels.items():
            fh.seek(0)
            first = next(m for _, _, m in make_reader(fh).iter_messages(topics=[channel.topic]))
            assert mcapfast.first_payload(fh, summary, [cid]) == (first.data, cid)
        assert mcapfast.first_payload(fh, summary, [999]) is None


@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_fast_decoder_equals_the_library(tmp_path, chunk_size):
    path = tmp_path / "f.mcap"
    _write(path, chunk_size=chunk_size)
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
        ids = {ch.topic: cid for cid, ch in summary.channels.items()}
        types = {cid: (summary.schemas[ch.schema_id].name, "cdr") for cid, ch in summary.channels.items()}
        decoded = mcapfast.read_channels(fh, summary, types)
    for topic, names in (("/ft/wrench", layouts.LAYOUTS["WrenchStamped"][1]),
                         ("/pose", layouts.LAYOUTS["PoseStamped"][1]), ("/cmd", ("data",))):
        times, values = decoded[ids[topic]]
        for name in names:
            lt, lv = _library(path, topic, name.split("."))
            np.testing.assert_array_equal(times, lt)
            np.testing.assert_array_equal(values[name], lv, err_msg=f"{topic} {name}")
        if topic != "/cmd":
            lt, lv = _library(path, topic, ["header", "stamp", "nanosec"])
            np.testing.assert_array_equal(values["nanosec"], lv)


def test_reader_uses_the_fast_path_and_matches(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path)
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {"force": "/ft/wrench.wrench.force.y",
                                                         "command": "/cmd.data"}))
    assert reader.decoded_fast == {"/ft/wrench", "/cmd", "/pose"}  # the pose was found as the position
    lt, lv = _library(path, "/ft/wrench", ["wrench", "force", "y"])
    np.testing.assert_array_equal(flight.signals["force"].values, lv)
    np.testing.assert_array_equal(flight.signals["force"].t_ns, lt - lt.min())


def test_layout_mismatch_is_refused():
    with pytest.raises(layouts.LayoutError):
        layouts.decode_payloads("geometry_msgs/msg/WrenchStamped", [b"\x00\x01\x00\x00" + b"\x00" * 20], ["sec"])


def _write_ros1(path, n=300, damage=None):
    """An MCAP with ROS 1 channels (`ros1msg` schemas, `ros1` messages), serialised by
    rosbags; `damage(i, payload)` gives the i-th step's payloads as written."""
    from mcap.writer import Writer as McapWriter
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    rng = np.random.default_rng(5)
    with path.open("wb") as fh:
        w = McapWriter(fh, chunk_size=2048)
        w.start("ros1", "test")
        chans = {}
        for topic, msgtype in (("/ft_sensor/wrench", "geometry_msgs/msg/WrenchStamped"),
                               ("/odom_twist", "geometry_msgs/msg/TwistStamped"),
                               ("/controller/force_cmd", "std_msgs/msg/Float64")):
            text, _ = ts.generate_msgdef(msgtype, ros_version=1)
            sid = w.register_schema(msgtype.replace("/msg/", "/"), "ros1msg", text.encode())
            chans[topic] = (w.register_channel(topic, "ros1", sid), msgtype)
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 1_000_000
            v = rng.normal(size=6)
            v[1] += 25.0 if 100 <= i < 110 else 0.0
            hdr = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9,
                                                                                      nanosec=t % 10**9),
                                           frame_id=FRAMES[i % len(FRAMES)])
            vec = T["geometry_msgs/msg/Vector3"]
            msgs = {"/ft_sensor/wrench": T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=T[
                "geometry_msgs/msg/Wrench"](force=vec(x=v[0], y=v[1], z=v[2]), torque=vec(x=v[3], y=v[4], z=v[5])))}
            if i % 4 == 0:
                msgs["/odom_twist"] = T["geometry_msgs/msg/TwistStamped"](header=hdr, twist=T[
                    "geometry_msgs/msg/Twist"](linear=vec(x=v[3], y=v[4], z=v[5]), angular=vec(x=0.0, y=0.0, z=0.0)))
                msgs["/controller/force_cmd"] = T["std_msgs/msg/Float64"](data=float(v[0]))
            for topic, msg in msgs.items():
                cid, msgtype = chans[topic]
                data = bytes(ts.serialize_ros1(msg, msgtype))
                w.add_message(cid, log_time=t, publish_time=t, data=damage(i, data) if damage else data)
        w.finish()


def test_ros1_channels_fast_and_library_agree(tmp_path, monkeypatch):
    from inspectfly_logs.io import mcaplog

    path = tmp_path / "ros1.mcap"
    _write_ros1(path)
    reader = open_log(path)
    fast = read_flight(reader, choose_signals(reader, {}))
    assert reader.decoded_fast == {"/ft_sensor/wrench", "/odom_twist", "/controller/force_cmd"}
    monkeypatch.setattr(mcaplog.McapLog, "_decode_fast", lambda self, collector: set(collector.wanted))
    reader = open_log(path)
    slow = read_flight(reader, choose_signals(reader, {}))  # mcap-ros1-support's decoder
    assert set(fast.signals) == set(slow.signals) >= {"force", "velocity", "command"}
    for role in slow.signals:
        np.testing.assert_array_equal(fast.signals[role].t_ns, slow.signals[role].t_ns)
        np.testing.assert_array_equal(fast.signals[role].values, slow.signals[role].values)
    assert len(fast.signals["force"]) == 300 and np.ptp(fast.signals["force"].values) > 20


def test_a_ros1_payload_cut_short_is_skipped_by_either_path(tmp_path, monkeypatch):
    """genpy (mcap-ros1-support's decoder) raises its own DeserializationError on a
    payload cut short, not struct.error: it was an internal error on the library's path."""
    from inspectfly_logs.io import mcaplog

    path = tmp_path / "cut.mcap"
    _write_ros1(path, damage=lambda i, data: data[: len(data) // 2] if i % 50 == 8 else data)
    for fast in (True, False):
        if not fast:
            monkeypatch.setattr(mcaplog.McapLog, "_decode_fast", lambda self, collector: set(collector.wanted))
        reader = open_log(path)
        flight = read_flight(reader, choose_signals(reader, {}))
        assert len(flight.signals["force"]) == 300 - 6 and len(flight.signals["velocity"]) == 75 - 3, fast
        assert any("could not be decoded" in w for w in flight.source.warnings), flight.source.warnings


def test_ros1_layout_checks_its_length():
    with pytest.raises(layouts.LayoutError):
        layouts.decode_payloads("geometry_msgs/WrenchStamped", [b"\x00" * 12 + b"\x03\x00\x00\x00abc" + b"\x00" * 40],
                                ["sec"], "ros1")
