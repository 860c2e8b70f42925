"""A whole outing as a real rig logs it: long hovers with a few approach blocks between.

Issue 11's log: a ROS 2 MCAP (zstd) with `WrenchStamped` at 1 kHz, `TwistStamped` at
200 Hz in the body frame, `PoseStamped` at 100 Hz in `map` (yawed), `Imu` at 200 Hz and
the controller's state as a `String` at 50 Hz. The flight is the simulator's outing
(`inspectfly_logs/sim/outing.py`: five approach blocks of two impacts each on five
materials in half an hour of hover; a force bias that walks, drifts and steps with
temperature; low-passed noise and the propellers' vibration). Receive times trail the
header stamps by a few ms, differently per topic, with jitter.

The messages are packed as CDR with numpy and written a window at a time, so the
2-hour log is made in bounded memory. The truth (impact onsets, in log time from the
first message) goes beside it as `NAME.truth.json`.

    python benchmarks/longflight.py OUT.mcap [--minutes 30] [--seed 11]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NS = 1_000_000_000
ORIGIN_NS = 1_767_225_600 * NS
#: topic → (type, rate Hz, frame, receive lag s)
TOPICS = {
    "/ft_sensor/wrench": ("geometry_msgs/msg/WrenchStamped", 1000.0, "ft_sensor", 0.002),
    "/mavros/local_position/velocity_body": ("geometry_msgs/msg/TwistStamped", 200.0, "base_link", 0.006),
    "/mavros/local_position/pose": ("geometry_msgs/msg/PoseStamped", 100.0, "map", 0.005),
    "/mavros/imu/data": ("sensor_msgs/msg/Imu", 200.0, "base_link", 0.004),
    "/controller/state": ("std_msgs/msg/String", 50.0, "", 0.008),
}
IMU_DEFINITION = """std_msgs/Header header
geometry_msgs/Quaternion orientation
float64[9] orientation_covariance
geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance
geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""


def signals(minutes: float, seed: int) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
    """Every topic's stamps (s) and fields, and the truth: the simulator's outing
    (inspectfly_logs/sim/outing.py), put on a rig's topics."""
    from inspectfly_logs.sim.outing import OutingSpec, simulate_outing

    spec = OutingSpec(minutes=minutes, seed=seed, blocks=5 if minutes <= 60 else int(5 * minutes / 30))
    outing = simulate_outing(spec)
    s = outing.flight.signals
    rng = np.random.default_rng(seed + 7)
    out: dict[str, dict[str, np.ndarray]] = {}
    f = s["force"]
    out["/ft_sensor/wrench"] = {"t": f.t, "y": f.values, "x": 0.05 * rng.standard_normal(len(f)),
                                "z": 0.05 * rng.standard_normal(len(f))}
    v, a = s["velocity"], s["imu"]
    out["/mavros/local_position/velocity_body"] = {"t": v.t, "y": v.values, "x": 0.01 * rng.standard_normal(len(v)),
                                                   "z": 0.01 * rng.standard_normal(len(v))}
    out["/mavros/imu/data"] = {"t": a.t, "ay": a.values, "ax": 0.05 * rng.standard_normal(len(a)),
                               "az": 9.81 + 0.05 * rng.standard_normal(len(a))}
    # Pose in map: yawed by 30°, the normal's position integrated from the velocity.
    tp = np.arange(int(spec.minutes * 60 * 100)) / 100.0
    yaw = np.deg2rad(30.0) + 0.01 * np.sin(2 * np.pi * tp / 40.0)
    y_body = np.interp(tp, v.t, np.cumsum(v.values) / spec.velocity_rate_hz)
    out["/mavros/local_position/pose"] = {
        "t": tp, "px": 3.0 - np.sin(yaw) * y_body, "py": 1.0 + np.cos(yaw) * y_body,
        "pz": 1.5 + 0.02 * np.sin(2 * np.pi * tp / 13.0), "qz": np.sin(yaw / 2), "qw": np.cos(yaw / 2)}
    st = s["state"]
    out["/controller/state"] = {"t": st.t, "code": st.values.astype(np.int64)}
    truth = {**outing.truth, "vehicle": outing.blocks[0][1].scenario.to_dict()}
    return out, truth


def _header(n: int, t: np.ndarray, frame: str, n_f64: int) -> tuple[np.ndarray, int]:
    """CDR payloads of `n` stamped messages with `n_f64` float64s after the header:
    (the (n, length) byte array, the first float64's offset)."""
    text = frame.encode() + b"\0"
    body = 12 + len(text)  # from the body's start (offset 4)
    first = 4 + ((body + 7) // 8) * 8
    length = first + 8 * n_f64
    buf = np.zeros((n, length), dtype=np.uint8)
    buf[:, 1] = 1  # CDR little-endian
    stamp = ORIGIN_NS + np.rint(t * NS).astype(np.int64)
    buf[:, 4:8] = (stamp // NS).astype("<i4").view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = (stamp % NS).astype("<u4").view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(np.uint32(len(text)).tobytes(), np.uint8)
    buf[:, 16:16 + len(text)] = np.frombuffer(text, np.uint8)
    return buf, first


def _put(buf: np.ndarray, at: int, values: np.ndarray) -> None:
    buf[:, at:at + 8] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(-1, 8)


def payloads(topic: str, cols: dict[str, np.ndarray], sel: slice) -> np.ndarray:
    """The CDR payloads of messages `sel` of a topic, as an (n, length) byte array
    (for a String, an object array of bytes)."""
    type_name, _, frame, _ = TOPICS[topic]
    t = cols["t"][sel]
    n = t.size
    if type_name.endswith("WrenchStamped") or type_name.endswith("TwistStamped"):
        buf, first = _header(n, t, frame, 6)
        for i, axis in enumerate("xyz"):
            _put(buf, first + 8 * i, cols[axis][sel])
        return buf
    if type_name.endswith("PoseStamped"):
        buf, first = _header(n, t, frame, 7)
        for i, name in enumerate(("px", "py", "pz")):
            _put(buf, first + 8 * i, cols[name][sel])
        _put(buf, first + 8 * 5, cols["qz"][sel])
        _put(buf, first + 8 * 6, cols["qw"][sel])
        return buf
    if type_name.endswith("Imu"):
        buf, first = _header(n, t, frame, 37)
        _put(buf, first + 8 * 3, np.ones(n))  # orientation w
        for i, name in enumerate(("ax", "ay", "az")):
            _put(buf, first + 8 * (4 + 9 + 3 + 9 + i), cols[name][sel])
        return buf
    from inspectfly_logs.flight import STATE_NAMES

    names = [b"\0\1\0\0" + np.uint32(len(s) + 1).tobytes() + s.encode() + b"\0" for s in STATE_NAMES]
    return np.array([names[c] for c in cols["code"][sel]], dtype=object)


def write(path: Path, minutes: float = 30.0, seed: int = 11, window_s: float = 60.0) -> dict:
    """Write the log and its truth; returns the truth."""
    from mcap.writer import CompressionType, Writer

    from inspectfly_logs.io.atomic import atomic_write
    from inspectfly_logs.io.rosmsg import DEFINITIONS

    topics, truth = signals(minutes, seed)
    rng = np.random.default_rng(seed + 1)
    # Receive times: each topic's own lag, with jitter, never out of order.
    log_ns = {}
    for topic, cols in topics.items():
        lag = TOPICS[topic][3] + np.abs(rng.normal(0.0, 0.0007, cols["t"].size))
        raw = ORIGIN_NS + np.rint((cols["t"] + lag) * NS).astype(np.int64)
        step = np.arange(raw.size, dtype=np.int64) * 1000  # at least 1 µs apart
        log_ns[topic] = np.maximum.accumulate(raw - step) + step

    def body(fh) -> None:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="inspectfly benchmarks")
        ids = {}
        for topic, (type_name, *_rest) in TOPICS.items():
            text = IMU_DEFINITION if type_name.endswith("Imu") else DEFINITIONS[type_name]
            schema = writer.register_schema(type_name, "ros2msg", text.encode())
            ids[topic] = writer.register_channel(topic, "cdr", schema)
        bounds = {topic: np.searchsorted(cols["t"], np.arange(0.0, truth["duration_s"] + window_s, window_s))
                  for topic, cols in topics.items()}
        for w in range(len(next(iter(bounds.values()))) - 1):
            batch = []
            for topic, cols in topics.items():
                sel = slice(int(bounds[topic][w]), int(bounds[topic][w + 1]))
                data = payloads(topic, cols, sel)
                rows = [bytes(r) for r in data] if data.dtype != object else list(data)
                batch += zip(log_ns[topic][sel].tolist(), [ids[topic]] * len(rows), rows)
            batch.sort(key=lambda m: m[0])
            seq = 0
            for t_ns, cid, data in batch:
                writer.add_message(cid, t_ns, data, t_ns, seq)
                seq += 1
        writer.finish()

    atomic_write(path, body, binary=True)
    first = min(int(v[0]) for v in log_ns.values())
    truth["origin_ns"] = first
    for imp in truth["impacts"]:  # in log time from the first message, as the reports give it
        imp["t_onset_log_s"] = round(imp["t_onset"] + (ORIGIN_NS - first) / NS + TOPICS["/ft_sensor/wrench"][3],
                                     6)
    truth["messages"] = int(sum(v.size for v in log_ns.values()))
    Path(str(path).removesuffix(".mcap") + ".truth.json").write_text(json.dumps(truth, indent=1))
    return truth


def write_bag_dir(mcap: Path, folder: Path, truth: dict) -> None:
    """The same MCAP as a ROS 2 bag directory (MCAP storage, a metadata.yaml), for
    readers that take bags only (rosbags)."""
    import os

    folder.mkdir(parents=True, exist_ok=True)
    target = folder / mcap.name
    if not target.exists():
        os.link(mcap, target)
    duration = int(truth["duration_s"] * NS)
    topics = "".join(
        f"    - topic_metadata:\n        name: {topic}\n        type: {type_name}\n"
        f"        serialization_format: cdr\n        offered_qos_profiles: ''\n"
        f"        type_description_hash: ''\n      message_count: {int(truth['duration_s'] * rate)}\n"
        for topic, (type_name, rate, *_rest) in TOPICS.items())
    (folder / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n"
        f"  relative_file_paths:\n    - {mcap.name}\n"
        f"  duration:\n    nanoseconds: {duration}\n"
        f"  starting_time:\n    nanoseconds_since_epoch: {truth['origin_ns']}\n"
        f"  message_count: {truth['messages']}\n  topics_with_message_count:\n{topics}"
        "  compression_format: ''\n  compression_mode: ''\n  files: []\n  custom_data: ~\n  ros_distro: humble\n")


def vehicle_toml() -> str:
    """The vehicle every block flew (the simulator's defaults)."""
    from inspectfly_logs.config.vehicle import vehicle_to_toml
    from inspectfly_logs.sim import scenario_from_dict

    return vehicle_to_toml(scenario_from_dict({"surface": {"material": "wood"}}).vehicle)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    truth = write(args.out, args.minutes, args.seed)
    Path(str(args.out).removesuffix(".mcap") + ".vehicle.toml").write_text(vehicle_toml())
    print(f"wrote {args.out}: {truth['messages'] / 1e6:.2f} M messages, {len(truth['impacts'])} impacts")


if __name__ == "__main__":
    main()
