"""The MCAP fast path: messages located through the chunk and message indexes, and
fixed-layout CDR messages decoded in bulk with numpy, one chunk at a time.

For each chunk holding a wanted channel, the channel's message index gives the log
times and the offsets of its messages in the decompressed chunk; payloads of one
length share one layout (a `frame_id` of one length), so a structured numpy view over
the gathered bytes decodes them all at once. Layouts (little-endian CDR, offsets from
the payload's start, after the 4-byte encapsulation header):

    std_msgs/Header  sec i32 @4, nanosec u32 @8, frame_id (u32 length @12, bytes)
    then float64s aligned to 8 from the body's start: Wrench (force, torque),
    Twist (linear, angular), Pose (position, orientation) — or, for Float64, one
    float64 @4.

Anything else (strings, other types, big-endian CDR, a payload whose length does not
fit its layout) is left to the library's decoder. `decode_payloads` is the same
decoder for payloads gathered another way (the rows of a ROS 2 SQLite3 bag).
"""

from __future__ import annotations

import struct
from typing import Any, BinaryIO

import numpy as np

from .rosmsg import short_type

#: message type → the float64 fields after the header, in order ("" : no header)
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


def supports(type_name: str, encoding: str, fields: list[str | int]) -> bool:
    layout = LAYOUTS.get(short_type(type_name))
    if layout is None or encoding != "cdr":
        return False
    path = ".".join(str(f) for f in fields)
    names = layout[1]
    return path in names or (path.endswith("{axis}") and path.replace("{axis}", "x") in names)


class LayoutError(ValueError):
    """A payload that does not fit its fixed layout: use the library instead."""


def _dtype(type_name: str, sample: bytes) -> np.dtype:
    has_header, names = LAYOUTS[short_type(type_name)]
    if len(sample) < 4 or sample[1] != 1:  # little-endian CDR only
        raise LayoutError("not little-endian CDR")
    if has_header:
        strlen = struct.unpack_from("<I", sample, 12)[0]
        body = 12 + strlen  # relative to the body's start (payload offset 4)
        first = 4 + ((body + 7) // 8) * 8
        fields = {"sec": ("<i4", 4), "nanosec": ("<u4", 8)}
    else:
        first = 4
        fields = {}
    if first + 8 * len(names) != len(sample):
        raise LayoutError("payload length does not fit the layout")
    for i, name in enumerate(names):
        fields[name] = ("<f8", first + 8 * i)
    return np.dtype({"names": list(fields), "formats": [f for f, _ in fields.values()],
                     "offsets": [o for _, o in fields.values()], "itemsize": len(sample)})


def _chunk_records(fh: BinaryIO, index: Any) -> np.ndarray:
    fh.seek(index.chunk_start_offset)
    raw = fh.read(index.chunk_length)
    if len(raw) < index.chunk_length or raw[0] != 0x06:
        raise LayoutError("chunk record not where its index says")
    pos = 9 + 8 + 8 + 8 + 4
    (clen,) = struct.unpack_from("<I", raw, pos)
    pos += 4 + clen
    (rlen,) = struct.unpack_from("<Q", raw, pos)
    data = raw[pos + 8: pos + 8 + rlen]
    if index.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=index.uncompressed_size)
    elif index.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(data)
    elif index.compression:
        raise LayoutError(f"unknown compression {index.compression!r}")
    return np.frombuffer(data, dtype=np.uint8)


def _message_index(fh: BinaryIO, offset: int) -> tuple[np.ndarray, np.ndarray]:
    fh.seek(offset)
    head = fh.read(9)
    if len(head) < 9 or head[0] != 0x07:
        raise LayoutError("message index not where the chunk index says")
    (length,) = struct.unpack("<Q", head[1:])
    body = fh.read(length)
    (nbytes,) = struct.unpack_from("<I", body, 2)
    pairs = np.frombuffer(body, dtype="<u8", count=nbytes // 8, offset=6).reshape(-1, 2)
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def read_channels(fh: BinaryIO, summary: Any, channels: dict[int, str],
                  fields: dict[int, list[str]] | None = None) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """For each channel id (→ its type name): log times and its messages' fields (only
    those asked for, else all) as float64 columns, in time order, decoded chunk by
    chunk so that no more than one chunk's bytes are held at a time."""
    parts: dict[int, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {c: [] for c in channels}
    dtypes: dict[tuple[int, int], np.dtype] = {}
    for index in summary.chunk_indexes:
        here = [c for c in channels if c in index.message_index_offsets]
        if not here:
            continue
        records = _chunk_records(fh, index)
        for cid in here:
            times, offsets = _message_index(fh, index.message_index_offsets[cid])
            if offsets.size == 0:
                continue
            lens = records[(offsets + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)
            starts = offsets + 9 + 22  # opcode, length; channel, sequence, log and publish time
            plen = lens - 22
            for length in np.unique(plen):
                sel = plen == length
                key = (cid, int(length))
                if key not in dtypes:
                    s0 = int(starts[sel][0])
                    dtypes[key] = _dtype(channels[cid], records[s0: s0 + int(length)].tobytes())
                raw = records[starts[sel][:, None] + np.arange(int(length))]
                view = np.ascontiguousarray(raw).view(dtypes[key]).ravel()
                names = (fields or {}).get(cid) or list(view.dtype.names)
                parts[cid].append((times[sel], {n: view[n].astype(np.float64) for n in names}))
    out = {}
    for cid, blocks in parts.items():
        if not blocks:
            continue
        t = np.concatenate([b[0] for b in blocks])
        order = np.argsort(t, kind="stable")
        out[cid] = (t[order], {n: np.concatenate([b[1][n] for b in blocks])[order] for n in blocks[0][1]})
    return out


def decode_payloads(type_name: str, payloads: list[bytes], names: list[str]) -> dict[str, np.ndarray]:
    """Fields of a list of CDR payloads of one type, in their order: payloads of one
    length are joined and viewed through one layout."""
    lengths = np.fromiter((len(b) for b in payloads), dtype=np.int64, count=len(payloads))
    cols = {n: np.empty(len(payloads)) for n in names}
    for length in np.unique(lengths):
        where = np.nonzero(lengths == length)[0]
        first = payloads[int(where[0])]
        dtype = _dtype(type_name, first)
        view = np.frombuffer(b"".join([payloads[i] for i in where.tolist()]), dtype=dtype)
        for n in names:
            cols[n][where] = view[n]
    return cols
