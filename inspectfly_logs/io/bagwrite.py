"""Writing a flight as a ROS 1 bag or a ROS 2 bag directory, with rosbags' writers and
standard message types on the same topics as the MCAP writer."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..flight import STATE_NAMES, Flight
from .mcaplog import SIM_EPOCH_NS, TOPICS


def _messages(flight: Flight, ts: Any, ros1: bool, origin_ns: int) -> list[tuple[int, str, Any]]:
    T = ts.types
    Time, Header, Vector3 = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"], T["geometry_msgs/msg/Vector3"]

    def header(t: int, frame: str) -> Any:
        stamp = Time(sec=int((origin_ns + t) // 1_000_000_000), nanosec=int((origin_ns + t) % 1_000_000_000))
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    zero = Vector3(x=0.0, y=0.0, z=0.0)
    s = flight.signals
    out: list[tuple[int, str, Any]] = []
    if "force" in s:
        W, WS = T["geometry_msgs/msg/Wrench"], T["geometry_msgs/msg/WrenchStamped"]
        out += [(int(t), "force", WS(header=header(int(t), "tool"),
                                     wrench=W(force=Vector3(x=0.0, y=float(v), z=0.0), torque=zero)))
                for t, v in zip(s["force"].t_ns, s["force"].values)]
    for role, frame in (("velocity", "base_link"), ("velocity_world", "map")):
        if role in s:
            Tw, TS = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistStamped"]
            out += [(int(t), role, TS(header=header(int(t), frame),
                                      twist=Tw(linear=Vector3(x=0.0, y=float(v), z=0.0), angular=zero)))
                    for t, v in zip(s[role].t_ns, s[role].values)]
    if "position" in s:
        P, Q, Po, PS = (T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Pose"],
                        T["geometry_msgs/msg/PoseStamped"])
        pos = s["position"]
        xs = s["x"].values if "x" in s and len(s["x"]) == len(pos) else np.zeros(len(pos))
        zs = s["z"].values if "z" in s and len(s["z"]) == len(pos) else np.zeros(len(pos))
        out += [(int(t), "position", PS(header=header(int(t), "map"),
                                        pose=Po(position=P(x=float(x), y=float(y), z=float(z)),
                                                orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0))))
                for t, y, x, z in zip(pos.t_ns, pos.values, xs, zs)]
    if "state" in s:
        S = T["std_msgs/msg/String"]
        out += [(int(t), "state", S(data=STATE_NAMES[int(v)])) for t, v in zip(s["state"].t_ns, s["state"].values)]
    if "command" in s:
        F = T["std_msgs/msg/Float64"]
        out += [(int(t), "command", F(data=float(v))) for t, v in zip(s["command"].t_ns, s["command"].values)]
    if "imu" in s:
        Imu, Q = T["sensor_msgs/msg/Imu"], T["geometry_msgs/msg/Quaternion"]
        nine = np.zeros(9)
        level = Q(x=0.0, y=0.0, z=0.0, w=1.0)
        out += [(int(t), "imu", Imu(header=header(int(t), "imu_link"), orientation=level,
                                    orientation_covariance=nine, angular_velocity=zero,
                                    angular_velocity_covariance=nine,
                                    linear_acceleration=Vector3(x=0.0, y=float(v), z=0.0),
                                    linear_acceleration_covariance=nine))
                for t, v in zip(s["imu"].t_ns, s["imu"].values)]
    out.sort(key=lambda m: m[0])
    return out


def write_bag(flight: Flight, path: Path, storage: str = "sqlite3", origin_ns: int = SIM_EPOCH_NS) -> None:
    """`NAME.bag`: a ROS 1 bag; any other path: a ROS 2 bag directory (`storage`). Whole or not at all."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    ros1 = path.suffix == ".bag"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    msgs = _messages(flight, ts, ros1, origin_ns)
    work = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        target = work / path.name
        if ros1:
            from rosbags.rosbag1 import Writer as Ros1Writer

            with Ros1Writer(target) as writer:
                conns = {role: writer.add_connection(topic, type_name, typestore=ts)
                         for role, (topic, type_name) in TOPICS.items() if role in flight.signals}
                for t, role, msg in msgs:
                    writer.write(conns[role], origin_ns + t, ts.serialize_ros1(msg, TOPICS[role][1]))
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Ros2Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            with Ros2Writer(target, version=9, storage_plugin=plugin) as writer:
                conns = {role: writer.add_connection(topic, type_name, typestore=ts)
                         for role, (topic, type_name) in TOPICS.items() if role in flight.signals}
                for t, role, msg in msgs:
                    writer.write(conns[role], origin_ns + t, ts.serialize_cdr(msg, TOPICS[role][1]))
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        target.rename(path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
