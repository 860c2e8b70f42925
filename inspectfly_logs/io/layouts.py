"""Fixed-layout messages decoded in bulk with numpy: one structured view over many
payloads at once, instead of one library call a message.

Each payload's strings are measured in bulk (their u32 lengths read at computed
offsets); the payloads whose numbers then start at the same offset share one layout
and are viewed through one numpy dtype. Layouts, little-endian, offsets from the
payload's start:

- ROS 2 CDR (`cdr`): a 4-byte encapsulation header, then std_msgs/Header (sec i32
  @4, nanosec u32 @8, frame_id: u32 length @12 and its bytes), then (Odometry) the
  child_frame_id's u32 length aligned to 4, then the float64s aligned to 8, both from
  the body's start (offset 4); a Float64 is one float64 @4, a UInt8 one byte @4.
- ROS 1 (`ros1`): no alignment; Header is seq u32 @0, secs u32 @4, nsecs u32 @8,
  frame_id (u32 length @12, bytes), then the rest packed; a Float64 is one @0.

The float64s: Wrench, Twist, Pose, Vector3, Imu (with its covariances) and Odometry
(pose and twist with theirs). The controller's state (String, UInt8) becomes its
codes. Anything else (other types, big-endian CDR, a payload whose length does not fit
its layout) is left to the library's decoder. Used by the MCAP fast path
(mcapfast.py), SQLite3 bags and ROS 1 bags (baglog.py, ros1bag.py).
"""

from __future__ import annotations

import struct

import numpy as np

from .rosmsg import short_type

ENCODINGS = ("cdr", "ros1")
_XYZ, _XYZW = ("x", "y", "z"), ("x", "y", "z", "w")


def _vec(prefix: str, names: tuple[str, ...] = _XYZ) -> tuple[str, ...]:
    return tuple(f"{prefix}.{n}" for n in names)


def _array(prefix: str, n: int) -> tuple[str, ...]:
    return tuple(f"{prefix}.{i}" for i in range(n))


#: message type → (strings before the numbers: 0, 1 (the header's frame_id) or 2 (and
#: Odometry's child_frame_id), the float64 fields after them, in order)
LAYOUTS: dict[str, tuple[int, tuple[str, ...]]] = {
    "WrenchStamped": (1, _vec("wrench.force") + _vec("wrench.torque")),
    "TwistStamped": (1, _vec("twist.linear") + _vec("twist.angular")),
    "PoseStamped": (1, _vec("pose.position") + _vec("pose.orientation", _XYZW)),
    "Vector3Stamped": (1, _vec("vector")),
    "Imu": (1, _vec("orientation", _XYZW) + _array("orientation_covariance", 9) + _vec("angular_velocity")
            + _array("angular_velocity_covariance", 9) + _vec("linear_acceleration")
            + _array("linear_acceleration_covariance", 9)),
    "Odometry": (2, _vec("pose.pose.position") + _vec("pose.pose.orientation", _XYZW)
                 + _array("pose.covariance", 36) + _vec("twist.twist.linear") + _vec("twist.twist.angular")
                 + _array("twist.covariance", 36)),
    "Float64": (0, ("data",)),
}
#: the controller's state, decoded in bulk to its codes (physics.md §4): a String's
#: names through STATE_CODES, a UInt8's number as it is
STATE_LAYOUTS = ("String", "UInt8")


class LayoutError(ValueError):
    """A payload that does not fit its fixed layout: use the library instead."""


def supports(type_name: str, encoding: str, fields: list[str | int], role: str | None = None) -> bool:
    """Whether these fields of this type can be decoded in bulk (a state only as the state)."""
    short = short_type(type_name)
    if encoding not in ENCODINGS:
        return False
    from .rosbase import expand

    if short in STATE_LAYOUTS:
        return role == "state" and expand(fields) == ["data"]
    layout = LAYOUTS.get(short)
    return layout is not None and all(path in layout[1] for path in expand(fields))


def _u32(buffer: np.ndarray, at: np.ndarray) -> np.ndarray:
    return buffer[at[:, None] + np.arange(4)].copy().view("<u4").ravel().astype(np.int64)


def _check(cond: np.ndarray | bool, what: str) -> None:
    if not np.all(cond):
        raise LayoutError(what)


def _first_number(buffer: np.ndarray, starts: np.ndarray, lengths: np.ndarray, n_strings: int,
                  encoding: str) -> np.ndarray:
    """Each payload's offset (from its start) of the first number after its strings.
    CDR: a 4-byte encapsulation header, then the body with its strings' u32 lengths
    aligned to 4 and float64s to 8, from the body's start; ROS 1: no alignment."""
    cdr = encoding == "cdr"
    if cdr:
        _check(lengths >= 4, "too short for CDR")
        _check(buffer[starts + 1] == 1, "not little-endian CDR")  # 0x0001: CDR_LE
    base = 4 if cdr else 0
    if n_strings == 0:
        return np.full(starts.size, base, dtype=np.int64)
    _check(lengths >= 16, "too short for a header")
    pos = np.full(starts.size, 16, dtype=np.int64) + _u32(buffer, starts + 12)  # after frame_id
    for _ in range(n_strings - 1):
        if cdr:
            pos = base + (pos - base + 3) // 4 * 4
        _check(pos + 4 <= lengths, "a string runs past its message")
        pos = pos + 4 + _u32(buffer, starts + pos)
    _check(pos <= lengths, "a string runs past its message")
    return base + (pos - base + 7) // 8 * 8 if cdr else pos


def _states(buffer: np.ndarray, starts: np.ndarray, lengths: np.ndarray, type_name: str,
            encoding: str) -> np.ndarray:
    """State codes (float; −1 for a name that is no state) of String or UInt8 payloads."""
    from ..flight import STATE_CODES

    body = starts + (4 if encoding == "cdr" else 0)
    if encoding == "cdr":
        _check(lengths >= 5, "too short for CDR")
        _check(buffer[starts + 1] == 1, "not little-endian CDR")
    if short_type(type_name) == "UInt8":
        _check(lengths >= (5 if encoding == "cdr" else 1), "too short for a UInt8")
        return buffer[body].astype(np.float64)
    _check(body + 4 <= starts + lengths, "too short for a String")  # (one cut short at a chunk's end read past it)
    n = _u32(buffer, body)
    _check(body + 4 + n <= starts + lengths, "a string runs past its message")
    codes = np.full(starts.size, -1.0)
    for size in np.unique(n[n > 0]):
        sel = np.nonzero(n == size)[0]
        raw = np.ascontiguousarray(buffer[(body[sel] + 4)[:, None] + np.arange(int(size))]).view(f"S{size}")
        names, inverse = np.unique(raw.ravel(), return_inverse=True)
        lookup = np.array([STATE_CODES.get(v.rstrip(b"\0").decode("utf-8", "replace").strip().lower(), -1)
                           for v in names], dtype=np.float64)
        codes[sel] = lookup[inverse.ravel()]
    return codes


def decode_in_buffer(type_name: str, buffer: np.ndarray, starts: np.ndarray, lengths: np.ndarray,
                     names: list[str] | None, encoding: str = "cdr") -> dict[str, np.ndarray]:
    """Fields of payloads lying in one buffer (a decompressed chunk) at `starts`: the
    payloads that share a layout are viewed through one numpy dtype."""
    starts, lengths = np.asarray(starts, dtype=np.int64), np.asarray(lengths, dtype=np.int64)
    short = short_type(type_name)
    if short in STATE_LAYOUTS:
        return {"data": _states(buffer, starts, lengths, type_name, encoding)}
    n_strings, fields = LAYOUTS[short]
    first = _first_number(buffer, starts, lengths, n_strings, encoding)
    _check(first + 8 * len(fields) == lengths, "payload length does not fit the layout")
    stamp = {"sec": ("<i4" if encoding == "cdr" else "<u4", 4), "nanosec": ("<u4", 8)} if n_strings else {}
    wanted = names or [*stamp, *fields]
    _check(all(n in stamp or n in fields for n in wanted), "a field the layout does not have")
    out = {name: np.empty(starts.size) for name in wanted}
    for offset, length in set(zip(first.tolist(), lengths.tolist())):
        sel = np.nonzero((first == offset) & (lengths == length))[0]
        layout = {**stamp, **{f: ("<f8", offset + 8 * i) for i, f in enumerate(fields)}}
        dtype = np.dtype({"names": wanted, "formats": [layout[n][0] for n in wanted],
                          "offsets": [layout[n][1] for n in wanted], "itemsize": int(length)})
        raw = buffer[starts[sel][:, None] + np.arange(int(length))]
        view = np.ascontiguousarray(raw).view(dtype).ravel()
        for name in wanted:
            out[name][sel] = view[name]
    return out


def decode_payloads(type_name: str, payloads: list[bytes], names: list[str],
                    encoding: str = "cdr") -> dict[str, np.ndarray]:
    """Fields of a list of payloads of one type, in their order."""
    lengths = np.fromiter((len(b) for b in payloads), dtype=np.int64, count=len(payloads))
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    buffer = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    if not payloads:
        return {n: np.empty(0) for n in names}
    return decode_in_buffer(type_name, buffer, starts, lengths, names, encoding)


def velocity_frame(payload: bytes, type_name: str, encoding: str) -> str | None:
    """The frame a velocity's payload is expressed in, by `rosbase.frame_of`'s rule:
    Odometry's `child_frame_id` (its twist's frame: the body's, where the header names
    the world's), else the header's `frame_id`. LayoutError for big-endian CDR (the
    library's decoder reads it)."""
    if encoding == "cdr" and (len(payload) < 4 or payload[1] != 1):  # 0x0001: CDR_LE
        raise LayoutError("not little-endian CDR")
    frame, end = _string_at(payload, 12)  # after seq, secs, nsecs (ROS 1) or encapsulation, sec, nanosec (CDR)
    if short_type(type_name) != "Odometry" or end is None:
        return frame
    at = 4 + (end - 4 + 3) // 4 * 4 if encoding == "cdr" else end  # CDR: its length aligned to 4 in the body
    child, _ = _string_at(payload, at)
    return child if child is not None else frame


def _string_at(payload: bytes, at: int) -> tuple[str | None, int | None]:
    """The string whose u32 length is at `at`, and the offset after it (None, None if it does not fit)."""
    if len(payload) < at + 4:
        return None, None
    (n,) = struct.unpack_from("<I", payload, at)
    text = payload[at + 4 : at + 4 + n]
    if len(text) < n:
        return None, None
    return text.rstrip(b"\0").decode("utf-8", errors="replace"), at + 4 + n


def join_blocks(parts: dict[int, list[tuple[np.ndarray, dict[str, np.ndarray]]]]
                ) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """Per channel, blocks of (times, columns) decoded a chunk at a time, joined in time order."""
    out = {}
    for cid, blocks in parts.items():
        if not blocks:
            continue
        t = np.concatenate([b[0] for b in blocks])
        cols = {n: np.concatenate([b[1][n] for b in blocks]) for n in blocks[0][1]}
        blocks.clear()
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t, cols = t[order], {n: v[order] for n, v in cols.items()}
        out[cid] = (t, cols)
    return out
