"""Standard ROS 2 message definitions the simulator writes, and the message types the
readers recognise for each role (contract.md: finding signals without a selector)."""

from __future__ import annotations

_TIME = "int32 sec\nuint32 nanosec"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z"
_SEP = "\n" + "=" * 80 + "\n"


def _definition(top: str, deps: dict[str, str]) -> str:
    return top + "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in deps.items())


DEFINITIONS: dict[str, str] = {
    "geometry_msgs/msg/WrenchStamped": _definition(
        "std_msgs/Header header\ngeometry_msgs/Wrench wrench",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
         "geometry_msgs/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque",
         "geometry_msgs/Vector3": _VECTOR3}),
    "geometry_msgs/msg/TwistStamped": _definition(
        "std_msgs/Header header\ngeometry_msgs/Twist twist",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
         "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
         "geometry_msgs/Vector3": _VECTOR3}),
    "geometry_msgs/msg/PoseStamped": _definition(
        "std_msgs/Header header\ngeometry_msgs/Pose pose",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
         "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
         "geometry_msgs/Point": _VECTOR3,
         "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w"}),
    "geometry_msgs/msg/Vector3Stamped": _definition(
        "std_msgs/Header header\ngeometry_msgs/Vector3 vector",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME, "geometry_msgs/Vector3": _VECTOR3}),
    "nav_msgs/msg/Odometry": _definition(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
         "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
         "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
         "geometry_msgs/Point": _VECTOR3,
         "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
         "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
         "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
         "geometry_msgs/Vector3": _VECTOR3}),
    "sensor_msgs/msg/Imu": _definition(
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME,
         "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
         "geometry_msgs/Vector3": _VECTOR3}),
    "std_msgs/msg/String": "string data",
    "std_msgs/msg/Float64": "float64 data",
}


def short_type(name: str) -> str:
    """`geometry_msgs/msg/WrenchStamped` and `geometry_msgs/WrenchStamped` → `WrenchStamped`."""
    return name.rsplit("/", 1)[-1]


#: role → {message type: field path to the vector or value ("{axis}" for a vector)}
ROLE_TYPES: dict[str, dict[str, str]] = {
    "force": {"WrenchStamped": "wrench.force.{axis}", "Wrench": "force.{axis}",
              "Vector3Stamped": "vector.{axis}", "Float64": "data"},
    "velocity": {"TwistStamped": "twist.linear.{axis}", "Odometry": "twist.twist.linear.{axis}"},
    "position": {"PoseStamped": "pose.position.{axis}", "Odometry": "pose.pose.position.{axis}"},
    "state": {"String": "data", "UInt8": "data"},
    "command": {"Float64": "data", "WrenchStamped": "wrench.force.{axis}"},
    "orientation": {"PoseStamped": "pose.orientation.{quat}", "Odometry": "pose.pose.orientation.{quat}"},
    "imu": {"Imu": "linear_acceleration.{axis}"},
}
#: the roles a whole pose message (`--pose`) gives
POSE_ROLES = ("position", "orientation")
#: topic-name words that break ties (contract.md)
SENSOR_WORDS = ("ft", "force", "wrench", "sensor")
COMMAND_WORDS = ("cmd", "command", "setpoint")
STATE_WORDS = ("state", "mode", "phase")
