"""Velocity frames, `--pose` and `--imu`: a world-frame velocity rotated into the body
frame with the logged orientation (contract.md), on an MCAP written by the library."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcap_ros2.writer import Writer

from inspectfly_logs.errors import UsageError
from inspectfly_logs.io import choose_signals, open_log, read_flight
from inspectfly_logs.io.rosbase import quaternion_at, rotate_into_body
from inspectfly_logs.io.rosmsg import DEFINITIONS

IMU_DEF = ("std_msgs/Header header\ngeometry_msgs/Vector3 linear_acceleration\n" + "=" * 80 +
           "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 +
           "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n" + "=" * 80 +
           "\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z")
T0 = 1_700_000_000_000_000_000


def _yaw_quat(yaw):
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _write(path, frame="map", poses=("/state_estimator/pose",), n=400, lag_ns=0):
    """Body velocity (0, v_b, 0) with v_b a ramp; logged in `frame` as R(yaw)·v_body, the
    yaw turning slowly; a force pulse along body y; an IMU."""
    with path.open("wb") as fh:
        w = Writer(fh)
        sw = w.register_msgdef("geometry_msgs/msg/WrenchStamped", DEFINITIONS["geometry_msgs/msg/WrenchStamped"])
        st = w.register_msgdef("geometry_msgs/msg/TwistStamped", DEFINITIONS["geometry_msgs/msg/TwistStamped"])
        sp = w.register_msgdef("geometry_msgs/msg/PoseStamped", DEFINITIONS["geometry_msgs/msg/PoseStamped"])
        si = w.register_msgdef("sensor_msgs/msg/Imu", IMU_DEF)
        for i in range(n):
            t = T0 + i * 5_000_000
            stamp = {"sec": (t - lag_ns) // 10**9, "nanosec": (t - lag_ns) % 10**9}
            yaw = 0.3 + 0.002 * i
            v_b = 0.1 + 0.001 * i
            f = 20.0 if 200 <= i < 205 else 0.01 * math.sin(i)
            w.write_message("/ft_sensor/wrench", sw, {"header": {"stamp": stamp, "frame_id": "tool"},
                                                      "wrench": {"force": {"x": 0.0, "y": f, "z": 0.0},
                                                                 "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}},
                            log_time=t, publish_time=t)
            vx, vy = -math.sin(yaw) * v_b, math.cos(yaw) * v_b
            w.write_message("/state_estimator/twist", st, {"header": {"stamp": stamp, "frame_id": frame},
                                                           "twist": {"linear": {"x": vx, "y": vy, "z": 0.0},
                                                                     "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}},
                            log_time=t + 1, publish_time=t + 1)
            for k, topic in enumerate(poses):
                w.write_message(topic, sp, {"header": {"stamp": stamp, "frame_id": "map"},
                                            "pose": {"position": {"x": 0.0, "y": 0.001 * i + k, "z": 1.5},
                                                     "orientation": _yaw_quat(yaw)}},
                                log_time=t + 2, publish_time=t + 2)
            w.write_message("/imu", si, {"header": {"stamp": stamp, "frame_id": "base_link"},
                                         "linear_acceleration": {"x": 0.0, "y": -f / 2.5, "z": 9.81}},
                            log_time=t + 3, publish_time=t + 3)
        w.finish()


def _read(path, **selectors):
    reader = open_log(path)
    return read_flight(reader, choose_signals(reader, selectors))


def test_world_velocity_rotated_into_the_body_frame(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path)
    flight = _read(path)
    v = flight.signals["velocity"]
    expected = 0.1 + 0.001 * np.arange(400)
    np.testing.assert_allclose(v.values, expected, atol=1e-9)  # the orientation is interpolated between samples
    assert any("rotated into the body frame" in w for w in flight.source.warnings)
    q = flight.signals["orientation"]
    assert q.values.shape == (400, 4)
    # The IMU along the normal (y), found by its type.
    np.testing.assert_allclose(flight.signals["imu"].values[200], -20.0 / 2.5)


def test_body_frame_is_used_as_logged(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, frame="base_link")
    flight = _read(path)
    assert not any("frame" in w for w in flight.source.warnings)
    assert flight.signals["velocity"].values[0] == pytest.approx(math.cos(0.3) * 0.1)


def test_world_velocity_without_orientation_or_one_axis_says_so(tmp_path):
    path = tmp_path / "f.mcap"
    _write(path, poses=())
    flight = _read(path)
    assert any("no orientation is logged" in w for w in flight.source.warnings)
    path2 = tmp_path / "g.mcap"
    _write(path2)
    flight = _read(path2, velocity="/state_estimator/twist.twist.linear.y")
    assert any("only one of its axes" in w for w in flight.source.warnings)


def test_pose_selector_and_ambiguity(tmp_path, cli):
    path = tmp_path / "f.mcap"
    _write(path, poses=("/state_estimator/pose", "/mocap/pose"))
    reader = open_log(path)
    reports = choose_signals(reader, {})  # two pose topics: the velocity's estimator's
    assert reports["position"].choice.selector.path == "/state_estimator/pose.pose.position.{axis}"
    assert reports["orientation"].choice.selector.path == "/state_estimator/pose.pose.orientation.{quat}"
    other = tmp_path / "g.mcap"
    _write(other, poses=("/mocap/pose", "/vicon/pose"))
    flight = _read(other)  # none is the velocity's: none used, and said
    assert "position" not in flight.signals and "orientation" not in flight.signals
    assert any(w.startswith("several position candidates") and "--position" in w for w in flight.source.warnings)
    flight = _read(path, pose="/mocap/pose")
    assert flight.signals["position"].values[0] == pytest.approx(1.0)  # the second pose topic's y
    assert any("rotated" in w and "/mocap/pose" in w for w in flight.source.warnings)
    reports = choose_signals(open_log(path), {"position": "/mocap/pose.pose.position.y"})
    assert reports["orientation"].choice.selector.path == "/mocap/pose.pose.orientation.{quat}"  # its topic
    with pytest.raises(UsageError):
        choose_signals(open_log(path), {"pose": "/nowhere"})
    with pytest.raises(UsageError):
        choose_signals(open_log(path), {"pose": "/imu"})
    result = cli("info", str(path), "--pose", "/mocap/pose", "--format", "json")
    assert result.returncode == 0, result.stderr
    bad = cli("analyze", str(path), "--pose", "/nowhere", "--mass", "2.5")
    assert bad.returncode == 2 and "--pose" in bad.stderr


def test_a_mavros_log_gives_its_body_velocity_and_its_pose_not_its_setpoints(tmp_path):
    """mavros logs the estimator's state four ways, and the setpoints it was sent."""
    path = tmp_path / "mavros.mcap"
    types = {"/ft_sensor/wrench": "geometry_msgs/msg/WrenchStamped",
             "/mavros/local_position/odom": "nav_msgs/msg/Odometry",
             "/mavros/local_position/pose": "geometry_msgs/msg/PoseStamped",
             "/mavros/local_position/velocity_body": "geometry_msgs/msg/TwistStamped",
             "/mavros/local_position/velocity_local": "geometry_msgs/msg/TwistStamped",
             "/mavros/setpoint_velocity/cmd_vel": "geometry_msgs/msg/TwistStamped",
             "/mavros/setpoint_position/local": "geometry_msgs/msg/PoseStamped"}
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    with path.open("wb") as fh:
        w = Writer(fh)
        schemas = {topic: w.register_msgdef(name, DEFINITIONS[name]) for topic, name in types.items()}
        for i in range(300):
            t = T0 + i * 5_000_000
            header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "map"}
            body = {**header, "frame_id": "base_link"}
            twist = {"linear": {"x": 0.0, "y": 0.2, "z": 0.0}, "angular": zero}
            pose = {"position": {"x": 0.0, "y": 0.001 * i, "z": 1.5}, "orientation": _yaw_quat(0.0)}
            f = 20.0 if 150 <= i < 155 else 0.0
            messages = {
                "/ft_sensor/wrench": {"header": body,
                                      "wrench": {"force": {"x": 0.0, "y": f, "z": 0.0}, "torque": zero}},
                "/mavros/local_position/odom": {"header": header, "child_frame_id": "base_link",
                                                "pose": {"pose": pose, "covariance": [0.0] * 36},
                                                "twist": {"twist": twist, "covariance": [0.0] * 36}},
                "/mavros/local_position/pose": {"header": header, "pose": pose},
                "/mavros/local_position/velocity_body": {"header": body, "twist": twist},
                "/mavros/local_position/velocity_local": {"header": header, "twist": twist},
                "/mavros/setpoint_velocity/cmd_vel": {"header": header, "twist": twist},
                "/mavros/setpoint_position/local": {"header": header, "pose": pose}}
            for k, (topic, msg) in enumerate(messages.items()):
                w.write_message(topic, schemas[topic], msg, log_time=t + k, publish_time=t + k)
        w.finish()
    reports = choose_signals(open_log(path), {})
    assert reports["velocity"].choice.selector.path.startswith("/mavros/local_position/velocity_body.")
    assert "setpoint" not in " ".join(str(c.selector) for c in reports["velocity"].candidates)
    assert reports["position"].choice.selector.path == "/mavros/local_position/pose.pose.position.{axis}"
    assert not any(str(c.selector).startswith("/mavros/setpoint") for c in reports["position"].candidates)


def test_quaternion_helpers():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(50, 3))
    # Against the rotation matrix of each quaternion: R·(Rᵀ·v) = v and Rᵀ from the formula.
    x, y, z, w = q.T
    R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                  np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                  np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)
    np.testing.assert_allclose(rotate_into_body(v, q), np.einsum("nji,nj->ni", R, v), atol=1e-12)
    # Interpolation keeps the sign continuous (q and −q are one rotation).
    qt = np.array([0, 10], dtype=np.int64)
    qs = np.array([[0, 0, 0, 1.0], [0, 0, -math.sin(0.05), -math.cos(0.05)]])
    mid = quaternion_at(qt, qs, np.array([5]))
    assert abs(mid[0, 3]) == pytest.approx(math.cos(0.025), abs=1e-6)


@pytest.mark.parametrize("lag_ns,said", [(0, False), (80_000_000, True)])
def test_header_against_log_time_is_reported(tmp_path, cli, lag_ns, said):
    import json

    path = tmp_path / "f.mcap"
    _write(path, lag_ns=lag_ns)
    flight = _read(path)
    lag = flight.source.clock_offsets["/ft_sensor/wrench"]
    assert lag == pytest.approx(lag_ns * 1e-9, abs=1e-9)
    assert any("header stamps differ" in w for w in flight.source.warnings) == said
    assert "/state_estimator/twist" in flight.source.clock_offsets
    rep = cli("analyze", str(path), "--mass", "2.5", "--format", "json")
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["source"]["header_lag_s"]["/ft_sensor/wrench"] == pytest.approx(lag_ns * 1e-9)
    # The library's path (--time header) measures the same.
    reader = open_log(path, "header")
    flight = read_flight(reader, choose_signals(reader, {}))
    assert flight.source.clock_offsets["/ft_sensor/wrench"] == pytest.approx(lag_ns * 1e-9, abs=1e-9)


def test_a_second_velocity_in_a_world_frame_leaves_the_body_one_chosen(tmp_path):
    """The simulator's MCAP with the estimator's velocity logged again on `…/twist_world`
    (frame `map`, as mavros' velocity_local beside its velocity): the other topic's name
    says a world frame, so the body's is chosen; before, two TwistStamped without
    `body` in a name left the log without a velocity."""
    from inspectfly_logs.sim import scenario_from_dict, simulate
    from inspectfly_logs.sim.output import write_simulation

    res = simulate(scenario_from_dict({"sensors": {"velocity_world": True}, "flight": {"seed": 2}}))
    path = tmp_path / "two.mcap"
    write_simulation(res, path)
    reports = choose_signals(open_log(path), {})
    assert reports["velocity"].choice is not None
    assert reports["velocity"].choice.selector.path == "/state_estimator/twist.twist.linear.{axis}"
    assert "world frame" in reports["velocity"].choice.reason
    flight = read_flight(open_log(path), reports)
    assert np.allclose(flight.signals["velocity"].values, res.flight.signals["velocity"].values)
