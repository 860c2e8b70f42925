"""The bulk decoders of Imu, Odometry, Float64 and the state (String, UInt8) against
rosbags' own deserialisation, message by message, in CDR and ROS 1; and the same
messages read through each container's fast path (MCAP, SQLite3 bag, ROS 1 bag)
against its library path."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from inspectfly_logs.flight import STATE_NAMES
from inspectfly_logs.io import baglog, choose_signals, layouts, mcaplog, open_log, read_flight

FRAMES = ["", "a", "abc", "abcd", "odom", "base_link", "a_rather_long_frame_name"]
STATES = [*STATE_NAMES, "Approach ", "unknown"]  # names as rigs write them, and one that is none
TYPES = {"imu": "sensor_msgs/msg/Imu", "odom": "nav_msgs/msg/Odometry", "cmd": "std_msgs/msg/Float64",
         "state": "std_msgs/msg/String", "mode": "std_msgs/msg/UInt8", "force": "geometry_msgs/msg/WrenchStamped"}
TOPICS = {"imu": "/imu/data", "odom": "/odometry", "cmd": "/controller/force_cmd", "state": "/controller/state",
          "mode": "/controller/mode", "force": "/ft_sensor/wrench"}


def _typestore(ros1: bool):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _messages(ts, n: int, seed: int = 2) -> dict[str, list]:
    """Random messages of each kind, frames of every length (and so every padding)."""
    T = ts.types
    rng = np.random.default_rng(seed)
    Time, Header, V3 = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"], T["geometry_msgs/msg/Vector3"]
    Q, P = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    out: dict[str, list] = {k: [] for k in TYPES}
    for i in range(n):
        t = 1_700_000_000_000_000_000 + i * 1_000_000
        stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        header = {"stamp": stamp, "frame_id": FRAMES[i % len(FRAMES)]}
        if "seq" in Header.__dataclass_fields__:
            header["seq"] = i
        hdr = Header(**header)
        r = rng.normal(size=80)
        out["imu"].append(T["sensor_msgs/msg/Imu"](
            header=hdr, orientation=Q(x=r[0], y=r[1], z=r[2], w=r[3]), orientation_covariance=r[4:13],
            angular_velocity=V3(x=r[13], y=r[14], z=r[15]), angular_velocity_covariance=r[16:25],
            linear_acceleration=V3(x=r[25], y=r[26], z=r[27]), linear_acceleration_covariance=r[28:37]))
        out["odom"].append(T["nav_msgs/msg/Odometry"](
            header=hdr, child_frame_id=FRAMES[(i * 3 + 1) % len(FRAMES)],
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](position=P(x=r[37], y=r[38], z=r[39]),
                                                 orientation=Q(x=r[40], y=r[41], z=r[42], w=r[43])),
                covariance=rng.normal(size=36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V3(x=r[44], y=r[45], z=r[46]),
                                                   angular=V3(x=r[47], y=r[48], z=r[49])),
                covariance=rng.normal(size=36))))
        out["cmd"].append(T["std_msgs/msg/Float64"](data=float(r[50])))
        out["state"].append(T["std_msgs/msg/String"](data=STATES[i % len(STATES)]))
        out["mode"].append(T["std_msgs/msg/UInt8"](data=i % 7))  # 5 and 6 are no state
        force = V3(x=r[51], y=r[52] + (25.0 if 50 <= i < 60 else 0.0), z=r[53])
        out["force"].append(T["geometry_msgs/msg/WrenchStamped"](
            header=hdr, wrench=T["geometry_msgs/msg/Wrench"](force=force, torque=V3(x=0.0, y=0.0, z=0.0))))
    return out


def _walk(msg, path: str):
    for part in path.split("."):
        msg = msg[int(part)] if part.isdigit() else getattr(msg, part)
    return msg


def _serialised(ros1: bool, kind: str, n: int):
    """(messages, their payloads, the library's deserialiser) of one kind, in one encoding."""
    ts = _typestore(ros1)
    msgs = _messages(ts, n)[kind]
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    de = ts.deserialize_ros1 if ros1 else ts.deserialize_cdr
    return msgs, [bytes(ser(m, TYPES[kind])) for m in msgs], de


@pytest.mark.parametrize("ros1", [False, True])
@pytest.mark.parametrize("kind", ["imu", "odom", "cmd"])
def test_numbers_equal_rosbags_message_by_message(ros1, kind):
    msgtype = TYPES[kind]
    msgs, payloads, de = _serialised(ros1, kind, 40)
    names = list(layouts.LAYOUTS[msgtype.rsplit("/", 1)[-1]][1])
    cols = layouts.decode_payloads(msgtype, payloads, names, "ros1" if ros1 else "cdr")
    for i, raw in enumerate(payloads):
        back = de(raw, msgtype)
        for name in names:
            assert cols[name][i] == _walk(back, name), (kind, i, name)
    if kind != "cmd":
        stamps = layouts.decode_payloads(msgtype, payloads, ["sec", "nanosec"], "ros1" if ros1 else "cdr")
        assert stamps["nanosec"].tolist() == [float(m.header.stamp.nanosec) for m in msgs]


@pytest.mark.parametrize("ros1", [False, True])
def test_a_velocitys_frame_is_read_off_its_payload_as_the_library_reads_it(ros1):
    """velocity_frame: Odometry's child_frame_id after a header frame of every length
    (CDR aligns the child's length to 4), a TwistStamped's header frame; big-endian
    CDR is left to the library."""
    from inspectfly_logs.io.rosbase import frame_of

    msgs, payloads, de = _serialised(ros1, "odom", 14)
    encoding = "ros1" if ros1 else "cdr"
    assert [layouts.velocity_frame(raw, TYPES["odom"], encoding) for raw in payloads] == [
        frame_of(de(raw, TYPES["odom"])) for raw in payloads] == [m.child_frame_id for m in msgs]
    ts = _typestore(ros1)
    twist = ts.types["geometry_msgs/msg/TwistStamped"](header=msgs[3].header, twist=msgs[3].twist.twist)
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    raw = bytes(ser(twist, "geometry_msgs/msg/TwistStamped"))
    assert layouts.velocity_frame(raw, "geometry_msgs/msg/TwistStamped", encoding) == msgs[3].header.frame_id
    if not ros1:
        with pytest.raises(layouts.LayoutError):
            layouts.velocity_frame(raw[:1] + b"\x00" + raw[2:], "geometry_msgs/msg/TwistStamped", "cdr")


@pytest.mark.parametrize("ros1", [False, True])
@pytest.mark.parametrize("kind", ["state", "mode"])
def test_states_equal_rosbags_message_by_message(ros1, kind):
    from inspectfly_logs.io.rosbase import state_codes

    msgtype = TYPES[kind]
    _, payloads, de = _serialised(ros1, kind, 30)
    codes = layouts.decode_payloads(msgtype, payloads, ["data"], "ros1" if ros1 else "cdr")["data"]
    library = state_codes([de(raw, msgtype).data for raw in payloads])  # what the slow path makes of them
    np.testing.assert_array_equal(state_codes(codes), library)
    assert (library >= 0).any() and (library < 0).any()


def test_a_string_is_decoded_in_bulk_only_as_the_state():
    assert layouts.supports("std_msgs/msg/String", "cdr", ["data"], "state")
    assert not layouts.supports("std_msgs/msg/String", "cdr", ["data"], "command")
    assert layouts.supports("nav_msgs/msg/Odometry", "ros1", ["twist", "twist", "linear", "{axis}"], "velocity")


# -- each container's fast path against its library path ---------------------------
def _write_bag(path, ros1: bool, n: int, storage: str = "sqlite3") -> None:
    ts = _typestore(ros1)
    msgs = _messages(ts, n)
    if ros1:
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer, ser = Writer(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    with writer as w:
        conns = {k: w.add_connection(TOPICS[k], TYPES[k], typestore=ts) for k in TYPES}
        for i in range(n):
            for k in TYPES:
                t = 1_700_000_000_000_000_000 + i * 1_000_000 + list(TYPES).index(k) * 1000 + 2_000_000
                w.write(conns[k], t, ser(msgs[k][i], TYPES[k]))


def _write_mcap(path, n: int) -> None:
    from mcap.writer import Writer

    ts = _typestore(False)
    msgs = _messages(ts, n)
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=4096)
        w.start("ros2", "test")
        ids = {}
        for k, msgtype in TYPES.items():
            text, _ = ts.generate_msgdef(msgtype, ros_version=2)
            ids[k] = w.register_channel(TOPICS[k], "cdr", w.register_schema(msgtype, "ros2msg", text.encode()))
        for i in range(n):
            for k, msgtype in TYPES.items():
                t = 1_700_000_000_000_000_000 + i * 1_000_000 + list(TYPES).index(k) * 1000 + 2_000_000
                w.add_message(ids[k], t, bytes(ts.serialize_cdr(msgs[k][i], msgtype)), t)
        w.finish()


SELECTORS = {"velocity": "/odometry.twist.twist.linear.y", "imu": "/imu/data.linear_acceleration.z",
             "command": "/controller/force_cmd.data", "position": "/odometry.pose.pose.position.{axis}",
             "orientation": "/odometry.pose.pose.orientation.{quat}"}


@pytest.mark.parametrize("container", ["mcap", "sqlite3", "ros1"])
@pytest.mark.parametrize("state", ["/controller/state.data", "/controller/mode.data"])
def test_fast_path_equals_the_library_in_every_container(tmp_path, monkeypatch, container, state):
    path = tmp_path / {"mcap": "log.mcap", "sqlite3": "bag", "ros1": "log.bag"}[container]
    _write_mcap(path, 120) if container == "mcap" else _write_bag(path, container == "ros1", 120)
    selectors = {**SELECTORS, "state": state}
    reader = open_log(path)
    fast = read_flight(reader, choose_signals(reader, selectors))
    assert {TOPICS["imu"], TOPICS["odom"], TOPICS["cmd"], state.rsplit(".", 1)[0]} <= reader.decoded_fast
    monkeypatch.setattr(mcaplog.McapLog, "_decode_fast", lambda self, collector: set(collector.wanted))
    monkeypatch.setattr(baglog.BagLog, "_read_fast", lambda self, collector: set(collector.wanted))
    reader = open_log(path)
    slow = read_flight(reader, choose_signals(reader, selectors))
    assert set(fast.signals) == set(slow.signals) >= {"force", "velocity", "imu", "command", "state"}
    for role in slow.signals:
        np.testing.assert_array_equal(fast.signals[role].t_ns, slow.signals[role].t_ns, err_msg=role)
        np.testing.assert_array_equal(fast.signals[role].values, slow.signals[role].values, err_msg=role)
    assert 0 < len(fast.signals["state"]) < 120  # names that are no state were dropped, as by the library


@pytest.mark.parametrize("encoding, payload", [("ros1", b"\x05\x00"), ("cdr", b"\x00\x01\x00\x00\x05\x00")])
def test_a_state_string_too_short_for_its_length_is_no_layout(encoding, payload):
    """A String payload cut short before its length's four bytes (a fuzzed ROS 1 bag's,
    at its chunk's end) was read past the buffer: an IndexError, an internal error.
    It does not fit the layout: the library's path reads it instead, or says so."""
    good = layouts.decode_payloads("std_msgs/msg/String", [b"\x08\x00\x00\x00approach" if encoding == "ros1"
                                                             else b"\x00\x01\x00\x00\x09\x00\x00\x00approach\x00"],
                                   ["data"], encoding)
    assert good["data"][0] == STATE_NAMES.index("approach")
    with pytest.raises(layouts.LayoutError, match="too short"):
        layouts.decode_payloads("std_msgs/msg/String", [payload], ["data"], encoding)


@pytest.mark.parametrize("container", ["mcap", "sqlite3", "mcap-storage", "ros1"])
def test_an_odometrys_velocity_is_in_its_child_frame_in_every_container(tmp_path, monkeypatch, container):
    """Odometry's twist is in its child frame (the body's), its header names the world's
    ('odom'): read off the first payload by each container's fast path, as the library's
    `frame_of` says. Before, the header's frame was read, and the velocity rotated by
    the pose's orientation as if it were the world's."""
    monkeypatch.setattr(sys.modules[__name__], "FRAMES", ["odom", "base_link"])  # header 'odom', child 'base_link'
    path = tmp_path / {"mcap": "log.mcap", "sqlite3": "bag", "mcap-storage": "bag", "ros1": "log.bag"}[container]
    if container == "mcap":
        _write_mcap(path, 120)
    else:
        _write_bag(path, container == "ros1", 120, storage="mcap" if container == "mcap-storage" else "sqlite3")
    messages = _messages(_typestore(container == "ros1"), 120)["odom"]
    reader = open_log(path)
    flight = read_flight(reader, choose_signals(reader, {"velocity": "/odometry.twist.twist.linear.y"}))
    assert TOPICS["odom"] in reader.decoded_fast
    assert not any("frame" in w for w in flight.source.warnings), flight.source.warnings
    np.testing.assert_array_equal(flight.signals["velocity"].values, [m.twist.twist.linear.y for m in messages])
