"""Writing a flight as a ROS 1 bag or a ROS 2 bag directory, with rosbags' writers: the
same topics, types and messages as the MCAP writer (`mcaplog.log_messages`)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..flight import Flight
from .mcaplog import SIM_EPOCH_NS, log_messages


def _ros_message(ts: Any, type_name: str, value: dict) -> Any:
    """The type store's `type_name` built from a message as a dict; a field the dict leaves
    out (a ROS 1 header's `seq`) is zero or empty."""
    from rosbags.typesys.store import Nodetype

    fields: dict[str, Any] = {}
    for name, (node, detail) in ts.fielddefs[type_name][1]:
        given = value.get(name)
        if node == Nodetype.NAME:
            fields[name] = _ros_message(ts, detail, given or {})
        elif node == Nodetype.BASE:
            fields[name] = given if given is not None else ("" if detail[0] == "string" else 0)
        else:  # the arrays our messages hold: covariances of float64
            size = detail[1] if node == Nodetype.ARRAY else 0
            fields[name] = np.asarray(given if given is not None else np.zeros(size), dtype=np.float64)
    return ts.types[type_name](**fields)


def write_bag(flight: Flight, path: Path, storage: str = "sqlite3", origin_ns: int = SIM_EPOCH_NS,
              receive_lag_s: dict[str, tuple[float, float]] | None = None, seed: int = 0,
              types: dict[str, str] | None = None) -> None:
    """`NAME.bag`: a ROS 1 bag; any other path: a ROS 2 bag directory (`storage`). Whole or
    not at all. The messages, receive times and types as `log_messages` makes them."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    ros1 = path.suffix == ".bag"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    topics, rows = log_messages(flight, origin_ns, receive_lag_s, seed, types)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    work = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        target = work / path.name
        if ros1:
            from rosbags.rosbag1 import Writer as Ros1Writer

            writer: Any = Ros1Writer(target)
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Ros2Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            writer = Ros2Writer(target, version=9, storage_plugin=plugin)
        with writer:
            conns = {role: writer.add_connection(topic, type_name, typestore=ts)
                     for role, (topic, type_name) in topics.items()}
            for t, role, msg in rows:
                type_name = topics[role][1]
                writer.write(conns[role], t, serialize(_ros_message(ts, type_name, msg), type_name))
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        target.rename(path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
