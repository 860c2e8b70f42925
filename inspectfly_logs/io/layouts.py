"""Fixed-layout messages decoded in bulk with numpy: one structured view over many
payloads at once, instead of one library call a message.

Payloads of one length share one layout (a `frame_id` of one length, or of lengths
that pad to the same offset), so they are viewed through one numpy dtype. Layouts,
little-endian, offsets from the payload's start:

- ROS 2 CDR (`cdr`): a 4-byte encapsulation header, then std_msgs/Header (sec i32
  @4, nanosec u32 @8, frame_id: u32 length @12 and its bytes), then the float64s
  aligned to 8 from the body's start (offset 4); a Float64 is one float64 @4.
- ROS 1 (`ros1`): no alignment; Header is seq u32 @0, secs u32 @4, nsecs u32 @8,
  frame_id (u32 length @12, bytes), then the float64s packed; a Float64 is one @0.

The float64s: Wrench (force, torque), Twist (linear, angular), Pose (position,
orientation), Vector3. Anything else (strings, other types, big-endian CDR, a payload
whose length does not fit its layout) is left to the library's decoder. Used by the
MCAP fast path (mcapfast.py), SQLite3 bags and ROS 1 bags (baglog.py, ros1bag.py).
"""

from __future__ import annotations

import struct

import numpy as np

from .rosmsg import short_type

ENCODINGS = ("cdr", "ros1")

#: message type → (has a header, the float64 fields after it, in order)
LAYOUTS: dict[str, tuple[bool, tuple[str, ...]]] = {
    "WrenchStamped": (True, ("wrench.force.x", "wrench.force.y", "wrench.force.z",
                             "wrench.torque.x", "wrench.torque.y", "wrench.torque.z")),
    "TwistStamped": (True, ("twist.linear.x", "twist.linear.y", "twist.linear.z",
                            "twist.angular.x", "twist.angular.y", "twist.angular.z")),
    "PoseStamped": (True, ("pose.position.x", "pose.position.y", "pose.position.z", "pose.orientation.x",
                           "pose.orientation.y", "pose.orientation.z", "pose.orientation.w")),
    "Vector3Stamped": (True, ("vector.x", "vector.y", "vector.z")),
    "Float64": (False, ("data",)),
}


class LayoutError(ValueError):
    """A payload that does not fit its fixed layout: use the library instead."""


def supports(type_name: str, encoding: str, fields: list[str | int]) -> bool:
    layout = LAYOUTS.get(short_type(type_name))
    if layout is None or encoding not in ENCODINGS:
        return False
    from .rosbase import expand

    return all(path in layout[1] for path in expand(fields))


def message_dtype(type_name: str, sample: bytes, encoding: str = "cdr") -> np.dtype:
    """The structured dtype of payloads shaped like `sample`."""
    has_header, names = LAYOUTS[short_type(type_name)]
    if encoding == "ros1":
        if has_header:
            if len(sample) < 16:
                raise LayoutError("too short for a header")
            first = 16 + struct.unpack_from("<I", sample, 12)[0]
            fields = {"sec": ("<u4", 4), "nanosec": ("<u4", 8)}
        else:
            first, fields = 0, {}
    else:
        if len(sample) < 4 or sample[1] != 1:  # little-endian CDR only
            raise LayoutError("not little-endian CDR")
        if has_header:
            if len(sample) < 16:
                raise LayoutError("too short for a header")
            body = 12 + struct.unpack_from("<I", sample, 12)[0]  # relative to the body's start (offset 4)
            first = 4 + ((body + 7) // 8) * 8
            fields = {"sec": ("<i4", 4), "nanosec": ("<u4", 8)}
        else:
            first, fields = 4, {}
    if first + 8 * len(names) != len(sample):
        raise LayoutError("payload length does not fit the layout")
    for i, name in enumerate(names):
        fields[name] = ("<f8", first + 8 * i)
    return np.dtype({"names": list(fields), "formats": [f for f, _ in fields.values()],
                     "offsets": [o for _, o in fields.values()], "itemsize": len(sample)})


def decode_payloads(type_name: str, payloads: list[bytes], names: list[str],
                    encoding: str = "cdr") -> dict[str, np.ndarray]:
    """Fields of a list of payloads of one type, in their order."""
    lengths = np.fromiter((len(b) for b in payloads), dtype=np.int64, count=len(payloads))
    cols = {n: np.empty(len(payloads)) for n in names}
    for length in np.unique(lengths):
        where = np.nonzero(lengths == length)[0]
        dtype = message_dtype(type_name, payloads[int(where[0])], encoding)
        view = np.frombuffer(b"".join([payloads[i] for i in where.tolist()]), dtype=dtype)
        for n in names:
            cols[n][where] = view[n]
    return cols


def decode_in_buffer(type_name: str, buffer: np.ndarray, starts: np.ndarray, lengths: np.ndarray,
                     names: list[str] | None, encoding: str = "cdr") -> dict[str, np.ndarray]:
    """Fields of payloads lying in one buffer (a decompressed chunk) at `starts`."""
    n = starts.size
    out: dict[str, np.ndarray] = {}
    for length in np.unique(lengths):
        sel = np.nonzero(lengths == length)[0]
        s0 = int(starts[sel[0]])
        dtype = message_dtype(type_name, buffer[s0 : s0 + int(length)].tobytes(), encoding)
        raw = buffer[starts[sel][:, None] + np.arange(int(length))]
        view = np.ascontiguousarray(raw).view(dtype).ravel()
        for name in names or list(dtype.names):
            out.setdefault(name, np.empty(n))[sel] = view[name]
    return out


def frame_id(payload: bytes) -> str | None:
    """The header's `frame_id` of a stamped message's payload (None if it has none that fits)."""
    at = 12  # the string's length: after seq, secs, nsecs (ROS 1) or encapsulation, sec, nanosec (CDR)
    if len(payload) < at + 4:
        return None
    (n,) = struct.unpack_from("<I", payload, at)
    text = payload[at + 4 : at + 4 + n]
    if len(text) < n:
        return None
    return text.rstrip(b"\0").decode("utf-8", errors="replace")


def join_blocks(parts: dict[int, list[tuple[np.ndarray, dict[str, np.ndarray]]]]
                ) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """Per channel, blocks of (times, columns) decoded a chunk at a time, joined in time order."""
    out = {}
    for cid, blocks in parts.items():
        if not blocks:
            continue
        t = np.concatenate([b[0] for b in blocks])
        order = np.argsort(t, kind="stable")
        out[cid] = (t[order], {n: np.concatenate([b[1][n] for b in blocks])[order] for n in blocks[0][1]})
    return out
